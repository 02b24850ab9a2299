"""Refresh a semantic map from the robot's own later runs (``vlmgloc update-map``).

An update run has odometry, scans and annotations but no ground truth, so its detections are placed
with the poses the localizer itself claimed, and only where it claimed to be sure:

1. **Confidence gate.** A frame counts only when its state is ``converged`` (``Estimate.converged``
   or a states file's ``converged``) and, when a covariance is given, its position sigma is at most
   ``max_position_sigma_m``. A stricter convergence rule only removes frames, never adds them.
2. **Run sanity.** The run's confident sightings of landmarks that do not move (``S``; all landmarks
   where the domain has no permanence tags) must agree with the map: the share that lands within
   ``match_radius_m`` of a landmark of the same object is the run's *agreement*. A run below
   ``min_agreement`` was localized wrongly (a kidnap, a wrong mode) and is rejected and reported;
   windows of ``window_frames`` confident frames below it are dropped from accepted runs.
3. **Consistency across runs.** A change counts only when ``min_runs`` accepted runs show it:
   unmatched sightings fused into one object, sighted in at least the build's ``min_observations``
   frames in each of ``min_runs`` runs, are *added* (or *move* a retired landmark of the same object).
   A run sees what it has in view (within ``view_range_m``, not occluded) at each landmark's own
   sighting rate on the mapping run (:func:`sighting_rates`), scaled to the run (:func:`run_misses`);
   it *misses* a landmark it should have sighted at least ``min_expected`` times but sighted at most
   ``miss_ratio`` of that. A landmark is *retired* when ``min_runs`` runs miss it and more runs miss it
   than see it; a static landmark needs ``static_min_runs`` missing runs and no run that saw it. A
   landmark the mapping run itself saw fewer than ``min_sightings_to_retire`` times is never retired.
   In a dense store a VLM names a few of the products in view, each at its own rate: a fixed share of
   the frames in view would call half of an unchanged store's products missed. Dynamic sightings
   (``D``) are never mapped.
4. **Partial rebuild.** Only the lattice points within the camera range of a changed position are
   raycast again, and only scene strings the map does not hold yet are encoded
   (:func:`update_semantic_map`); the result equals a full rebuild from the new landmarks.

Pure map maths lives here; :mod:`vlmgloc.commands.update_map` does the I/O.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.spatial import cKDTree

from vlmgloc.config import Config, SemanticMapConfig
from vlmgloc.errors import SemanticMapError
from vlmgloc.geometry import largest_xy_std, se2_compose
from vlmgloc.semantic.build import cell_scenes, class_vectors_of, encode_unique
from vlmgloc.semantic.detections import Detections, Sightings
from vlmgloc.semantic.landmarks import ItemLabels, Landmark, fuse_detections_with_members, same_object_pairs
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.semantic.semantic_map_io import META_FILE
from vlmgloc.semantic.visibility import VisibilityTable, unoccluded_pairs, visible_landmarks

if TYPE_CHECKING:
    from vlmgloc.maps import OccupancyMap
    from vlmgloc.semantic.encoder import TextEncoder

log = logging.getLogger(__name__)

__all__ = [
    "UpdateRules",
    "RunPoses",
    "RunEvidence",
    "ChangeReport",
    "run_evidence",
    "decide_changes",
    "sighting_rates",
    "expected_rates",
    "run_misses",
    "update_semantic_map",
    "update_map",
    "map_checksum",
]


MAX_VARIANTS = 12
"""A sighting matches a landmark when it names the same object as its label or one of its most frequent variants."""


@dataclass(frozen=True)
class UpdateRules:
    """The thresholds of an update (see the module docstring for what each rule does)."""

    min_runs: int = 2
    match_radius_m: float = 1.0
    view_range_m: float = 6.0
    min_in_view: int = 5
    min_expected: float = 5.0
    miss_ratio: float = 0.2
    static_min_runs: int = 3
    min_agreement: float = 0.3
    min_sightings_to_retire: int = 10
    window_frames: int = 50
    min_window_sightings: int = 8
    max_position_sigma_m: float = 1.0

    def __post_init__(self) -> None:
        if self.min_runs < 1 or self.static_min_runs < self.min_runs:
            raise SemanticMapError(
                f"min_runs must be >= 1 and static_min_runs >= min_runs, got {self.min_runs} / {self.static_min_runs}"
            )
        for name in ("match_radius_m", "view_range_m", "max_position_sigma_m"):
            if not getattr(self, name) > 0.0:
                raise SemanticMapError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("miss_ratio", "min_agreement"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise SemanticMapError(f"{name} must be within 0..1, got {getattr(self, name)}")


@dataclass
class RunPoses:
    """One update run's sightings with the poses its localizer claimed and whether it claimed certainty.

    Attributes:
        name: the sequence name.
        sightings: the run's frames parsed into camera-frame sightings
            (:func:`vlmgloc.semantic.detections.sightings_from_frames`; any ``gt`` is ignored).
        poses: (N, 3) claimed pose per frame, NaN where there was none.
        confident: (N,) the localizer's own ``converged`` claim per frame.
        sigma_m: (N,) position sigma of the claimed covariance (sqrt of the larger xy eigenvalue), NaN when unknown.
        source: where the poses came from ("localized", or the states file).
    """

    name: str
    sightings: Sightings
    poses: NDArray[np.float64]
    confident: NDArray[np.bool_]
    sigma_m: NDArray[np.float64]
    source: str = "localized"

    def __post_init__(self) -> None:
        n = self.n_frames
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 3)
        self.confident = np.asarray(self.confident, dtype=bool).reshape(-1)
        self.sigma_m = np.asarray(self.sigma_m, dtype=np.float64).reshape(-1)
        if not (self.poses.shape[0] == self.confident.shape[0] == self.sigma_m.shape[0] == n):
            raise SemanticMapError(
                f"run '{self.name}': {n} frames but {self.poses.shape[0]} poses, {self.confident.shape[0]} states"
            )

    @property
    def n_frames(self) -> int:
        return len(self.sightings.t)

    @staticmethod
    def sigma_of(covariances: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N,) sqrt of the larger eigenvalue of each (N, 3, 3) covariance's xy block (NaN rows stay NaN)."""
        return largest_xy_std(np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3))


@dataclass
class RunEvidence:
    """What one update run says about the map (landmark arrays are indexed like the map's landmarks).

    Attributes:
        name: the sequence.
        n_frames, n_confident, n_used: frames, frames passing the confidence gate, frames kept after
            the window check.
        agreement: share of the run's confident static sightings that match a landmark (NaN: none to judge).
        accepted: whether the run passed the sanity check; ``reason`` says why not.
        in_view: (L,) used annotated frames in which each landmark was in view.
        seen: (L,) of those, frames in which it was also sighted.
        unmatched: the used sightings that match no landmark (candidates for new or moved objects).
    """

    name: str
    n_frames: int
    n_confident: int
    n_used: int
    agreement: float
    accepted: bool
    reason: str
    in_view: NDArray[np.int64]
    seen: NDArray[np.int64]
    unmatched: Detections
    windows_dropped: int = 0

    def summary(self) -> dict[str, Any]:
        return {
            "sequence": self.name,
            "frames": self.n_frames,
            "confident_frames": self.n_confident,
            "used_frames": self.n_used,
            "windows_dropped": self.windows_dropped,
            "agreement": None if not math.isfinite(self.agreement) else round(self.agreement, 4),
            "accepted": self.accepted,
            "reason": self.reason,
        }


@dataclass
class ChangeReport:
    """What an update changed and what it cost."""

    added: list[dict[str, Any]] = field(default_factory=list)
    moved: list[dict[str, Any]] = field(default_factory=list)
    retired: list[dict[str, Any]] = field(default_factory=list)
    runs: list[dict[str, Any]] = field(default_factory=list)
    cells_recomputed: int = 0
    cells_total: int = 0
    strings_encoded: int = 0
    strings_total: int = 0
    localize_s: float = 0.0
    evidence_s: float = 0.0
    rebuild_s: float = 0.0

    @property
    def changed(self) -> bool:
        return bool(self.added or self.moved or self.retired)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["counts"] = {"added": len(self.added), "moved": len(self.moved), "retired": len(self.retired)}
        return data

    def lines(self) -> list[str]:
        """A short human summary (the command prints it)."""
        out = [
            f"{r['sequence']}: {r['confident_frames']}/{r['frames']} confident frames, agreement "
            f"{'-' if r['agreement'] is None else format(r['agreement'], '.2f')}, "
            + ("accepted" if r["accepted"] else f"REJECTED ({r['reason']})")
            for r in self.runs
        ]
        out.append(f"added {len(self.added)}, moved {len(self.moved)}, retired {len(self.retired)} landmarks")
        out.append(
            f"re-raycast {self.cells_recomputed} of {self.cells_total} cells, encoded {self.strings_encoded} new "
            f"strings ({self.strings_total} in the map); {self.localize_s:.1f} s localizing, "
            f"{self.evidence_s + self.rebuild_s:.1f} s updating"
        )
        return out


# --------------------------------------------------------------------------- evidence of one run
def _camera_poses(poses: NDArray[np.float64], mount: tuple[float, float, float] | None) -> NDArray[np.float64]:
    return poses if mount is None else se2_compose(poses, np.asarray(mount, dtype=np.float64))


def _in_view_pairs(
    camera_poses: NDArray[np.float64],
    landmarks_xy: NDArray[np.float64],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    view_range_m: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(pose, landmark) pairs with the landmark inside the camera cone, within range and unoccluded."""
    point, landmark, _, _ = unoccluded_pairs(
        camera_poses[:, :2], landmarks_xy, occupancy_map, view_range_m, headings=camera_poses[:, 2], fov_deg=fov_deg
    )
    return point, landmark


def _matches(
    detections: Detections, landmarks: Sequence[Landmark], radius: float, cfg: SemanticMapConfig
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(detection, landmark) pairs within ``radius`` that name one object (label variants and class).

    A run repeats its texts frame after frame and the runs sight one object in many frames, so each
    distinct (sighting text and class, landmark) pair is judged once, and only when the text shares a
    content word with one of the landmark's names (a token Dice of 0 is below any positive
    ``label_similarity``) or has none (then only the same text names it), and whose class does not
    disagree with the landmark's (the fusion's rule; all of a landmark's names carry its class): in a
    dense store most sightings lie near a dozen landmarks of other products, which share no word with
    them or belong to another category.
    """
    if len(detections) == 0 or not landmarks:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lm_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64)
    near = cKDTree(detections.xy).sparse_distance_matrix(cKDTree(lm_xy), radius, output_type="ndarray")
    det, lm = near["i"].astype(np.int64), near["j"].astype(np.int64)
    if det.size == 0:
        return det, lm
    n_lm = len(landmarks)
    names: list[str] = []
    name_classes: list[str | None] = []
    name_of: list[int] = []
    for j, landmark in enumerate(landmarks):
        for text in dict.fromkeys([landmark.label, *landmark.variants[:MAX_VARIANTS]]):
            names.append(text)
            name_classes.append(landmark.cls)
            name_of.append(j)
    # items: the distinct (text, class) of the sightings and the landmarks' names
    items: dict[tuple[str, str | None], int] = {}
    det_item = np.array(
        [items.setdefault(key, len(items)) for key in zip(detections.texts, detections.classes)], dtype=np.int64
    )
    name_item = np.array([items.setdefault(key, len(items)) for key in zip(names, name_classes)], dtype=np.int64)
    labels = ItemLabels.of([text for text, _ in items], [cls for _, cls in items], detections.domain)
    text_lm, text_lm_of_pair = np.unique(det_item[det] * n_lm + lm, return_inverse=True)
    pair_item, pair_lm = text_lm // n_lm, text_lm % n_lm
    name_owner = np.asarray(name_of, dtype=np.int64)
    first_name = np.searchsorted(name_owner, np.arange(n_lm))
    # a landmark's names all carry its class: where both classes are known and differ, no name can match
    item_cls, lm_cls = labels.cls_id[pair_item], labels.cls_id[name_item[first_name]][pair_lm]
    judged = np.flatnonzero((item_cls < 0) | (lm_cls < 0) | (item_cls == lm_cls))
    if cfg.label_similarity > 0.0:
        item_tokens = labels.item_tokens()
        owner = sparse.csr_matrix(
            (np.ones(name_owner.size, dtype=np.float32), (name_owner, np.arange(name_owner.size))),
            shape=(n_lm, name_owner.size),
        )
        landmark_words = owner @ item_tokens[name_item]  # (landmarks x vocabulary) words of any of its names
        judged_item, judged_lm = pair_item[judged], pair_lm[judged]
        shared = np.asarray(item_tokens[judged_item].multiply(landmark_words[judged_lm]).sum(axis=1)).ravel() > 0
        wordless = np.asarray(item_tokens.sum(axis=1)).ravel() == 0
        judged = judged[shared | wordless[judged_item]]
    # each judged (item, landmark) pair against each of the landmark's names
    repeat = np.bincount(name_owner, minlength=n_lm)[pair_lm[judged]]
    pair_of_name = np.repeat(judged, repeat)
    offsets = np.arange(pair_of_name.size) - np.repeat(np.cumsum(repeat) - repeat, repeat)
    pair_name = first_name[pair_lm[pair_of_name]] + offsets
    same_name = labels.same_object(np.column_stack([pair_item[pair_of_name], name_item[pair_name]]), cfg)
    same_text_lm = np.zeros(text_lm.size, dtype=bool)
    same_text_lm[pair_of_name[same_name]] = True  # the sighting's text names the landmark by one of its names
    same = same_text_lm[text_lm_of_pair.ravel()]
    keys = np.unique(det[same] * n_lm + lm[same])
    return keys // n_lm, keys % n_lm


def _judged(landmarks: Sequence[Landmark]) -> NDArray[np.bool_]:
    """(L,) landmarks a run's sanity is judged on: the static ones (all when no landmark is tagged S)."""
    static = np.array([lm.perm == "S" for lm in landmarks], dtype=bool)
    return static if static.any() else np.ones(len(landmarks), dtype=bool)


def run_evidence(
    run: RunPoses,
    landmarks: Sequence[Landmark],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    config: Config,
    rules: UpdateRules,
    domain: str,
    camera_mount: tuple[float, float, float] | None = None,
    first_frame: int = 0,
) -> RunEvidence:
    """Place one run's confident sightings with its claimed poses and compare them with ``landmarks``.

    Sightings are numbered from ``first_frame`` (frame ``first_frame + i`` is the run's frame ``i``), so
    the unmatched sightings of several runs can be fused together.
    """
    index, detections = _confident_detections(run, rules, domain, camera_mount)
    det_idx, lm_idx = _matches(detections, landmarks, rules.match_radius_m, config.semantic_map)
    return _evidence(
        run, index, detections, det_idx, lm_idx, landmarks, occupancy_map, fov_deg, rules, camera_mount, first_frame
    )


def _confident_detections(
    run: RunPoses, rules: UpdateRules, domain: str, camera_mount: tuple[float, float, float] | None
) -> tuple[NDArray[np.int64], Detections]:
    """The frames passing the confidence gate, and their non-dynamic sightings placed with the claimed
    poses (numbered by their frame's position among those frames)."""
    sigma_ok = ~(run.sigma_m > rules.max_position_sigma_m)  # NaN (unknown) passes
    confident = run.confident & np.all(np.isfinite(run.poses), axis=1) & sigma_ok
    index = np.flatnonzero(confident)
    sightings = run.sightings
    placed = confident[sightings.frame] & np.array([p != "D" for p in sightings.perms], dtype=bool)
    frame_of = sightings.frame[placed]
    local = np.searchsorted(index, frame_of)  # index into ``index``
    return index, sightings.placed(placed, run.poses[frame_of], local, domain, camera_mount)


def _evidence(
    run: RunPoses,
    index: NDArray[np.int64],
    detections: Detections,
    det_idx: NDArray[np.int64],
    lm_idx: NDArray[np.int64],
    landmarks: Sequence[Landmark],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    rules: UpdateRules,
    camera_mount: tuple[float, float, float] | None,
    first_frame: int,
) -> RunEvidence:
    """:func:`run_evidence` from the run's confident frames ``index``, their ``detections`` and the
    (detection, landmark) pairs that name one object."""
    n_lm = len(landmarks)
    n = run.n_frames
    local = detections.frames  # index into ``index``
    matched = np.zeros(len(detections), dtype=bool)
    matched[det_idx] = True
    judged_lm = _judged(landmarks)
    static_det = np.array(
        [p == "S" for p in detections.perms] if judged_lm.sum() < n_lm else [True] * len(detections), dtype=bool
    )
    static_hit = np.zeros(len(detections), dtype=bool)
    static_hit[det_idx[judged_lm[lm_idx]]] = True

    # the window check: a stretch of confident frames whose static sightings disagree is dropped
    window_frames = max(rules.window_frames, 1)
    window = local // window_frames
    n_windows = -(-len(index) // window_frames)
    counts = np.bincount(window[static_det], minlength=n_windows)
    hits = np.bincount(window[static_det & static_hit], minlength=n_windows)
    bad_window = (counts >= rules.min_window_sightings) & (hits < rules.min_agreement * counts)
    judged_total = int(counts.sum())
    agreement = float(hits.sum() / judged_total) if judged_total else math.nan
    reason = ""
    if len(index) == 0:
        reason = "no confident frame"
    elif judged_total == 0:
        reason = "no sighting of a static landmark to check the run's poses with"
    elif agreement < rules.min_agreement:
        reason = (
            f"its confident sightings agree with {agreement:.0%} of the static landmarks' positions "
            f"(< {rules.min_agreement:.0%}): localized wrongly"
        )
    accepted = not reason
    used_det = ~bad_window[window] if window.size else np.zeros(0, dtype=bool)
    # every annotated confident frame outside a dropped window, an empty answer too: it names nothing in view
    annotated = run.sightings.annotated[index]
    frame_dropped = bad_window[np.arange(len(index)) // window_frames]
    used_frames = np.flatnonzero(annotated & ~frame_dropped) if accepted else np.zeros(0, dtype=np.int64)

    in_view = np.zeros(n_lm, dtype=np.int64)
    seen = np.zeros(n_lm, dtype=np.int64)
    if accepted and used_frames.size and n_lm:
        lm_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64)
        cams = _camera_poses(run.poses[index[used_frames]], camera_mount)
        point, lm = _in_view_pairs(cams, lm_xy, occupancy_map, fov_deg, rules.view_range_m)
        view_keys = used_frames[point] * n_lm + lm
        in_view = np.bincount(lm, minlength=n_lm).astype(np.int64)
        used_match = used_det[det_idx]
        seen_keys = np.unique(local[det_idx[used_match]] * n_lm + lm_idx[used_match])
        both = np.intersect1d(np.unique(view_keys), seen_keys)
        seen = np.bincount(both % n_lm, minlength=n_lm).astype(np.int64)
    unmatched = (
        detections.subset(~matched & used_det) if accepted else detections.subset(np.zeros(len(detections), dtype=bool))
    )
    unmatched.frames = unmatched.frames + first_frame
    n_used = int(used_frames.size) if accepted else 0
    log.info(
        "update run %s: %d frames, %d confident, agreement %s, %s",
        run.name,
        n,
        len(index),
        "-" if math.isnan(agreement) else f"{agreement:.2f}",
        "accepted" if accepted else f"rejected: {reason}",
    )
    return RunEvidence(
        run.name,
        n,
        len(index),
        n_used,
        agreement,
        accepted,
        reason,
        in_view,
        seen,
        unmatched,
        int(bad_window.sum()) if accepted else 0,
    )


# --------------------------------------------------------------------------- deciding the changes
def sighting_rates(
    landmarks: Sequence[Landmark],
    camera_poses: NDArray[np.float64],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    rules: UpdateRules,
) -> NDArray[np.float64]:
    """(L,) each landmark's sighting rate on the mapping run: the frames it was sighted in (its
    ``n_observations``) over the annotated mapping frames it was in view in (``camera_poses``, one row
    each); NaN where it was in view in fewer than ``rules.min_in_view`` of them."""
    n_lm = len(landmarks)
    rates = np.full(n_lm, np.nan)
    poses = np.asarray(camera_poses, dtype=np.float64).reshape(-1, 3)
    if n_lm == 0 or poses.shape[0] == 0:
        return rates
    lm_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64)
    _, lm = _in_view_pairs(poses, lm_xy, occupancy_map, fov_deg, rules.view_range_m)
    in_view = np.bincount(lm, minlength=n_lm)
    sighted = np.array([lm.n_observations for lm in landmarks], dtype=np.float64)
    known = in_view >= rules.min_in_view
    rates[known] = np.minimum(sighted[known] / in_view[known], 1.0)
    return rates


def expected_rates(landmarks: Sequence[Landmark], base_rates: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """(L,) the sighting rate each landmark is judged against: its own mapping-run rate, the mean of the
    known ones where it has none (added by an update, hardly in view when mapped), 1 when none is known
    (each run's calibration in :func:`run_misses` then sets the scale)."""
    rates = np.ones(len(landmarks)) if base_rates is None else np.asarray(base_rates, dtype=np.float64).copy()
    if rates.shape != (len(landmarks),):
        raise SemanticMapError(f"{rates.shape[0]} base rates for {len(landmarks)} landmarks")
    known = np.isfinite(rates)
    rates[~known] = float(rates[known].mean()) if known.any() else 1.0
    return rates


def run_misses(
    evidence: RunEvidence, rates: NDArray[np.float64], judged: NDArray[np.bool_], rules: UpdateRules
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(L,) whether the run missed each landmark, and whether it saw it.

    A run sees what it has in view at its own rate: the landmarks' rates times the run's calibration
    (its sightings of the ``judged`` landmarks over what their rates predict; a run that lists fewer
    objects per frame, or passes farther away, sees all of them less often). A landmark the run
    should have sighted at least ``min_expected`` times, in at least ``min_in_view`` frames, is missed
    when it was sighted at most ``miss_ratio`` times as often as predicted, and seen when it was
    sighted more often than that. Consecutive frames are far from independent, hence a margin rather
    than a binomial tail: a rarely listed product in a dense shelf is not missed by a run that happened
    not to name it; a removed object the run should have sighted a few times is.
    """
    in_view, seen = evidence.in_view, evidence.seen
    judgeable = in_view >= rules.min_in_view
    reference = judgeable & judged
    predicted = float((rates * in_view)[reference].sum())
    scale = float(seen[reference].sum()) / predicted if predicted > 0.0 else 1.0
    expected = in_view * np.clip(rates * scale, 0.0, 1.0)
    missed = judgeable & (expected >= rules.min_expected) & (seen <= rules.miss_ratio * expected)
    return missed, judgeable & (seen > rules.miss_ratio * expected) & (seen > 0)


def _runs_sure(
    label: NDArray[np.int64], n_labels: int, runs: NDArray[np.int64], frames: NDArray[np.int64], min_frames: int
) -> NDArray[np.int64]:
    """(n_labels,) for each label, how many runs sighted its detections (their run and frame numbers) in at
    least ``min_frames`` distinct frames (the build's own bar for a landmark: one frame in each of two runs
    is no more evidence than one frame of the mapping run)."""
    out = np.zeros(n_labels, dtype=np.int64)
    if label.size == 0:
        return out
    span, n_runs = int(frames.max()) + 1, int(runs.max()) + 1
    label_run_frame = np.unique((label * n_runs + runs) * span + frames)
    label_run, per_run = np.unique(label_run_frame // span, return_counts=True)
    np.add.at(out, label_run[per_run >= min_frames] // n_runs, 1)
    return out


def decide_changes(
    landmarks: Sequence[Landmark],
    evidence: Sequence[RunEvidence],
    frame_runs: Sequence[tuple[int, int]],
    config: Config,
    rules: UpdateRules,
    domain: str,
    base_rates: NDArray[np.float64] | None = None,
) -> tuple[list[Landmark], ChangeReport]:
    """The new landmark list (kept, moved, then added; ids renumbered) and the report of the changes.

    ``frame_runs`` gives each run's ``(first_frame, end_frame)`` range of sighting numbers;
    ``base_rates`` each landmark's sighting rate on the mapping run (:func:`sighting_rates`; None: unknown).
    """
    report = ChangeReport(runs=[e.summary() for e in evidence])
    accepted = [e for e in evidence if e.accepted]
    n_lm = len(landmarks)
    missed_runs = np.zeros(n_lm, dtype=np.int64)
    seen_runs = np.zeros(n_lm, dtype=np.int64)
    rates = expected_rates(landmarks, base_rates)
    judged_lm = _judged(landmarks)
    for e in accepted:
        missed, seen = run_misses(e, rates, judged_lm, rules)
        missed_runs += missed
        seen_runs += seen
    static = np.array([lm.perm == "S" for lm in landmarks], dtype=bool)
    reliable = np.array([lm.n_observations >= rules.min_sightings_to_retire for lm in landmarks], dtype=bool)
    retire = reliable & np.where(
        static,
        (missed_runs >= rules.static_min_runs) & (seen_runs == 0),
        (missed_runs >= rules.min_runs) & (missed_runs > seen_runs),
    )

    # objects sighted consistently where the map has none
    pooled = Detections.concatenate([e.unmatched for e in accepted], domain)
    starts = np.array([a for a, _ in frame_runs], dtype=np.int64)
    candidates: list[tuple[Landmark, int]] = []
    if len(pooled):
        run_of = np.searchsorted(starts, pooled.frames, side="right") - 1
        min_frames = config.semantic_map.min_observations

        def sure_in_enough_runs(label: NDArray[np.int64], n_labels: int) -> NDArray[np.bool_]:
            return _runs_sure(label, n_labels, run_of, pooled.frames, min_frames) >= rules.min_runs

        # only objects sure in enough runs can be candidates: the others are neither split nor made landmarks
        fused, member_of = fuse_detections_with_members(pooled, config.semantic_map, eligible=sure_in_enough_runs)
        member = member_of >= 0
        fused_runs = _runs_sure(member_of[member], len(fused), run_of[member], pooled.frames[member], min_frames)
        candidates = [(landmark, int(n_runs)) for landmark, n_runs in zip(fused, fused_runs) if landmark.perm != "D"]
    moved_to: dict[int, tuple[float, float]] = {}
    added: list[Landmark] = []
    if candidates and n_lm:
        lm_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64)
        n = len(candidates)
        cand = [c for c, _ in candidates]
        cand_xy = np.array([[c.x, c.y] for c in cand], dtype=np.float64)
        distances = np.hypot(cand_xy[:, None, 0] - lm_xy[None, :, 0], cand_xy[:, None, 1] - lm_xy[None, :, 1])
        # a candidate's name is compared only with the landmarks it could stand for: near ones, and the
        # retired ones it could move
        compared = (distances <= 2.0 * rules.match_radius_m) | (retire & ~static)[None, :]
        cand_of, lm_of = np.nonzero(compared)
        texts = [c.label for c in cand] + [landmarks[int(j)].label for j in lm_of]
        classes = [c.cls for c in cand] + [landmarks[int(j)].cls for j in lm_of]
        same = np.zeros((n, n_lm), dtype=bool)
        same[cand_of, lm_of] = same_object_pairs(
            np.column_stack([cand_of, n + np.arange(lm_of.size)]), texts, classes, domain, config.semantic_map
        )
        codes = {c: i for i, c in enumerate(sorted({x.cls for x in [*cand, *landmarks] if x.cls is not None}))}
        lm_cls = np.array([-1 if lm.cls is None else codes[lm.cls] for lm in landmarks], dtype=np.int64)
        cand_cls = np.array([-1 if c.cls is None else codes[c.cls] for c in cand], dtype=np.int64)
        # classes do not disagree (either unknown, or the same)
        compatible = (lm_cls[None, :] < 0) | (cand_cls[:, None] < 0) | (lm_cls[None, :] == cand_cls[:, None])
        nearby_kept = (~retire)[None, :] & (
            (same & (distances <= 2.0 * rules.match_radius_m)) | (compatible & (distances <= rules.match_radius_m))
        )
        has_nearby = nearby_kept.any(axis=1)
        movable_of = same & (retire & ~static)[None, :]
        taken = np.zeros(n_lm, dtype=bool)
        for i, (candidate, n_runs) in enumerate(candidates):
            if has_nearby[i]:
                continue  # a landmark is there (a little off, or named otherwise): not a new object
            movable = movable_of[i] & ~taken
            if movable.any():
                distance = distances[i]
                j = int(np.flatnonzero(movable)[np.argmin(distance[movable])])
                taken[j] = True
                moved_to[j] = (candidate.x, candidate.y)
                report.moved.append(
                    {
                        "id": landmarks[j].id,
                        "label": landmarks[j].label,
                        "from": [round(landmarks[j].x, 3), round(landmarks[j].y, 3)],
                        "to": [round(candidate.x, 3), round(candidate.y, 3)],
                        "runs": n_runs,
                    }
                )
                continue
            added.append(candidate)
            report.added.append(
                {
                    "label": candidate.label,
                    "cls": candidate.cls,
                    "perm": candidate.perm,
                    "xy": [round(candidate.x, 3), round(candidate.y, 3)],
                    "runs": n_runs,
                    "sightings": candidate.n_observations,
                }
            )
    elif candidates:
        added = [c for c, _ in candidates]
        report.added = [{"label": c.label, "xy": [round(c.x, 3), round(c.y, 3)], "runs": r} for c, r in candidates]

    out: list[Landmark] = []
    for j, landmark in enumerate(landmarks):
        if j in moved_to:
            x, y = moved_to[j]
            out.append(Landmark(**{**landmark.to_dict(), "id": len(out), "x": x, "y": y}))
        elif retire[j]:
            report.retired.append(
                {
                    "id": landmark.id,
                    "label": landmark.label,
                    "perm": landmark.perm,
                    "xy": [round(landmark.x, 3), round(landmark.y, 3)],
                    "missed_runs": int(missed_runs[j]),
                    "seen_runs": int(seen_runs[j]),
                }
            )
        else:
            out.append(Landmark(**{**landmark.to_dict(), "id": len(out)}))
    for landmark in added:
        out.append(Landmark(**{**landmark.to_dict(), "id": len(out)}))
    return out, report


# --------------------------------------------------------------------------- the partial rebuild
def _changed_positions(old: Sequence[Landmark], new: Sequence[Landmark]) -> NDArray[np.float64]:
    """Positions (old and new) of every landmark that appeared, disappeared, moved or changed its text."""

    def key(lm: Landmark) -> tuple[float, float, str, str | None, str | None]:
        return (round(lm.x, 6), round(lm.y, 6), lm.label, lm.perm, lm.cls)

    before = {key(lm) for lm in old}
    after = {key(lm) for lm in new}
    changed = before ^ after
    return np.array([[k[0], k[1]] for k in changed], dtype=np.float64).reshape(-1, 2)


def update_semantic_map(
    semantic_map: SemanticMap,
    landmarks: list[Landmark],
    occupancy_map: OccupancyMap,
    config: Config,
    encoder: TextEncoder,
    camera_mount: tuple[float, float, float] | None = None,
    report: ChangeReport | None = None,
) -> SemanticMap:
    """``semantic_map`` with ``landmarks`` in place of its own, recomputing only what they change.

    The cells whose camera sees a changed position (a landmark's old or new place: in the field of view,
    in range, not occluded) are the only ones whose visible set can change; their lattice points are
    raycast again, these cells get new scene strings and class vectors, and only strings the map does
    not hold yet are encoded. Every other cell keeps its string. The result
    equals :func:`vlmgloc.semantic.build.semantic_map_from_landmarks` on the same landmarks.
    """
    visibility = semantic_map.visibility
    if visibility is None:
        raise SemanticMapError("the semantic map records no camera visibility (built by an older vlmgloc): rebuild it")
    if encoder.fingerprint != semantic_map.encoder_fingerprint:
        raise SemanticMapError(
            f"the map was built with encoder '{semantic_map.encoder_fingerprint}', not '{encoder.fingerprint}': "
            "update it with the encoder it was built with"
        )
    grid = semantic_map.grid
    bins = grid.heading_bins
    changed = _changed_positions(semantic_map.landmarks, landmarks)
    xy = grid.xy
    string_index = semantic_map.string_index.copy()
    class_vectors = semantic_map.class_vectors.copy()
    strings = list(semantic_map.strings)
    embeddings = semantic_map.string_embeddings
    n_encoded = 0
    cells = np.zeros(0, dtype=np.int64)
    if changed.shape[0] and xy.shape[0]:
        # the cells whose camera sees a changed position (old or new) are the only ones whose visible set changes
        hits = visible_landmarks(
            xy, bins, changed, occupancy_map, visibility.fov_deg, visibility.max_range_m, mount=camera_mount
        )
        cells = np.unique(hits.cell)
    if cells.size:
        points = np.unique(cells // bins)
        landmarks_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64).reshape(-1, 2)
        table = visible_landmarks(
            xy[points],
            bins,
            landmarks_xy,
            occupancy_map,
            visibility.fov_deg,
            visibility.max_range_m,
            mount=camera_mount,
            cells=np.searchsorted(points, cells // bins) * bins + cells % bins,
        )
        global_cell = points[table.cell // bins] * bins + table.cell % bins
        local = np.searchsorted(cells, global_cell)
        keep = (local < cells.size) & (cells[np.minimum(local, cells.size - 1)] == global_cell)
        table = VisibilityTable(local[keep], table.landmark[keep], table.distance[keep], table.bearing[keep])
        p = config.perception
        scenes = cell_scenes(table, cells.size, landmarks, p.include_perm_tags, p.max_scene_items)
        known = {text: i for i, text in enumerate(strings)}
        fresh = [text for text in scenes.strings if text not in known]
        if fresh:
            vectors = encode_unique(fresh, encoder, batch_size=max(config.encoder.batch_size, 256), progress=False)
            embeddings = np.vstack([embeddings, vectors])
            for text in fresh:
                known[text] = len(strings)
                strings.append(text)
        n_encoded = len(fresh)
        remap = np.array([known[text] for text in scenes.strings], dtype=np.int32)
        string_index[cells] = remap[scenes.string_index]
        class_vectors[cells] = class_vectors_of(table, cells.size, landmarks, semantic_map.class_names)
    # drop strings no cell uses any more ("" stays at row 0)
    used = np.zeros(len(strings), dtype=bool)
    used[string_index] = True
    used[0] = True
    new_row = np.cumsum(used) - 1
    strings = [s for s, u in zip(strings, used) if u]
    embeddings = embeddings[used]
    string_index = new_row[string_index].astype(np.int32)
    if report is not None:
        report.cells_recomputed = int(cells.size)
        report.cells_total = int(grid.n_cells)
        report.strings_encoded = n_encoded
        report.strings_total = len(strings) - 1
    return SemanticMap(
        grid=grid,
        string_index=string_index,
        strings=strings,
        string_embeddings=embeddings,
        class_names=list(semantic_map.class_names),
        class_vectors=class_vectors,
        landmarks=list(landmarks),
        encoder_name=semantic_map.encoder_name,
        encoder_fingerprint=semantic_map.encoder_fingerprint,
        encoder_precision=semantic_map.encoder_precision,
        map_hash=semantic_map.map_hash,
        config=dict(semantic_map.config),
        visibility=visibility,
        lineage=list(semantic_map.lineage),
        mapping_viewpoints=semantic_map.mapping_viewpoints,
    )


def map_checksum(folder: str | Path) -> str:
    """SHA-256 of a saved map's ``meta.json`` (which holds the checksum of its arrays): the map's identity."""
    path = Path(folder) / META_FILE
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as error:
        raise SemanticMapError(f"cannot read {META_FILE}: {error}", path=path) from None


def update_map(
    semantic_map: SemanticMap,
    runs: Sequence[RunPoses],
    occupancy_map: OccupancyMap,
    config: Config,
    encoder: TextEncoder,
    domain: str,
    rules: UpdateRules | None = None,
    camera_mount: tuple[float, float, float] | None = None,
    parent: str | None = None,
    base_rates: NDArray[np.float64] | None = None,
) -> tuple[SemanticMap, ChangeReport]:
    """Evidence of every run -> consistent changes -> partial rebuild, with the lineage recorded.

    ``parent`` is the parent map's checksum (:func:`map_checksum`) for the lineage record;
    ``base_rates`` the landmarks' sighting rates on the mapping run (:func:`sighting_rates`), which
    a miss is judged against. The input map is not modified.
    """
    rules = rules or UpdateRules()
    if semantic_map.visibility is None:
        raise SemanticMapError("the semantic map records no camera visibility (built by an older vlmgloc): rebuild it")
    started = time.perf_counter()
    evidence: list[RunEvidence] = []
    frame_runs: list[tuple[int, int]] = []
    landmarks = semantic_map.landmarks
    placed = [_confident_detections(run, rules, domain, camera_mount) for run in runs]
    # the runs' sightings are matched together: they name mostly the same objects, judged once
    pooled = Detections.concatenate([detections for _, detections in placed], domain)
    det_idx, lm_idx = _matches(pooled, landmarks, rules.match_radius_m, config.semantic_map)
    offset, first = 0, 0
    for run, (index, detections) in zip(runs, placed):
        mine = (det_idx >= first) & (det_idx < first + len(detections))
        evidence.append(
            _evidence(
                run,
                index,
                detections,
                det_idx[mine] - first,
                lm_idx[mine],
                landmarks,
                occupancy_map,
                semantic_map.visibility.fov_deg,
                rules,
                camera_mount,
                offset,
            )
        )
        frame_runs.append((offset, offset + run.n_frames))
        offset += run.n_frames
        first += len(detections)
    landmarks, report = decide_changes(semantic_map.landmarks, evidence, frame_runs, config, rules, domain, base_rates)
    report.evidence_s = time.perf_counter() - started
    started = time.perf_counter()
    if report.changed:
        updated = update_semantic_map(semantic_map, landmarks, occupancy_map, config, encoder, camera_mount, report)
    else:
        updated = update_semantic_map(semantic_map, list(semantic_map.landmarks), occupancy_map, config, encoder)
        report.cells_total = semantic_map.n_cells
        report.strings_total = len(updated.strings) - 1
    report.rebuild_s = time.perf_counter() - started
    updated.lineage.append(
        {
            "parent_checksum": parent,
            "update_sequences": [e.name for e in evidence if e.accepted],
            "rejected_sequences": [e.name for e in evidence if not e.accepted],
            "time": datetime.now(UTC).isoformat(timespec="seconds"),
            "added": len(report.added),
            "moved": len(report.moved),
            "retired": len(report.retired),
            "rules": asdict(rules),
        }
    )
    return updated, report
