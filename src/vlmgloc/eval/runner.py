"""Scheduling of evaluation runs: methods x sequences x seeds, in parallel, resumable.

This module knows nothing about localization: it takes a list of :class:`RunSpec`, a picklable task
``task(context, spec) -> dict`` and a picklable ``context`` (what every worker needs to load once),
runs the specs that have no finished record yet, and saves one JSON record per run in
``OUT/runs/`` the moment it finishes. An interrupted evaluation therefore resumes where it stopped:
a run is identified by method, variant, sequence, seed and a hash of everything that changes its result.

Executors: ``local`` (default) is a :class:`concurrent.futures.ProcessPoolExecutor` with one worker per
core (one worker runs inline, in this process); ``ray`` (the ``scale`` extra, imported lazily) spreads
the same tasks over a Ray cluster.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from vlmgloc.errors import MissingDependencyError, VlmGlocError
from vlmgloc.jsonio import atomic_write_text, dumps_json

__all__ = [
    "RunSpec",
    "RunStore",
    "RunFailure",
    "RunTask",
    "Executor",
    "config_hash",
    "execute_runs",
    "default_workers",
    "atomic_write_text",
]

log = logging.getLogger(__name__)

Executor = Literal["local", "ray"]
RunTask = Callable[[Any, "RunSpec"], dict[str, Any]]

_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def config_hash(*parts: Any) -> str:
    """A short stable hash of JSON-serializable parts (sorted keys), for run identities and caches."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


@dataclass(frozen=True, order=True)
class RunSpec:
    """One run: a method (in a named configuration variant) on one sequence with one seed."""

    method: str
    variant: str
    sequence: str
    seed: int
    config_hash: str

    @property
    def run_id(self) -> str:
        return f"{self.method}__{self.variant}__{self.sequence}__seed{self.seed}__{self.config_hash}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "method": self.method,
            "variant": self.variant,
            "sequence": self.sequence,
            "seed": self.seed,
            "config_hash": self.config_hash,
        }


class RunStore:
    """The finished-run records of one output folder (``OUT/runs/<run_id>.json``)."""

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.runs_dir = self.out_dir / "runs"

    def path(self, spec: RunSpec) -> Path:
        return self.runs_dir / f"{spec.run_id}.json"

    def is_done(self, spec: RunSpec) -> bool:
        return self.path(spec).is_file()

    def save(self, spec: RunSpec, record: dict[str, Any]) -> Path:
        data = {**record, **spec.to_dict()}
        return atomic_write_text(self.path(spec), dumps_json(data, indent=1))

    def load(self, spec: RunSpec) -> dict[str, Any]:
        path = self.path(spec)
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise VlmGlocError(f"cannot read run record ({error}); delete it to recompute the run", path=path) from None

    def pending(self, specs: Sequence[RunSpec]) -> list[RunSpec]:
        return [s for s in specs if not self.is_done(s)]


@dataclass(frozen=True)
class RunFailure:
    """A run whose task raised; it has no record, so the next evaluation retries it."""

    spec: RunSpec
    message: str


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


_WORKER_CONTEXT: Any = None


def _init_worker(context: Any) -> None:
    global _WORKER_CONTEXT
    _WORKER_CONTEXT = context


def _guarded(task: RunTask, context: Any, spec: RunSpec) -> tuple[RunSpec, dict[str, Any] | None, str | None]:
    try:
        return spec, task(context, spec), None
    except Exception as error:  # a failing run must not take the other runs down with it
        detail = "".join(traceback.format_exception_only(type(error), error)).strip()
        if not isinstance(error, VlmGlocError):
            detail += "\n" + traceback.format_exc(limit=6)
        return spec, None, detail


def _worker_call(task: RunTask, spec: RunSpec) -> tuple[RunSpec, dict[str, Any] | None, str | None]:
    return _guarded(task, _WORKER_CONTEXT, spec)


@contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Workers inherit one BLAS/numba thread each, so N workers use N cores, not N squared."""
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    for key in _THREAD_ENV:
        os.environ[key] = "1"
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@contextmanager
def _progress(total: int, description: str, enabled: bool) -> Iterator[Callable[[], None]]:
    if not enabled or total == 0:
        yield lambda: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=False) as bar:
        handle = bar.add_task(description, total=total)
        yield lambda: bar.advance(handle)


def execute_runs(
    specs: Sequence[RunSpec],
    task: RunTask,
    context: Any,
    store: RunStore,
    executor: Executor = "local",
    workers: int | None = None,
    progress: bool = True,
    description: str = "runs",
    mp_context: str = "spawn",
) -> list[RunFailure]:
    """Run every spec without a finished record, saving each record as soon as its run finishes.

    Args:
        specs: the runs wanted; those already in ``store`` are skipped (resume).
        task: ``task(context, spec) -> record`` (a module-level function: it crosses processes).
        context: everything a worker needs, loaded once per worker process by the task.
        executor: ``local`` process pool (default) or ``ray``.
        workers: parallel workers (default: one per core); 1 runs inline in this process.

    Returns:
        The runs that failed (with their error text); they are retried next time.
    """
    unique = sorted(set(specs))
    todo = store.pending(unique)
    skipped = len(unique) - len(todo)
    if skipped:
        log.info(
            "%d of %d runs already finished in %s; running the other %d",
            skipped,
            len(unique),
            store.runs_dir,
            len(todo),
        )
    if not todo:
        return []
    n_workers = max(1, min(workers or default_workers(), len(todo)))
    if executor == "ray":
        return _execute_ray(todo, task, context, store, n_workers, progress, description)
    if executor != "local":
        raise VlmGlocError(f"unknown executor '{executor}' (choose local or ray)")
    failures: list[RunFailure] = []
    with _progress(len(todo), description, progress) as advance:

        def finish(result: tuple[RunSpec, dict[str, Any] | None, str | None]) -> None:
            spec, record, error = result
            if error is not None:
                log.error("run %s failed: %s", spec.run_id, error)
                failures.append(RunFailure(spec, error))
            else:
                store.save(spec, record or {})
            advance()

        if n_workers == 1:
            for spec in todo:
                finish(_guarded(task, context, spec))
            return failures
        import multiprocessing

        with _single_threaded_children():
            pool = ProcessPoolExecutor(
                max_workers=n_workers,
                mp_context=multiprocessing.get_context(mp_context),
                initializer=_init_worker,
                initargs=(context,),
            )
            try:
                pending: set[Future[tuple[RunSpec, dict[str, Any] | None, str | None]]] = {
                    pool.submit(_worker_call, task, spec) for spec in todo
                }
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        finish(future.result())
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
    return failures


def _execute_ray(
    todo: list[RunSpec], task: RunTask, context: Any, store: RunStore, n_workers: int, progress: bool, description: str
) -> list[RunFailure]:
    try:
        import ray
    except ImportError:
        raise MissingDependencyError.for_extra("ray", "scale") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(
            num_cpus=n_workers,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {k: "1" for k in _THREAD_ENV}},
        )
    remote = ray.remote(num_cpus=1)(_guarded)
    context_ref = ray.put(context)
    failures: list[RunFailure] = []
    started = time.perf_counter()
    try:
        with _progress(len(todo), f"{description} (ray)", progress) as advance:
            pending = [remote.remote(task, context_ref, spec) for spec in todo]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                spec, record, error = ray.get(done[0])
                if error is not None:
                    log.error("run %s failed: %s", spec.run_id, error)
                    failures.append(RunFailure(spec, error))
                else:
                    store.save(spec, record or {})
                advance()
    finally:
        if started_here:
            ray.shutdown()
    log.debug("ray executed %d runs in %.1f s", len(todo), time.perf_counter() - started)
    return failures
