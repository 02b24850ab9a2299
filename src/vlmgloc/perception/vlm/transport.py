"""An HTTP client for the VLM SDKs whose every request has a total deadline, a size cap and a cancel switch.

The SDKs' own ``timeout`` bounds each socket operation, not a request: a server that trickles one
byte a second (slow loris) keeps a request alive for ever, and one that streams an endless body
fills memory. Both SDKs accept an ``httpx2.Client``; this module gives them one whose network
layer (an httpcore network backend) checks a per-request :class:`RequestBudget` on every connect,
read and write:

- the request ends with a timeout once its total deadline has passed (checked at least every
  ``POLL_S`` seconds while waiting for data, so a trickle cannot stretch it);
- it ends with an error once the response exceeds ``max_bytes``;
- it ends within ``POLL_S`` seconds of :meth:`RequestBudget.cancelled` being set (Ctrl-C).

The budget is thread-local: a back end opens one around each SDK call (``with request_budget(...)``)
and, when the call fails, reads ``budget.exceeded`` to say why. Proxies from the environment
(``HTTPS_PROXY`` / ``NO_PROXY``) are honoured as the SDKs' default clients would.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

if TYPE_CHECKING:
    import ssl
    from collections.abc import Callable, Iterable

    import httpcore2
    import httpx2

__all__ = [
    "quiet_request_logs",
    "RequestBudget",
    "request_budget",
    "current_budget",
    "bounded_http_client",
    "budget_failure",
    "POLL_S",
    "DEFAULT_MAX_RESPONSE_BYTES",
]

log = logging.getLogger(__name__)

POLL_S = 0.2
"""Longest single wait on the network before the deadline and the cancel switch are checked again."""
DEFAULT_MAX_RESPONSE_BYTES = 16 * 1024 * 1024
"""Largest answer accepted (16 MiB: a VLM's JSON answer is a few KB)."""

_local = threading.local()


@dataclass
class RequestBudget:
    """What one request may spend: a monotonic deadline, a byte cap, and a cancel switch.

    Attributes:
        deadline: ``time.monotonic()`` after which the request is abandoned.
        max_bytes: most bytes the response may hold (headers included).
        cancelled: set to abandon the request at once (shared by all requests of a run).
        received: bytes read so far.
        exceeded: why the request was stopped (``"deadline"``, ``"size"``, ``"cancelled"``), else None.
    """

    deadline: float
    max_bytes: int
    cancelled: threading.Event = field(default_factory=threading.Event)
    received: int = 0
    exceeded: str | None = None

    def remaining_s(self) -> float:
        return self.deadline - time.monotonic()

    def check(self, timeout_error: type[Exception]) -> None:
        """Raise ``timeout_error`` (an httpcore exception) if the request was cancelled or is out of time."""
        if self.cancelled.is_set():
            self.exceeded = "cancelled"
            raise timeout_error("the request was cancelled")
        if self.remaining_s() <= 0.0:
            self.exceeded = "deadline"
            raise timeout_error("the request's total deadline has passed")

    def clip(self, timeout: float | None) -> float:
        """The socket timeout for one wait: the SDK's, the time left, and ``POLL_S``, whichever is least."""
        wait = min(self.remaining_s(), POLL_S)
        if timeout is not None:
            wait = min(wait, timeout)
        return max(wait, 0.001)


def current_budget() -> RequestBudget | None:
    """The budget of the request running on this thread, if any."""
    return getattr(_local, "budget", None)


@contextmanager
def request_budget(
    seconds: float, max_bytes: int = DEFAULT_MAX_RESPONSE_BYTES, cancelled: threading.Event | None = None
) -> Iterator[RequestBudget]:
    """Run the requests made on this thread inside the block under one :class:`RequestBudget`."""
    budget = RequestBudget(time.monotonic() + float(seconds), int(max_bytes), cancelled or threading.Event())
    previous = current_budget()
    _local.budget = budget
    try:
        yield budget
    finally:
        _local.budget = previous


def budget_failure(budget: RequestBudget, where: str, timeout_s: float) -> Exception | None:
    """The error to raise when ``budget`` stopped a request (None when the failure had another cause)."""
    from vlmgloc.perception.vlm.base import PermanentVlmError, TransientVlmError

    if budget.exceeded == "deadline":
        return TransientVlmError(
            f"request to {where} timed out (no complete answer within its {timeout_s:g} s deadline)"
        )
    if budget.exceeded == "size":
        return PermanentVlmError(
            f"{where} sent a response larger than {budget.max_bytes:,} bytes; abandoned", reason="too_large"
        )
    if budget.exceeded == "cancelled":
        return PermanentVlmError(f"request to {where} cancelled", reason="cancelled")
    return None


def _stream_class() -> Callable[[httpcore2.NetworkStream], httpcore2.NetworkStream]:
    import httpcore2

    class BoundedStream(httpcore2.NetworkStream):
        """A network stream whose reads and writes respect the thread's request budget."""

        def __init__(self, inner: httpcore2.NetworkStream) -> None:
            self._inner = inner

        def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
            budget = current_budget()
            if budget is None:
                return self._inner.read(max_bytes, timeout)
            own_end = math.inf if timeout is None else time.monotonic() + timeout
            while True:
                budget.check(httpcore2.ReadTimeout)
                try:
                    data = self._inner.read(max_bytes, budget.clip(own_end - time.monotonic()))
                except httpcore2.ReadTimeout:
                    if time.monotonic() >= own_end:
                        raise
                    continue  # one short wait ran out: check the deadline and the cancel switch, wait again
                budget.received += len(data)
                if budget.received > budget.max_bytes:
                    budget.exceeded = "size"
                    raise httpcore2.ReadError(f"the response is larger than {budget.max_bytes} bytes")
                return data

        def write(self, buffer: bytes, timeout: float | None = None) -> None:
            budget = current_budget()
            if budget is None:
                return self._inner.write(buffer, timeout)
            budget.check(httpcore2.WriteTimeout)
            wait = budget.remaining_s() if timeout is None else min(timeout, budget.remaining_s())
            return self._inner.write(buffer, max(wait, 0.001))

        def close(self) -> None:
            self._inner.close()

        def start_tls(
            self, ssl_context: ssl.SSLContext, server_hostname: str | None = None, timeout: float | None = None
        ) -> httpcore2.NetworkStream:
            budget = current_budget()
            if budget is not None:
                budget.check(httpcore2.ConnectTimeout)
                timeout = budget.remaining_s() if timeout is None else min(timeout, budget.remaining_s())
            return BoundedStream(self._inner.start_tls(ssl_context, server_hostname, timeout))

        def get_extra_info(self, info: str) -> Any:
            return self._inner.get_extra_info(info)

    return BoundedStream


def _backend(inner: httpcore2.NetworkBackend) -> httpcore2.NetworkBackend:
    import httpcore2

    stream_class = _stream_class()

    class BoundedBackend(httpcore2.NetworkBackend):
        """Opens connections within the budget and wraps their streams."""

        def _connect_timeout(self, timeout: float | None) -> float | None:
            budget = current_budget()
            if budget is None:
                return timeout
            budget.check(httpcore2.ConnectTimeout)
            return budget.remaining_s() if timeout is None else min(timeout, budget.remaining_s())

        def connect_tcp(
            self,
            host: str,
            port: int,
            timeout: float | None = None,
            local_address: str | None = None,
            socket_options: Iterable[httpcore2.SOCKET_OPTION] | None = None,
        ) -> httpcore2.NetworkStream:
            stream = inner.connect_tcp(host, port, self._connect_timeout(timeout), local_address, socket_options)
            return stream_class(stream)

        def connect_unix_socket(
            self,
            path: str,
            timeout: float | None = None,
            socket_options: Iterable[httpcore2.SOCKET_OPTION] | None = None,
        ) -> httpcore2.NetworkStream:
            return stream_class(inner.connect_unix_socket(path, self._connect_timeout(timeout), socket_options))

        def sleep(self, seconds: float) -> None:
            inner.sleep(seconds)

    return BoundedBackend()


def _environment_proxy(url: str) -> str | None:
    """The proxy the environment names for ``url`` (``HTTPS_PROXY`` etc.), unless ``NO_PROXY`` exempts it."""
    parts = urlsplit(url)
    host = parts.hostname or ""
    proxies = urllib.request.getproxies()
    proxy = proxies.get(parts.scheme) or proxies.get("all")
    if not proxy or (host and urllib.request.proxy_bypass(host)):
        return None
    return proxy


REQUEST_LOGGERS = ("httpx", "httpx2", "openai", "google_genai")
"""HTTP clients and SDKs that log one INFO line per request (thousands in one annotate run)."""


class _InfoToDebug(logging.Filter):
    """Turns a per-request INFO record into DEBUG: shown with ``-v`` (vlmgloc at DEBUG), dropped otherwise."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno != logging.INFO:
            return True
        record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return logging.getLogger("vlmgloc").isEnabledFor(logging.DEBUG)


_INFO_TO_DEBUG = _InfoToDebug()


def quiet_request_logs() -> None:
    """Per-request INFO lines of the HTTP clients and SDKs become DEBUG (``VlmClient`` logs a periodic
    summary at INFO instead); idempotent."""
    for name in REQUEST_LOGGERS:
        logger = logging.getLogger(name)
        if _INFO_TO_DEBUG not in logger.filters:
            logger.addFilter(_INFO_TO_DEBUG)


def bounded_http_client(base_url: str) -> httpx2.Client:
    """An ``httpx2.Client`` for ``base_url`` whose requests obey :func:`request_budget` (see the module doc)."""
    import httpx2

    quiet_request_logs()

    proxy = _environment_proxy(base_url)
    try:
        transport = httpx2.HTTPTransport(proxy=proxy, retries=0)
    except ImportError as error:  # a SOCKS proxy without its extra installed
        log.warning("cannot use the proxy %s (%s); connecting directly", proxy, error)
        transport = httpx2.HTTPTransport(retries=0)
    pool = transport._pool
    pool._network_backend = _backend(pool._network_backend)
    return httpx2.Client(transport=transport, follow_redirects=False)
