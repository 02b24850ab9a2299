"""Recordings written under a partial name, so that no failed or interrupted run replaces an earlier file.

A recorder writes ``OUT.partial`` while the run goes on. When the run ends well the partial file is
renamed to ``OUT`` (replacing an earlier recording: the user asked for a new one). When it fails or is
interrupted (Ctrl-C, an error), ``OUT`` is left as it was and what was recorded, finished so that it
reads back, is renamed to ``STEM.interrupted.SUFFIX`` beside it (``run.interrupted.mcap``), with a
warning that says where it is; a run that recorded no step leaves nothing behind. A process killed
outright (``kill -9``) leaves ``OUT.partial``; ``OUT`` is intact either way.
"""

from __future__ import annotations

import logging
from pathlib import Path

__all__ = ["partial_path", "interrupted_path", "finish_partial"]

log = logging.getLogger(__name__)


def _free(path: Path) -> Path:
    """``path``, or ``NAME-2.SUFFIX``, ``NAME-3.SUFFIX``... when it exists (never an earlier file)."""
    if not path.exists():
        return path
    n = 2
    while True:
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not candidate.exists():
            return candidate
        n += 1


def partial_path(path: Path) -> Path:
    """Where a recording of ``path`` is written while the run goes on (``run.mcap.partial``)."""
    return _free(path.with_name(path.name + ".partial"))


def interrupted_path(path: Path) -> Path:
    """Where an interrupted recording of ``path`` is kept (``run.interrupted.mcap``), a name not taken yet."""
    return _free(path.with_name(f"{path.stem}.interrupted{path.suffix}"))


def finish_partial(partial: Path, final: Path, complete: bool, steps: int, what: str = "recording") -> Path | None:
    """Move a finished partial file to where it belongs; returns where it went (None: removed).

    ``complete``: the run ended well (``partial`` replaces ``final``). Otherwise ``final`` is kept as it
    was and ``partial`` goes to :func:`interrupted_path` (or is removed when ``steps`` is 0).
    """
    if complete:
        partial.replace(final)
        return final
    if steps == 0:
        partial.unlink(missing_ok=True)
        log.warning("%s: the run ended before its first step; no %s written", final, what)
        return None
    kept = interrupted_path(final)
    partial.replace(kept)
    earlier = f"the earlier {final.name} is unchanged" if final.exists() else f"{final.name} was not written"
    log.warning("%s: the run did not finish; %s, and the %d steps recorded are in %s", final, earlier, steps, kept)
    return kept
