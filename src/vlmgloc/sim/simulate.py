"""The simulator pipeline: world -> mapping traversal + test chunks -> sensors + simulated VLM -> dataset.

Every random draw comes from a stream derived from the seed and a fixed key (world, change,
mapping, test i), so the same seed gives byte-identical files and changing the number of test
trajectories leaves the others untouched.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain
from vlmgloc.data import CameraModel, Dataset, DatasetWriter, write_tum
from vlmgloc.errors import ConfigError
from vlmgloc.geometry import se2_compose, se2_relative
from vlmgloc.jsonio import dumps_json
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.camera_view import object_arrays, visible_explicit, visible_pairs
from vlmgloc.sim.change import apply_month_change, change_series_config
from vlmgloc.sim.config import MotionProfile, SimConfig, default_sim_config
from vlmgloc.sim.dynamics import Dynamics, draw_dynamics
from vlmgloc.sim.floorplan import load_floorplan, make_floorplan_world
from vlmgloc.sim.grocery import make_grocery_world
from vlmgloc.sim.lab import make_lab_world
from vlmgloc.sim.sensors import scan_angles, simulate_odometry, simulate_scans
from vlmgloc.sim.trajectory import euler_tour, jitter_route, random_route, route_keyframes, sample_poses
from vlmgloc.sim.vlm import Sighting, grocery_annotation, lab_annotation, project_boxes
from vlmgloc.sim.world import World

__all__ = [
    "simulate",
    "make_world",
    "stream",
    "plan_mapping",
    "plan_test",
    "plan_kidnap_test",
    "SequencePlan",
    "render_sequence",
    "camera_model",
    "SIMULATOR_VERSION",
]

log = logging.getLogger(__name__)

SIMULATOR_VERSION = 1
STREAM_WORLD, STREAM_CHANGE, STREAM_MAPPING, STREAM_TEST, STREAM_KIDNAP, STREAM_UPDATE = 0, 1, 2, 100, 1000, 2000
UPDATE_TRUTH_DIR = "sim/update_truth"
"""Where the simulator keeps the ground truth of the update runs (``NAME.tum``), which their frames lack."""


def stream(seed: int, *key: int) -> np.random.Generator:
    """The random stream for one purpose (``key``) of a seeded simulation."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(key)))


@dataclasses.dataclass
class SequencePlan:
    """Ground truth of one sequence: frame times, poses, raw odometry, smooth camera turn rate
    (and, for a kidnapped-robot trajectory, when the robot was carried away)."""

    times: NDArray[np.float64]
    gt: NDArray[np.float64]
    odom: NDArray[np.float64]
    turn_rate: NDArray[np.float64]
    kidnap_t: float | None = None
    kidnap_distance_m: float | None = None


def make_world(cfg: SimConfig, rng: np.random.Generator, structure: OccupancyMap | None = None) -> World:
    """The domain's procedural world, or one on a real map's ``structure`` (:mod:`vlmgloc.sim.floorplan`)."""
    if structure is not None:
        return make_floorplan_world(structure, cfg, rng)
    return make_grocery_world(cfg.grocery, rng) if cfg.domain == Domain.GROCERY else make_lab_world(cfg.lab, rng)


def camera_model(cfg: SimConfig) -> CameraModel:
    cam = cfg.camera
    return CameraModel(hfov_deg=cam.hfov_deg, width=cam.width, height=cam.height, max_range_m=cam.max_range_m)


def _traverse(
    world: World,
    occ: OccupancyMap,
    route: list[int],
    profile: MotionProfile,
    cfg: SimConfig,
    rng: np.random.Generator,
    look: bool,
    look_once: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    points = jitter_route(world.nodes[route], profile.lateral_jitter_m, profile.clearance_m, occ.distance_at, rng)
    flags = np.isin(route, world.look_nodes) if look else None
    if look_once:
        points = np.where(flags[:, None], world.nodes[route], points) if flags is not None else points
    keyframes = route_keyframes(points, profile, rng, flags, look_once=look_once)
    times = np.arange(0.0, keyframes[-1, 0], 1.0 / cfg.frame_rate_hz)
    poses, rate = sample_poses(keyframes, times, profile, rng)
    return times, poses, rate


def plan_mapping(world: World, cfg: SimConfig, rng: np.random.Generator) -> SequencePlan:
    """The exhaustive traversal: every waypoint edge both ways, looking around at look nodes."""
    route = euler_tour(len(world.nodes), world.edges, 0, rng)
    times, gt, rate = _traverse(
        world, world.occupancy(), route, cfg.mapping_motion, cfg, rng, cfg.mapping_look_around, look_once=True
    )
    return SequencePlan(times, gt, simulate_odometry(gt, cfg.odometry, rng), rate)


def plan_test(world: World, cfg: SimConfig, rng: np.random.Generator, duration: float | None = None) -> SequencePlan:
    """A random chunk (``duration``, default drawn from ``test_duration_s``) of a further random traversal
    from a random waypoint."""
    if duration is None:
        duration = float(rng.uniform(*cfg.test_duration_s))
    occ = world.occupancy()
    length = cfg.test_motion.speed_mps * (duration + 40.0) * 1.4
    for _ in range(6):
        route = random_route(world.nodes, world.edges, int(rng.integers(len(world.nodes))), length, rng)
        times, gt, rate = _traverse(world, occ, route, cfg.test_motion, cfg, rng, True)
        if len(times) and times[-1] >= duration + 5.0:
            break
        length *= 1.6
    odom = simulate_odometry(gt, cfg.odometry, rng)
    n = min(len(times), int(round(duration * cfg.frame_rate_hz)))
    start = int(rng.integers(0, len(times) - n + 1))
    return SequencePlan(
        times[start : start + n], gt[start : start + n], odom[start : start + n], rate[start : start + n]
    )


def plan_kidnap_test(
    world: World, cfg: SimConfig, rng: np.random.Generator, landing_rng: np.random.Generator
) -> SequencePlan:
    """A kidnapped-robot trajectory: drive ``kidnap.after_s``, be carried at least ``min_distance_m``
    away between two frames, drive ``tail_s`` more.

    The odometry is continuous across the jump (the carried robot's wheels do not turn): the raw
    odometry of the landing part is re-anchored at the last pose before the kidnap, so the increment
    over the jump is exactly zero while the ground truth jumps.
    """
    k = cfg.kidnap
    before = plan_test(world, cfg, rng, duration=float(rng.uniform(*k.after_s)))
    end = before.gt[-1, :2]
    for _ in range(k.max_tries):
        after = plan_test(world, cfg, landing_rng, duration=k.tail_s)
        distance = float(np.hypot(*(after.gt[0, :2] - end)))
        if distance >= k.min_distance_m:
            break
    else:
        raise ConfigError(
            f"no landing pose {k.min_distance_m} m away from the kidnap in {k.max_tries} tries: "
            "the world is too small for this kidnap.min_distance_m"
        )
    period = 1.0 / cfg.frame_rate_hz
    kidnap_t = float(before.times[-1] + period)
    times = np.concatenate([before.times, kidnap_t + (after.times - after.times[0])])
    odom_after = se2_compose(before.odom[-1], se2_relative(after.odom[0], after.odom))
    return SequencePlan(
        times,
        np.vstack([before.gt, after.gt]),
        np.vstack([before.odom, odom_after]),
        np.concatenate([before.turn_rate, after.turn_rate]),
        kidnap_t,
        distance,
    )


def _blurred(plan: SequencePlan, cfg: SimConfig, rng: np.random.Generator) -> NDArray[np.bool_]:
    """Motion blur per frame, more likely the faster the camera turns and moves."""
    gt, times = plan.gt, plan.times
    dt = np.maximum(np.diff(times, prepend=times[0] - 1.0 / cfg.frame_rate_hz), 1e-3)
    prev = np.vstack([gt[:1], gt[:-1]])
    speed = np.hypot(*(gt[:, :2] - prev[:, :2]).T) / dt
    v = cfg.vlm
    p = np.clip(v.blur_base + v.blur_per_rad_s * plan.turn_rate + v.blur_per_m_s * speed, 0.0, 0.9)
    return rng.random(len(gt)) < p


def _sightings(
    world: World, dyn: Dynamics, occ: OccupancyMap, plan: SequencePlan, cfg: SimConfig
) -> list[list[Sighting]]:
    """Visible objects per frame with their image boxes (static and transient objects, then people)."""
    cam = cfg.camera
    fov = math.radians(cam.hfov_deg)
    camera = camera_model(cfg)
    rel = plan.times - plan.times[0]
    occluders = dyn.occluders(rel)
    objects = [*world.objects, *dyn.objects]
    arrays = object_arrays(objects)
    fi, oi, rr, bb = visible_pairs(occ, plan.gt, arrays, fov, cam.max_range_m, occluders, cfg.dynamics.person_radius_m)
    order = np.lexsort((oi, fi))
    fi, oi, rr, bb = fi[order], oi[order], rr[order], bb[order]
    widths = np.array([o.width_m for o in objects])
    zs = np.array([o.z for o in objects], dtype=np.float64).reshape(-1, 2)
    boxes, depth, valid = project_boxes(
        plan.gt[fi], arrays.xy[oi], arrays.normal[oi], widths[oi], zs[oi], camera, cam.height_m
    )
    per_frame: list[list[Sighting]] = [[] for _ in range(len(plan.gt))]
    box_rows = boxes.tolist()
    for k in np.nonzero(valid)[0].tolist():
        per_frame[int(fi[k])].append((objects[int(oi[k])], float(rr[k]), float(bb[k]), box_rows[k], float(depth[k])))
    if dyn.people:
        positions = dyn.people_positions(rel)
        for p, person in enumerate(dyn.people):
            xy = positions[:, p, :]
            nan = np.full(len(xy), np.nan)
            vis, rng_m, bearing = visible_explicit(occ, plan.gt, xy, nan, np.zeros(len(xy)), fov, cam.max_range_m)
            pb, pz, pvalid = project_boxes(
                plan.gt,
                xy,
                nan,
                np.full(len(xy), person.width_m),
                np.tile(np.asarray(person.z, dtype=np.float64), (len(xy), 1)),
                camera,
                cam.height_m,
            )
            for f in np.nonzero(vis & pvalid)[0].tolist():
                moved = dataclasses.replace(person, x=float(xy[f, 0]), y=float(xy[f, 1]))
                per_frame[f].append((moved, float(rng_m[f]), float(bearing[f]), pb[f].tolist(), float(pz[f])))
    return per_frame


def _scan_dict(ranges: NDArray[np.float64], angle_min: float, increment: float, cfg: SimConfig) -> dict[str, Any]:
    values = np.round(ranges, 3).tolist()
    return {
        "angle_min": round(angle_min, 6),
        "angle_increment": round(increment, 8),
        "range_min": cfg.scan.range_min_m,
        "range_max": cfg.scan.range_max_m,
        "ranges": [None if v != v else v for v in values],
    }


def render_sequence(
    world: World,
    plan: SequencePlan,
    cfg: SimConfig,
    rng: np.random.Generator,
    passes: int = 1,
    on_frame: Callable[[], None] | None = None,
) -> Iterator[dict[str, Any]]:
    """Frames of one sequence in the dataset contract: t, odom, gt, scan, annotation (+ extra passes)."""
    duration = float(plan.times[-1] - plan.times[0]) + 1.0 if len(plan.times) else 1.0
    dyn = draw_dynamics(world, cfg, duration, rng)
    occ = world.occupancy()
    occluders = dyn.occluders(plan.times - plan.times[0]) if len(plan.times) else None
    scans = simulate_scans(occ, plan.gt, cfg.scan, rng, occluders, cfg.dynamics.person_radius_m)
    angle_min, increment, _ = scan_angles(cfg.scan)
    blurred = _blurred(plan, cfg, rng)
    sightings = _sightings(world, dyn, occ, plan, cfg)
    camera = camera_model(cfg)
    for f in range(len(plan.times)):
        pose = plan.gt[f]
        anns = []
        for _ in range(passes):
            if cfg.domain == Domain.LAB:
                anns.append(lab_annotation(sightings[f], bool(blurred[f]), cfg.camera, cfg.vlm, rng))
            else:
                anns.append(
                    grocery_annotation(
                        pose, sightings[f], bool(blurred[f]), camera, cfg.camera, cfg.vlm, cfg.grocery_vlm, rng
                    )
                )
        frame: dict[str, Any] = {
            "t": round(float(plan.times[f]), 3),
            "odom": [round(float(v), 4) for v in plan.odom[f]],
            "gt": [round(float(v), 4) for v in plan.gt[f]],
            "scan": _scan_dict(scans[f], angle_min, increment, cfg),
            "annotation": anns[0],
        }
        if passes > 1:
            frame["extra_annotations"] = anns[1:]
        if on_frame is not None:
            on_frame()
        yield frame


class _Progress:
    """A rich progress bar over frames, or nothing."""

    def __init__(self, enabled: bool, description: str):
        self.enabled = enabled
        self.description = description
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                transient=False,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task(self.description, total=None)
        return self

    def total(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(self._task, total=n)

    def describe(self, text: str) -> None:
        if self._bar is not None:
            self._bar.update(self._task, description=text)

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def simulate(
    domain: str,
    out_dir: str | Path,
    seed: int = 0,
    n_trajectories: int = 20,
    months_later: bool = False,
    config: SimConfig | None = None,
    progress: bool = True,
    kidnap: bool = False,
    change_fraction: float | None = None,
    update_runs: int = 0,
    update_duration_s: float = 300.0,
    floorplan: str | Path | None = None,
) -> Dataset:
    """Simulate a ``lab`` or ``grocery`` dataset into ``out_dir`` and return it opened.

    Writes the mapping sequence (two independent VLM passes per frame), ``n_trajectories`` test
    sequences ``test_00``... (after the month-later change when ``months_later``), the published
    occupancy map (the mapping world), and ``sim/`` with the ground truth (``world.json``; after a
    change also ``world_test.json`` and the change log) and ``config.json`` (seed + resolved config).
    With ``kidnap`` every test trajectory is a kidnapped-robot one (:func:`plan_kidnap_test`), its jump
    listed in ``dataset.yaml`` as a ``kidnap`` event.

    A change series: ``change_fraction`` moves or removes that share of the movable quasi-static
    objects (:func:`vlmgloc.sim.change.change_series_config`; a grocery restock) before the test runs,
    and ``update_runs`` sequences ``update_00``... of ``update_duration_s`` are recorded in the same
    (changed, or with no change the mapping) world without ``gt``: what a robot brings back from its
    shifts. Their ground truth goes to ``sim/update_truth/NAME.tum``; the test runs, with ``gt``, score
    a map against the changed world.

    ``floorplan`` (a ROS map_server YAML) builds the world on that real map instead of the procedural
    layout (:func:`vlmgloc.sim.floorplan.make_floorplan_world`); the published map keeps its frame.
    """
    cfg = config if config is not None else default_sim_config(domain)
    if cfg.domain != domain:
        raise ConfigError(f"simulator config is for domain '{cfg.domain}', not '{domain}'")
    if n_trajectories < 0:
        raise ConfigError(f"n_trajectories must be >= 0, got {n_trajectories}")
    started = time.perf_counter()
    out = Path(out_dir)
    structure = None if floorplan is None else load_floorplan(floorplan, cfg.floorplan.resolution_m)
    world = make_world(cfg, stream(seed, STREAM_WORLD), structure)
    test_world, change_log = world, None
    if months_later and change_fraction is not None:
        raise ConfigError("months_later and change_fraction are two different changes: choose one")
    if update_runs < 0:
        raise ConfigError(f"update_runs must be >= 0, got {update_runs}")
    if months_later:
        test_world, change_log = apply_month_change(world, cfg.change, stream(seed, STREAM_CHANGE))
    elif change_fraction is not None:
        series = change_series_config(cfg.change, domain, change_fraction)
        test_world, change_log = apply_month_change(world, series, stream(seed, STREAM_CHANGE))
    update_plans = [
        plan_test(test_world, cfg, stream(seed, STREAM_UPDATE + i), duration=update_duration_s)
        for i in range(update_runs)
    ]
    mapping_plan = plan_mapping(world, cfg, stream(seed, STREAM_MAPPING))
    if kidnap:
        test_plans = [
            plan_kidnap_test(test_world, cfg, stream(seed, STREAM_TEST + i), stream(seed, STREAM_KIDNAP + i))
            for i in range(n_trajectories)
        ]
    else:
        test_plans = [plan_test(test_world, cfg, stream(seed, STREAM_TEST + i)) for i in range(n_trajectories)]
    writer = DatasetWriter(
        out,
        name=f"sim-{domain}{'' if floorplan is None else '-' + Path(floorplan).stem}-seed{seed}"
        + f"{'-month' if months_later else ''}{'-kidnap' if kidnap else ''}"
        + ("" if change_fraction is None else f"-change{round(100 * change_fraction)}"),
        domain=domain,
        camera=camera_model(cfg),
        occupancy_map=world.occupancy(),
        extra={
            "source": {
                "generator": "vlmgloc.sim",
                "version": SIMULATOR_VERSION,
                "seed": seed,
                "months_later": months_later,
                "kidnap": kidnap,
                "change_fraction": change_fraction,
                "floorplan": None if floorplan is None else str(floorplan),
                "ground_truth": "sim/world.json",
            }
        },
    )
    total = len(mapping_plan.times) + sum(len(p.times) for p in test_plans + update_plans)
    with _Progress(progress, f"simulating {domain}") as bar:
        bar.total(total)
        bar.describe(f"{domain}: mapping")
        writer.write_sequence(
            "mapping",
            render_sequence(world, mapping_plan, cfg, stream(seed, STREAM_MAPPING, 1), passes=2, on_frame=bar.advance),
            kind="mapping",
        )
        for i, plan in enumerate(test_plans):
            bar.describe(f"{domain}: test_{i:02d}")
            events = (
                []
                if plan.kidnap_t is None
                else [
                    {
                        "t": round(plan.kidnap_t, 3),
                        "kind": "kidnap",
                        "distance_m": round(plan.kidnap_distance_m or 0.0, 3),
                    }
                ]
            )
            writer.write_sequence(
                f"test_{i:02d}",
                render_sequence(test_world, plan, cfg, stream(seed, STREAM_TEST + i, 1), on_frame=bar.advance),
                kind="test",
                events=events,
            )
        for i, plan in enumerate(update_plans):
            name = f"update_{i:02d}"
            bar.describe(f"{domain}: {name}")
            rendered = render_sequence(test_world, plan, cfg, stream(seed, STREAM_UPDATE + i, 1), on_frame=bar.advance)
            writer.write_sequence(name, ({k: v for k, v in f.items() if k != "gt"} for f in rendered), kind="update")
            write_tum(out / UPDATE_TRUTH_DIR / f"{name}.tum", plan.times, plan.gt)
    sim_dir = out / "sim"
    world.save_json(sim_dir / "world.json")
    if change_log is not None:
        data = test_world.to_json()
        data["changes"] = change_log.to_json()
        (sim_dir / "world_test.json").write_text(dumps_json(data, ensure_ascii=True))
    (sim_dir / "config.json").write_text(
        dumps_json(
            {
                "seed": seed,
                "domain": domain,
                "months_later": months_later,
                "kidnap": kidnap,
                "change_fraction": change_fraction,
                "update_runs": update_runs,
                "n_trajectories": n_trajectories,
                "floorplan": None if floorplan is None else str(floorplan),
                "version": SIMULATOR_VERSION,
                "config": cfg.to_dict(),
            },
            indent=1,
            ensure_ascii=True,
        )
    )
    dataset = writer.close()
    log.info("simulated %s (%d frames) into %s in %.1f s", domain, total, out, time.perf_counter() - started)
    return dataset
