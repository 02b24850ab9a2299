"""``update-map`` on a dataset: the update runs' claimed poses, then :func:`vlmgloc.semantic.update.update_map`.

Each update run's poses come from, in this order: ``ESTIMATES/NAME.states.jsonl`` (``--estimates``;
what ``localize`` writes beside ``NAME.tum``), the run's own ``sequences/NAME/states.jsonl`` (what the
live core's :class:`vlmgloc.live.shift_recorder.ShiftRecorder` records during a shift), or a fresh
localization with the current map through :func:`vlmgloc.pipeline.run` (the one localization driver).

A run's frames are parsed into camera-frame sightings once (:func:`vlmgloc.semantic.detections.sightings_from_frames`)
and kept beside the states ``update-map`` writes for the runs it localizes (``NEW_DIR/runs/NAME.sightings.npz``):
an update from ``--estimates NEW_DIR/runs`` reads neither the frames nor the annotations again, as long as the
frames file, the camera and the perception settings are the ones they were parsed from (their SHA-256 is the
file's key; anything else is parsed again). The file also keeps the run's track as read from the states
written beside it, keyed by their SHA-256, so that such an update parses no states either, until the states
file is edited or replaced.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
import zipfile
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Method
from vlmgloc.data.states import FrameState, StateTrack, read_states, states_path, write_states
from vlmgloc.errors import DatasetError, TrajectoryError
from vlmgloc.geometry import se2_compose
from vlmgloc.semantic.detections import Sightings, camera_mount_of, sightings_from_frames
from vlmgloc.semantic.semantic_map_io import ARRAYS_FILE
from vlmgloc.semantic.update import (
    ChangeReport,
    RunPoses,
    UpdateRules,
    map_checksum,
    sighting_rates,
    update_map,
)

if TYPE_CHECKING:
    from vlmgloc.config import PerceptionConfig
    from vlmgloc.data import CameraModel, Dataset, Frame
    from vlmgloc.localization import Localization
    from vlmgloc.semantic.semantic_map import SemanticMap

log = logging.getLogger(__name__)

__all__ = [
    "STATES_FILE",
    "MATCH_TOLERANCE_S",
    "UpdateResult",
    "poses_from_states",
    "sightings_key",
    "read_sightings",
    "write_sightings",
    "read_track",
    "mapping_camera_poses",
    "localize_run",
    "update_dataset_map",
]

STATES_FILE = "states.jsonl"
"""A sequence folder's own record of the localizer's claims (written by the shift recorder)."""
RUNS_DIR = "runs"
"""Where ``update-map`` keeps the states and sightings of the runs it localized (reuse them with ``--estimates NEW_DIR/runs``)."""
MATCH_TOLERANCE_S = 0.02
"""A states line belongs to the frame within this many seconds of its ``t``."""
SIGHTINGS_SUFFIX = ".sightings.npz"
"""A run's parsed sightings, beside its ``NAME.states.jsonl``."""
SIGHTINGS_VERSION = 1
"""The layout of a sightings file (part of its key: a file of another layout is parsed again)."""
TRACK_VERSION = 1
"""The layout of the track a sightings file may hold (part of its key: a track of another layout is read again)."""


@dataclass
class UpdateResult:
    semantic_map: SemanticMap
    report: ChangeReport
    out: Path


def poses_from_track(name: str, sightings: Sightings, track: StateTrack, source: str) -> RunPoses:
    """A run's claimed poses from its states, matched to its frames by time (unmatched: not confident)."""
    t = sightings.t
    nearest = np.clip(np.searchsorted(track.t, t), 1, len(track.t) - 1) if len(track.t) > 1 else np.zeros(len(t), int)
    if len(track.t) > 1:
        left = nearest - 1
        nearest = np.where(np.abs(track.t[left] - t) <= np.abs(track.t[nearest] - t), left, nearest)
    found = np.abs(track.t[nearest] - t) <= MATCH_TOLERANCE_S
    if not found.any():
        raise TrajectoryError(
            f"no line of the states file matches a frame time of sequence '{name}' "
            f"(frames {t[0]:.3f}-{t[-1]:.3f} s, states {track.t[0]:.3f}-{track.t[-1]:.3f} s)",
            path=source,
        )
    poses = np.where(found[:, None], track.poses[nearest], np.nan)
    confident = found & track.converged[nearest]
    sigma = np.where(found, RunPoses.sigma_of(track.covariances[nearest]), np.nan)
    return RunPoses(name, sightings, poses, confident, sigma, source=source)


def poses_from_states(name: str, sightings: Sightings, path: Path, saved: Path | None = None) -> RunPoses:
    """A run's claimed poses from a states file (:func:`poses_from_track`), read from the sightings file
    ``saved`` when it holds the track of this very file (:func:`read_track`)."""
    track = read_track(saved, path) if saved is not None else None
    if track is None:
        states = read_states(path)
        if not states:
            raise TrajectoryError("the states file is empty", path=path)
        track = StateTrack.from_states(states)
    return poses_from_track(name, sightings, track, str(path))


def _sha256_of(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as error:
        raise TrajectoryError(f"cannot read the states file: {error}", path=path) from None


def sightings_key(frames_path: Path, camera: CameraModel, domain: str, perception: PerceptionConfig) -> str:
    """SHA-256 of what a run's sightings are parsed from: its frames file, the camera, the domain, the
    perception settings (and the sightings file's layout)."""
    digest = hashlib.sha256()
    settings = {
        "version": SIGHTINGS_VERSION,
        "domain": domain,
        "camera": camera.model_dump(mode="json"),
        "perception": perception.model_dump(mode="json"),
    }
    digest.update(json.dumps(settings, sort_keys=True).encode())
    try:
        digest.update(frames_path.read_bytes())
    except OSError as error:
        raise DatasetError(f"cannot read the frames: {error}", path=frames_path) from None
    return digest.hexdigest()


def write_sightings(path: Path, sightings: Sightings, key: str, states: Path | None = None) -> None:
    """Save a run's sightings (``.npz``, no pickles) under ``key`` (:func:`sightings_key`), atomically;
    with ``states`` (the run's states file) also its track as read from that file, under the file's
    SHA-256 (:func:`read_track`)."""
    from vlmgloc.jsonio import atomic_file

    text = json.dumps([sightings.texts, sightings.perms, sightings.classes, dict(sightings.skipped)])
    track: dict[str, Any] = {}
    if states is not None:
        read = StateTrack.from_states(read_states(states))
        track = {
            "track_key": np.array(f"{TRACK_VERSION}:{_sha256_of(states)}"),
            "track_t": read.t,
            "track_state": read.state,
            "track_poses": read.poses,
            "track_covariances": read.covariances,
        }
    with atomic_file(path) as out:
        np.savez(
            out,
            **track,
            key=np.array(key),
            t=sightings.t,
            annotated=sightings.annotated,
            answered=sightings.answered,
            frame=sightings.frame,
            bearing=sightings.bearing,
            range_m=sightings.range_m,
            span=sightings.span,
            passes=sightings.passes,
            text=np.frombuffer(text.encode("utf-8"), dtype=np.uint8),
        )


def read_sightings(path: Path, key: str) -> Sightings | None:
    """A run's saved sightings, or None (logged) when the file is missing, unreadable or not parsed
    from what ``key`` describes (then the frames are parsed again)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            if str(npz["key"]) != key:
                log.info(
                    "%s: the frames, camera or perception settings changed since it was written; parsing again", path
                )
                return None
            texts, perms, classes, skipped = json.loads(npz["text"].tobytes().decode("utf-8"))
            sightings = Sightings(
                npz["t"],
                npz["annotated"],
                npz["answered"],
                npz["frame"],
                npz["bearing"],
                npz["range_m"],
                npz["span"],
                list(texts),
                list(perms),
                list(classes),
                npz["passes"],
                Counter(skipped),
            )
    except (KeyError, ValueError, TypeError, OSError, UnicodeDecodeError, zipfile.BadZipFile) as error:
        log.warning("%s: unreadable sightings (%s: %s); parsing the frames again", path, type(error).__name__, error)
        return None
    per_sighting = (sightings.frame, sightings.bearing, sightings.range_m, sightings.span, sightings.passes)
    lengths = {len(a) for a in per_sighting} | {len(sightings.texts), len(sightings.perms), len(sightings.classes)}
    n = len(sightings.t)
    frame = sightings.frame
    if (
        len(lengths) != 1
        or not (n == len(sightings.annotated) == len(sightings.answered))
        or frame.dtype.kind not in "iu"
        or (frame.size and (int(frame.min()) < 0 or int(frame.max()) >= n))
    ):
        log.warning("%s: inconsistent sightings (lengths or frame numbers); parsing the frames again", path)
        return None
    return sightings


def read_track(path: Path, states: Path) -> StateTrack | None:
    """The track saved with a run's sightings (:func:`write_sightings`), or None when the file holds none
    or one read from another states file than ``states`` (compared by SHA-256: then ``states`` is read)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            if "track_key" not in npz.files or str(npz["track_key"]) != f"{TRACK_VERSION}:{_sha256_of(states)}":
                return None
            track = StateTrack(npz["track_t"], npz["track_state"], npz["track_poses"], npz["track_covariances"])
    except (KeyError, ValueError, TypeError, OSError, zipfile.BadZipFile) as error:
        log.warning("%s: unreadable track (%s: %s); reading %s", path, type(error).__name__, error, states.name)
        return None
    n = track.t.shape[0]
    if (
        track.t.ndim != 1
        or track.state.shape != (n,)
        or track.state.dtype.kind != "U"
        or track.poses.shape != (n, 3)
        or track.covariances.shape != (n, 3, 3)
        or n == 0
    ):
        log.warning("%s: inconsistent track; reading %s", path, states.name)
        return None
    return track


def localize_run(
    dataset: Dataset,
    name: str,
    frames: Sequence[Frame],
    sightings: Sightings,
    localization: Localization,
    seed: int,
) -> tuple[RunPoses, list[FrameState]]:
    """Localize one update run with the current map through :func:`vlmgloc.pipeline.run` (the live core):
    its claims, and its states (``update-map`` keeps them in ``NEW_DIR/runs`` for ``--estimates``)."""
    from vlmgloc import pipeline

    result = pipeline.run(
        dataset,
        name,
        Method.VLMGLOC,
        localization.config,
        seed=seed,
        frames=frames,
        localization=localization,
        save_config=False,
    )
    states = result.run.states()
    return poses_from_track(name, sightings, StateTrack.from_states(states), "localized"), states


def mapping_camera_poses(dataset: Dataset) -> NDArray[np.float64]:
    """(M, 3) camera poses of the mapping sequences' annotated frames with a ground-truth pose: where
    the mapping run could have sighted each landmark (its sighting rate, :func:`sighting_rates`).
    A map built by ``build-map`` keeps them (``mapping_viewpoints``); this reads them for one saved without."""
    rows = [
        frame.gt
        for sequence in dataset.mapping_sequences()
        for frame in sequence.frames()
        if frame.gt is not None and any(a is not None for a in [frame.annotation, *(frame.extra_annotations or [])])
    ]
    poses = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    mount = camera_mount_of(dataset)
    return poses if mount is None else se2_compose(poses, np.asarray(mount, dtype=np.float64))


def update_dataset_map(
    dataset: Dataset,
    localization: Localization,
    map_folder: Path,
    out: Path,
    sequences: Sequence[str] | None = None,
    estimates: Path | None = None,
    rules: UpdateRules | None = None,
    seed: int = 0,
    say: Callable[[str], None] | None = None,
) -> UpdateResult:
    """Update ``localization``'s map (saved in ``map_folder``) from ``sequences`` (default: the dataset's
    update runs) into ``out``.

    ``localization`` (:func:`vlmgloc.localization.open_localization` for VLM-GLoc) localizes runs that
    come without estimates; its encoder encodes the new scene strings. The parent map's folder is only
    read; ``out`` must be another folder.
    """
    semantic_map, encoder, config = localization.semantic_map, localization.encoder, localization.config
    if semantic_map is None or encoder is None:
        raise DatasetError("update-map needs a VLM-GLoc setup (a semantic map and its encoder)", path=map_folder)
    names = list(sequences) if sequences else dataset.update_names
    if not names:
        raise DatasetError(
            "no update run: the dataset lists no `update` sequences (dataset.yaml sequences.update) and none was "
            "given with --sequence",
            path=dataset.root / "dataset.yaml",
        )
    if out.resolve() == map_folder.resolve():
        raise DatasetError("--out is the map being updated; the original map is never overwritten", path=out)
    dataset.check_output(out, folder=True)
    parent = map_checksum(map_folder)
    runs: list[RunPoses] = []
    started = time.perf_counter()
    localize_s = 0.0
    for i, name in enumerate(names):
        sequence = dataset.sequence(name)
        saved = estimates / f"{name}{SIGHTINGS_SUFFIX}" if estimates is not None else None
        key = None
        sightings = None
        if saved is not None and saved.is_file():
            key = sightings_key(sequence.frames_path, dataset.camera, dataset.domain, config.perception)
            sightings = read_sightings(saved, key)
        frames = None if sightings is not None else sequence.load()
        if frames is not None:
            sightings = sightings_from_frames(frames, dataset.camera, dataset.domain, config.perception)
        if sightings is None or not len(sightings.t):
            raise DatasetError(f"update run '{name}' has no usable frames", path=sequence.frames_path)
        given = estimates / f"{name}.states.jsonl" if estimates is not None else None
        if given is not None and not given.is_file():
            raise TrajectoryError(
                f"no states file for update run '{name}' in --estimates (expected {given.name}, written beside "
                f"{name}.tum by localize)",
                path=estimates,
            )
        recorded = sequence.folder / STATES_FILE
        if given is not None:
            run = poses_from_states(name, sightings, given, saved)
        elif recorded.is_file():
            run = poses_from_states(name, sightings, recorded)
        else:
            frames = sequence.load() if frames is None else frames
            if say is not None:
                say(f"localizing update run {name} ({len(frames)} frames) with the current map")
            t0 = time.perf_counter()
            run, states = localize_run(dataset, name, frames, sightings, localization, seed + i)
            localize_s += time.perf_counter() - t0
            written = write_states(states_path(out / RUNS_DIR / f"{name}.tum"), states)
            if key is None:
                key = sightings_key(sequence.frames_path, dataset.camera, dataset.domain, config.perception)
            write_sightings(out / RUNS_DIR / f"{name}{SIGHTINGS_SUFFIX}", sightings, key, written)
        runs.append(run)
    rules = rules or UpdateRules()
    visibility = semantic_map.visibility
    viewpoints = semantic_map.mapping_viewpoints
    if viewpoints is None and visibility is not None:
        log.info("the map records no mapping viewpoints (saved by an older vlmgloc): reading the mapping run")
        viewpoints = mapping_camera_poses(dataset)
    base_rates = (
        sighting_rates(semantic_map.landmarks, viewpoints, dataset.map, visibility.fov_deg, rules)
        if visibility is not None and viewpoints is not None
        else None
    )
    read_s = time.perf_counter() - started - localize_s
    updated, report = update_map(
        semantic_map,
        runs,
        dataset.map,
        config,
        encoder,
        dataset.domain,
        rules,
        camera_mount_of(dataset),
        parent=parent,
        base_rates=base_rates,
    )
    report.localize_s = localize_s
    report.evidence_s += read_s
    updated.lineage[-1]["parent_folder"] = str(map_folder.resolve())
    updated.save(out, reuse_arrays=map_folder / ARRAYS_FILE)  # unchanged arrays are copied, not compressed again
    from vlmgloc.jsonio import atomic_write_text, dumps_json

    atomic_write_text(out / "update_report.json", dumps_json(report.to_dict(), indent=1))
    log.info("updated semantic map saved to %s", out)
    return UpdateResult(updated, report, out)
