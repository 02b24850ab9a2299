"""The filter's confidence: competing modes by hand, a covariance that spans them, two identical rooms,
and the confirmation a freshly collapsed or jumped mode must earn."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.config import EstimateConfig, preset
from vlmgloc.filter.confidence import ConfidenceTracker
from vlmgloc.filter.covariance import mode_covariance
from vlmgloc.filter.estimate import dominant_mode, estimate_from_particles
from vlmgloc.filter.range_model import PreparedScan
from vlmgloc.filter.types import Estimate, SemanticObservation
from vlmgloc.filter.vlm_gloc import make_localizer
from vlmgloc.geometry import se2_compose
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.semantic_map import SemanticMap

RES = 0.05


def blob(rng, x, y, theta, n, sigma=0.05):
    return np.column_stack([rng.normal(x, sigma, n), rng.normal(y, sigma, n), rng.normal(theta, 0.02, n)])


def test_competing_weight_of_a_hand_built_cloud() -> None:
    rng = np.random.default_rng(0)
    poses = np.vstack([blob(rng, 1, 1, 0, 100), blob(rng, 6, 1, 0, 100), blob(rng, 6, 6, 2.0, 100)])
    weights = np.concatenate([np.full(100, 0.6 / 100), np.full(100, 0.3 / 100), np.full(100, 0.1 / 100)])
    config = EstimateConfig(top_weight_fraction=1.0)
    mode = dominant_mode(poses, weights, config)
    assert mode is not None and mode.weight == pytest.approx(0.6)
    # the other two modes, heaviest first, with their centres
    assert mode.competitors[:, 3] == pytest.approx([0.3, 0.1])
    assert mode.competitors[0, :2] == pytest.approx([6.0, 1.0], abs=0.02)
    assert mode.competitors[1, 2] == pytest.approx(2.0, abs=0.01)
    estimate = estimate_from_particles(poses, weights, config)
    assert estimate.competing_weight == pytest.approx(0.3)
    # 0.3 against 0.6 is no decision; 0.05 against 0.9 is one (max_competing_ratio 0.1)
    assert not estimate.converged
    weights = np.concatenate([np.full(100, 0.9 / 100), np.full(100, 0.05 / 100), np.full(100, 0.05 / 100)])
    estimate = estimate_from_particles(poses, weights, config)
    assert estimate.competing_weight == pytest.approx(0.05) and estimate.converged


def test_covariance_spans_both_modes_known_answer() -> None:
    # 50 particles exactly at (0, 0, 0) and 50 at (4, 0, pi/2), equal weights; the pose reported is the first.
    poses = np.vstack([np.zeros((50, 3)), np.tile([4.0, 0.0, np.pi / 2], (50, 1))])
    weights = np.full(100, 0.01)
    center = np.zeros(3)
    alone = mode_covariance(poses, weights, center, 1.0)
    assert alone is not None and np.allclose(alone, 0.0)
    both = mode_covariance(poses, weights, center, 1.0, competitors=np.array([[4.0, 0.0, np.pi / 2]]))
    assert both is not None
    unbiased = 100 / 99  # effective sample size 100
    # second moment about the reported pose: half the weight 4 m and pi/2 away
    assert both[0, 0] == pytest.approx(0.5 * 16 * unbiased)
    assert both[2, 2] == pytest.approx(0.5 * (np.pi / 2) ** 2 * unbiased)
    assert both[0, 2] == pytest.approx(0.5 * 4 * np.pi / 2 * unbiased)
    assert both[1, 1] == pytest.approx(0.0)
    # the 95 % ellipse about the reported pose reaches the other mode (chi2 2 dof: 5.99)
    assert 16.0 / both[0, 0] < 5.991
    floored = mode_covariance(poses, weights, center, 1.0, floor_xy_m=0.2, floor_theta_rad=0.1)
    assert floored is not None and np.diag(floored) == pytest.approx([0.04, 0.04, 0.01])


def _tight(pose) -> Estimate:
    return Estimate(np.asarray(pose, dtype=float), 0.1, True, 100, 0.95)


def test_a_mode_must_survive_confirm_updates_in_a_row_without_jumping() -> None:
    tracker = ConfidenceTracker(EstimateConfig(confirm_updates=3, jump_m=1.0))
    step = np.array([0.2, 0.0, 0.0])
    pose = np.array([1.0, 1.0, 0.0])
    said = []
    for measured in (True, False, True, True, True):
        said.append(tracker.update(_tight(pose), step, measured, agrees=True).converged)
        pose = se2_compose(pose, step)
    # a frame without a measurement update does not count; the third update confirms
    assert said == [False, False, False, True, True]
    # a jump to a far pose restarts the confirmation, and so does disagreeing evidence
    assert not tracker.update(_tight([8.0, 1.0, 0.0]), step, True, agrees=True).converged
    assert tracker.streak == 0
    for _ in range(3):
        last = tracker.update(_tight([8.0, 1.0, 0.0]), np.zeros(3), True, agrees=True)
    assert last.converged
    assert not tracker.update(_tight([8.0, 1.0, 0.0]), np.zeros(3), True, agrees=False).converged
    # a loose or contested mode (converged False from the cloud) is never made converged
    loose = Estimate(np.array([8.0, 1.0, 0.0]), 2.0, False, 100, 0.5)
    assert not tracker.update(loose, np.zeros(3), True, agrees=True).converged


def test_alone_travel_counts_the_odometry_a_held_mode_survived_and_restarts_on_a_jump_or_a_loose_cloud() -> None:
    tracker = ConfidenceTracker(EstimateConfig(confirm_updates=1, jump_m=1.0))
    step = np.array([0.3, 0.4, 0.0])  # 0.5 m per step
    pose = np.array([1.0, 1.0, 0.0])
    travelled = []
    for _ in range(4):
        tracker.update(_tight(pose), step, True, agrees=True)
        travelled.append(tracker.alone_travel_m)
        pose = se2_compose(pose, step)
    # the first held step has nothing to compare with; each later one adds its 0.5 m
    assert travelled == pytest.approx([0.0, 0.5, 1.0, 1.5])
    # the scans' verdict does not reset it (they restart the confirmation only)
    tracker.update(_tight(pose), step, True, agrees=False)
    assert tracker.alone_travel_m == pytest.approx(2.0) and tracker.streak == 0
    pose = se2_compose(pose, step)
    # a jump restarts it, and so does a cloud that is no longer tight and alone
    tracker.update(_tight([8.0, 1.0, 0.0]), step, True, agrees=True)
    assert tracker.alone_travel_m == 0.0
    tracker.update(_tight(se2_compose(np.array([8.0, 1.0, 0.0]), step)), step, True, agrees=True)
    assert tracker.alone_travel_m == pytest.approx(0.5)
    tracker.update(Estimate(np.array([8.0, 1.0, 0.0]), 2.0, False, 100, 0.5), step, True, agrees=True)
    assert tracker.alone_travel_m == 0.0


def two_identical_rooms() -> OccupancyMap:
    """Two 4 m x 3 m rooms side by side (a solid 1 m wall between), each with the same box in the
    same corner, so a scan taken in one fits the other exactly and nothing else."""
    room = np.zeros((int(3.0 / RES), int(4.0 / RES)), dtype=np.int8)
    room[int(0.4 / RES) : int(1.0 / RES), int(2.8 / RES) : int(3.5 / RES)] = 100  # the box
    room[int(2.2 / RES) : int(2.5 / RES), int(0.3 / RES) : int(1.5 / RES)] = 100  # a shelf
    wall = np.full((room.shape[0], int(1.0 / RES)), 100, dtype=np.int8)
    grid = np.hstack([room, wall, room])
    return OccupancyMap.from_array(np.pad(grid, int(0.2 / RES), constant_values=100), RES)


def test_two_identical_rooms_are_never_converged_while_both_modes_hold_weight() -> None:
    occupancy = two_identical_rooms()
    config = preset(
        "lab",
        particles={"max_particles": 600, "min_particles": 600},
        recovery={"enabled": False},
        estimate={"lookalike_check": False},
    )  # stepped directly, with no live-core motion gate: a range update every step; the look-alike check,
    # which finds room B whatever the weights say, would withhold the claim of the second half for good
    # (tests/filter/test_lookalike.py): this test is of the competing-mode rule alone
    localizer = make_localizer("amcl", occupancy, None, config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    offset = 5.0  # room B is room A shifted by 4 m of room and 1 m of wall
    truth = np.array([0.2 + 1.0, 0.2 + 1.5, 0.0])
    localizer.particles.poses = np.vstack(
        [blob(rng, *truth, 300), blob(rng, truth[0] + offset, truth[1], truth[2], 300)]
    )
    angles = np.linspace(-np.pi, np.pi, 120, endpoint=False)
    odom = np.zeros(3)
    step = np.array([0.1, 0.0, 0.02])
    for i in range(25):
        ranges = occupancy.raycast(truth[None, :], angles, 6.0)[0] + rng.normal(0.0, 0.01, len(angles))
        estimate = localizer.step(odom, PreparedScan.from_arrays(ranges, angles, 6.0, max_beams=60))
        assert estimate.pose is not None
        assert estimate.competing_weight > 0.3 * estimate.mode_weight, f"step {i}: a room lost its weight"
        assert not estimate.converged, f"step {i}: converged with two rooms equally likely"
        assert estimate.covariance is not None and estimate.covariance[0, 0] > 4.0  # spans 5 m between the rooms
        truth, odom = se2_compose(truth, step), se2_compose(odom, step)
    # now the evidence picks room A (say a door was seen): weight leaves room B
    in_b = localizer.particles.poses[:, 0] > 4.7
    log_w = localizer.particles.log_weights.copy()
    log_w[in_b] += np.log(1e-4)
    localizer.particles.log_weights = log_w - np.logaddexp.reduce(log_w)
    said = []
    for _ in range(config.estimate.confirm_updates + 4):
        ranges = occupancy.raycast(truth[None, :], angles, 6.0)[0] + rng.normal(0.0, 0.01, len(angles))
        estimate = localizer.step(odom, PreparedScan.from_arrays(ranges, angles, 6.0, max_beams=60))
        said.append(estimate.converged)
        truth, odom = se2_compose(truth, step), se2_compose(odom, step)
    assert estimate.pose is not None and abs(estimate.pose[0] - truth[0]) < 0.3
    assert estimate.competing_weight < 0.1 * estimate.mode_weight
    # converged once the one mode has lasted confirm_updates measurement updates, and from then on
    k = config.estimate.confirm_updates
    assert not any(said[: k - 1]) and all(said[k - 1 :])
    assert estimate.covariance is not None and estimate.covariance[0, 0] < 0.1


def room_texts(poses: np.ndarray) -> list[str]:
    """What a camera reads at each pose of the two-room world: the room's sign, and the wall it faces."""
    rooms = np.where(poses[:, 0] < 4.7, "amber", "violet")
    facing = np.array(["east", "north", "west", "south"])[
        np.round(np.mod(poses[:, 2], 2 * np.pi) / (np.pi / 2)).astype(int) % 4
    ]
    return [f"{room} room sign; {wall} wall" for room, wall in zip(rooms, facing)]


def two_room_semantic_map(occupancy: OccupancyMap, encoder: HashingEncoder, texts_at=room_texts) -> SemanticMap:
    """The two-room world's semantic map, each pose cell reading ``texts_at`` of its poses."""
    grid = PoseGrid.over_free_space(occupancy, 0.5, 8, clearance_m=0.2)
    texts = texts_at(grid.poses())
    strings = sorted(set(texts))
    index = {text: i for i, text in enumerate(strings)}
    return SemanticMap(
        grid=grid,
        string_index=np.array([index[t] for t in texts]),
        strings=strings,
        string_embeddings=encoder.encode(strings),
        class_names=[],
        class_vectors=np.zeros((len(texts), 0, 3)),
        map_hash=occupancy.content_hash,
    )


@pytest.mark.parametrize("challenge_updates", [0, 3])
def test_recovery_candidates_with_a_better_semantic_score_do_not_take_a_confirmed_mode_at_once(challenge_updates):
    """The robot holds its pose in the amber room; then the descriptions read like the violet room
    (the signs were swapped since mapping), which the scans cannot tell from the amber one. The
    recovery monitor draws candidates in the violet room, each with a higher semantic score than the
    tracked mode. Entering the cloud at once with the mean weight (challenge_updates 0, the old rule)
    they take the mode at the next semantic update; scored apart, they may not enter before
    ``challenge_updates`` semantic updates have confirmed them."""
    occupancy = two_identical_rooms()
    encoder = HashingEncoder()
    smap = two_room_semantic_map(occupancy, encoder)
    config = preset("grocery", recovery={"challenge_updates": challenge_updates, "uniform_share": 0.0})
    localizer = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    angles = np.linspace(-np.pi, np.pi, 120, endpoint=False)
    truth, odom = np.array([1.0, 1.0, 0.0]), np.zeros(3)
    swapped_from, asked, taken, held = 40, None, None, []
    for i in range(120):
        step = np.array([0.05, 0.0, 0.06])  # a slow circle inside the amber room
        ranges = occupancy.raycast(truth[None, :], angles, 6.0)[0] + rng.normal(0.0, 0.01, len(angles))
        observation = None
        if i % 5 == 0:
            seen = truth + np.array([5.0, 0.0, 0.0]) if i >= swapped_from else truth  # the violet room's reading
            embedding = encoder.encode(room_texts(seen[None, :]))[0]
            observation = SemanticObservation(embedding, None, "", float(i))
        estimate = localizer.step(odom, PreparedScan.from_arrays(ranges, angles, 6.0, max_beams=60), observation)
        in_amber = estimate.pose is not None and np.hypot(*(estimate.pose[:2] - truth[:2])) < 0.7
        held.append(in_amber)
        if (
            asked is None
            and i >= swapped_from
            and (localizer.info.recovered or "challenge_started" in localizer.info.extra)
        ):
            asked = i
        if asked is not None and taken is None and not in_amber:
            taken = i
        truth, odom = se2_compose(truth, step), se2_compose(odom, step)
    assert all(held[25:swapped_from])  # the pose was held in the amber room before the swap
    assert asked is not None  # the monitor asked for candidates
    if challenge_updates == 0:
        assert taken is not None and taken <= asked + 5  # the next semantic update took the mode
    else:
        assert taken is None or taken > asked + 5 * challenge_updates


def test_a_wrong_mode_in_the_identical_room_is_left_when_a_place_in_the_other_wins_the_challenge():
    """The counterpart of the test above: the filter starts tight and confident in the violet room while
    the robot drives in the amber one, whose scans fit the violet room exactly. The descriptions keep
    saying amber, so the monitor draws candidates there; tracked as a place (a small cloud of its own,
    resampled like the mode), the amber room out-explains the violet mode by the descriptions alone
    and takes over. One candidate path against the mode's resampled particles never won here: the path
    pays its own odometry drift in range evidence at every scan."""
    occupancy = two_identical_rooms()
    encoder = HashingEncoder()
    smap = two_room_semantic_map(occupancy, encoder)
    config = preset("lab", recovery={"uniform_share": 0.0})
    localizer = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    angles = np.linspace(-np.pi, np.pi, 120, endpoint=False)
    truth, odom = np.array([1.0, 1.0, 0.0]), np.zeros(3)
    localizer.initialize(truth + [5.0, 0.0, 0.0], np.diag([0.05**2, 0.05**2, 0.02**2]), odom)
    won, in_amber = None, []
    for i in range(150):
        ranges = occupancy.raycast(truth[None, :], angles, 6.0)[0] + rng.normal(0.0, 0.01, len(angles))
        observation = None
        if i % 5 == 0:
            observation = SemanticObservation(encoder.encode(room_texts(truth[None, :]))[0], None, "", float(i))
        estimate = localizer.step(odom, PreparedScan.from_arrays(ranges, angles, 6.0, max_beams=60), observation)
        margin = localizer.info.extra.get("challenge_margin")
        if won is None and localizer.info.recovered and margin is not None:
            won = (i, margin)
        in_amber.append(estimate.pose is not None and np.hypot(*(estimate.pose[:2] - truth[:2])) < 0.7)
        truth, odom = se2_compose(truth, np.array([0.05, 0.0, 0.06])), se2_compose(odom, np.array([0.05, 0.0, 0.06]))
    assert not any(in_amber[:10])  # it did start in the wrong room
    assert won is not None, "no challenge was won"
    assert won[1] >= config.recovery.challenge_log_ratio
    assert all(in_amber[-30:]), "the estimate did not settle in the amber room"
