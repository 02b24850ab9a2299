"""Look-alike places: the search finds the identical room and only it, refines onto it, draws no random
numbers, and keeps its cost bounded; a localizer that checks for them does not claim a pose its twin
explains as well, unless the descriptions rule the twin out."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.config import preset
from vlmgloc.filter.covariance import with_lookalikes
from vlmgloc.filter.lookalike import GRID_HEADINGS, MAX_GRID_POSES, RANKED, LookalikeSearch, PathScan
from vlmgloc.filter.mcl import MclLocalizer
from vlmgloc.filter.range_model import LikelihoodField, PreparedScan
from vlmgloc.filter.recovery import SemanticRecoveryMonitor
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.filter.vlm_gloc import make_localizer
from vlmgloc.geometry import angle_diff, se2_compose
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.encoder import HashingEncoder

from .test_confidence import RES, room_texts, two_room_semantic_map

ANGLES = np.linspace(-np.pi, np.pi, 120, endpoint=False)
TRUTH = np.array([1.3, 1.6, 0.3])  # in room A; room B is room A shifted by 5 m
TWIN = TRUTH + np.array([5.0, 0.0, 0.0])


def room(box_at: tuple[float, float] = (2.8, 0.4)) -> np.ndarray:
    """A 4 m x 3 m room with a 0.7 m x 0.6 m box (lower-left corner ``box_at``) and a shelf on the same
    side, which leave it no symmetry."""
    cells = np.zeros((int(3.0 / RES), int(4.0 / RES)), dtype=np.int8)
    x, y = (int(v / RES) for v in box_at)
    cells[y : y + int(0.6 / RES), x : x + int(0.7 / RES)] = 100
    cells[int(2.2 / RES) : int(2.5 / RES), int(2.3 / RES) : int(3.5 / RES)] = 100  # the shelf
    return cells


def two_identical_rooms(box_b: tuple[float, float] = (2.8, 0.4)) -> OccupancyMap:
    """Two such rooms side by side, a solid 1 m wall between (room B is room A shifted by 5 m);
    room B's box at ``box_b``."""
    wall = np.full((int(3.0 / RES), int(1.0 / RES)), 100, dtype=np.int8)
    grid = np.hstack([room(), wall, room(box_b)])
    return OccupancyMap.from_array(np.pad(grid, int(0.2 / RES), constant_values=100), RES)


def rooms_with_the_box_moved() -> OccupancyMap:
    """The two rooms, with room B's box in another corner: a scan of room A fits nowhere else."""
    return two_identical_rooms(box_b=(0.5, 0.3))


def scan_at(occupancy: OccupancyMap, pose: np.ndarray, rng: np.random.Generator) -> PreparedScan:
    ranges = occupancy.raycast(pose[None, :], ANGLES, 6.0)[0] + rng.normal(0.0, 0.01, len(ANGLES))
    return PreparedScan.from_arrays(ranges, ANGLES, 6.0, max_beams=60)


def search_in(occupancy: OccupancyMap) -> LookalikeSearch:
    return LookalikeSearch(LikelihoodField(occupancy, preset("lab").range_model), occupancy, exclusion_m=1.0)


def test_the_search_finds_the_identical_room_and_refines_onto_the_same_pose_there() -> None:
    occupancy = two_identical_rooms()
    scan = scan_at(occupancy, TRUTH, np.random.default_rng(0))
    found = search_in(occupancy).search(TRUTH, scan)
    best = found.poses[0]
    # the grid is 0.25 m x 10 deg: the pattern search brings the place to within a few cm of the twin pose
    assert np.hypot(*(best[:2] - TWIN[:2])) < 0.08
    assert abs(float(angle_diff(best[2], TWIN[2]))) < 0.03
    assert abs(found.fits[0] - found.mode_fit) < 0.05
    assert found.within(0.05)[0]
    # the mode itself is refined by the same search and stays where it was
    assert np.hypot(*(found.mode_pose[:2] - TRUTH[:2])) < 0.05
    # no other place explains the scan: the second best fits clearly worse
    assert not found.within(0.05)[1:].any()


def test_no_lookalike_when_the_other_room_differs() -> None:
    occupancy = rooms_with_the_box_moved()
    scan = scan_at(occupancy, TRUTH, np.random.default_rng(0))
    found = search_in(occupancy).search(TRUTH, scan)
    assert not found.within(0.05).any()
    assert found.fits[0] < found.mode_fit - 0.1


def test_the_search_is_deterministic() -> None:
    occupancy = two_identical_rooms()
    scan = scan_at(occupancy, TRUTH, np.random.default_rng(0))
    first, second = search_in(occupancy).search(TRUTH, scan), search_in(occupancy).search(TRUTH, scan)
    np.testing.assert_array_equal(first.poses, second.poses)
    np.testing.assert_array_equal(first.fits, second.fits)


def test_a_large_map_is_searched_on_a_coarser_grid_of_bounded_size() -> None:
    occupancy = OccupancyMap.from_array(np.pad(np.zeros((1200, 1200), dtype=np.int8), 1, constant_values=100), 0.1)
    search = search_in(occupancy)
    grid = search.grid()
    assert search.spacing_m > 0.25
    assert len(grid) <= 1.05 * MAX_GRID_POSES
    assert len(grid) % GRID_HEADINGS == 0
    assert occupancy.is_free(grid[:, :2]).all()


def drive_in_room_a(localizer, steps: int, observe=None, withheld: list | None = None) -> list[bool]:
    """Start the localizer tight on the truth in room A (no particle in room B) and drive a slow circle;
    ``withheld`` gets each step's ``StepInfo.withheld``."""
    rng = np.random.default_rng(1)
    truth, odom = TRUTH.copy(), np.zeros(3)
    localizer.initialize(truth, np.diag([0.05**2, 0.05**2, 0.02**2]), odom)
    said = []
    for i in range(steps):
        observation = observe(i, truth) if observe is not None else None
        estimate = localizer.step(odom, scan_at(localizer.map, truth, rng), observation)
        assert estimate.pose is not None and np.hypot(*(estimate.pose[:2] - truth[:2])) < 0.3
        said.append(estimate.converged)
        if withheld is not None:
            withheld.append(localizer.info.withheld)
        step = np.array([0.05, 0.0, 0.06])
        truth, odom = se2_compose(truth, step), se2_compose(odom, step)
    return said


@pytest.mark.parametrize("rooms", ["identical", "box moved"])
def test_amcl_does_not_claim_a_pose_the_identical_room_explains_as_well(rooms: str) -> None:
    """Every particle is in room A, so the cloud is tight and alone and the scans fit: without the check
    it is converged after confirm_updates. Room B fits every scan as well, so with the check it never is;
    with room B's box moved, the check finds nothing and the claim comes as before. The poses are the
    same with and without the check."""
    occupancy = two_identical_rooms() if rooms == "identical" else rooms_with_the_box_moved()
    poses, said, covariances, withheld = {}, {}, {}, {False: [], True: []}
    for check in (False, True):
        config = preset("lab", estimate={"lookalike_check": check}, recovery={"enabled": False})
        localizer = make_localizer("amcl", occupancy, None, config, np.random.default_rng(0))
        said[check] = drive_in_room_a(localizer, 30, withheld=withheld[check])
        poses[check] = localizer.particles.poses.copy()
        covariances[check] = localizer.last_estimate.covariance
    np.testing.assert_array_equal(poses[False], poses[True])
    assert any(said[False])
    confirmed = config.estimate.confirm_updates
    assert set(withheld[False][confirmed:]) == {None}
    if rooms == "identical":
        assert not any(said[True])
        assert set(withheld[True][confirmed:]) == {"lookalike"}
        # and the covariance published says where else the robot may be: it spans room B, 5 m along x
        assert covariances[True][0, 0] > 4.0 > 0.1 > covariances[False][0, 0]
    else:
        assert said[True] == said[False]
        np.testing.assert_array_equal(covariances[True], covariances[False])


def walls_only(poses: np.ndarray) -> list[str]:
    """What a camera reads where the rooms' signs are gone: only the wall faced, alike in both rooms."""
    return [text.split("; ")[1] for text in room_texts(poses)]


@pytest.mark.parametrize("signs", ["differ", "alike"])
def test_vlmgloc_claims_the_pose_when_the_descriptions_rule_the_identical_room_out(signs: str, monkeypatch) -> None:
    """The scans cannot tell the rooms apart. Where the rooms' signs differ, the descriptions score room B
    below room A and rule it out, so VLM-GLoc claims the pose; where they read alike, nothing rules room B
    out and it does not. With the semantic veto forced on, the same drive claims nothing and says so."""
    occupancy = two_identical_rooms()
    encoder = HashingEncoder()
    smap = two_room_semantic_map(occupancy, encoder, room_texts if signs == "differ" else walls_only)
    config = preset("lab", estimate={"lookalike_check": True}, recovery={"enabled": False})
    localizer = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(0))

    def observe(i: int, truth: np.ndarray) -> SemanticObservation | None:
        if i % 3:
            return None
        texts = (room_texts if signs == "differ" else walls_only)(truth[None, :])
        return SemanticObservation(encoder.encode(texts)[0], None, "", float(i))

    withheld: list[str | None] = []
    said = drive_in_room_a(localizer, 40, observe, withheld)
    if signs == "differ":
        assert any(said[-10:]) and None in withheld[-10:]
    else:
        assert not any(said) and "lookalike" in withheld
    monkeypatch.setattr(SemanticRecoveryMonitor, "semantic_low", property(lambda monitor: True))
    vetoed: list[str | None] = []
    localizer = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(0))
    assert not any(drive_in_room_a(localizer, 40, observe, vetoed))
    assert ("semantic" in vetoed) is (signs == "differ")


class SaysWhereItWas(MclLocalizer):
    """A localizer whose every observation says "at capture, x was ``stamp``" (log likelihood -10 |x - stamp|)."""

    def _measure(self, scan, semantic):
        if semantic is not None:
            self.remember_observation(semantic)

    def _semantic_log_likelihood_at(self, semantic, poses_at_capture):
        return -10.0 * np.abs(poses_at_capture[:, 0] - semantic.stamp)


def test_look_alikes_are_judged_where_they_stood_when_each_observation_was_captured() -> None:
    """The observation was taken at x = 1 (the robot there); the robot has since driven 1 m along x, so the
    mode is at x = 2. A place at x = 7 stood at x = 6 then: 50 log units worse, ruled out. A place 3 m to the
    side stood at x = 1 too: as likely, kept. One 0.04 m ahead is 0.4 worse, within the 0.5 margin: kept."""
    localizer = SaysWhereItWas(two_identical_rooms(), preset("lab"), np.random.default_rng(0))
    localizer.step(np.zeros(3), None, SemanticObservation(None, None, "", 1.0))
    localizer.step(np.array([1.0, 0.0, 0.0]))
    mode = np.array([2.0, 1.0, 0.0])
    places = np.array([[7.0, 1.0, 0.0], [2.0, 4.0, 0.0], [2.04, 1.0, 0.0]])
    assert localizer._lookalikes_ruled_out(mode, places).tolist() == [True, False, False]
    # a delayed observation (captured 0.5 m before the step it is applied at) is judged at its capture
    localizer.step(np.array([1.5, 0.0, 0.0]), None, SemanticObservation(None, None, "", 2.0, np.array([0.5, 0.0, 0.0])))
    mode = np.array([2.5, 1.0, 0.0])
    places = np.array([[2.5, 4.0, 0.0], [3.5, 1.0, 0.0]])
    assert localizer._lookalikes_ruled_out(mode, places).tolist() == [False, True]


def test_the_covariance_spans_look_alike_places_as_equally_likely_modes_known_answer() -> None:
    """One place 5 m along x, as likely as the mode: the mixture's second moment about the pose adds
    25 / 2 in x (a standard deviation of 0.71 x 5 m); heading offsets are wrapped; no place, no change."""
    cov = np.diag([0.01, 0.01, 0.001])
    center = np.array([1.0, 2.0, 3.0])
    wide = with_lookalikes(cov, center, np.array([[6.0, 2.0, -3.0]]))
    heading = float(angle_diff(-3.0, 3.0))  # 0.28 rad the short way round, not 6 rad
    np.testing.assert_allclose(
        wide, cov + np.array([[12.5, 0.0, 2.5 * heading], [0.0, 0.0, 0.0], [2.5 * heading, 0.0, heading**2 / 2]])
    )
    np.testing.assert_array_equal(with_lookalikes(cov, center, np.zeros((0, 3))), cov)


def test_no_return_rays_are_cast_only_where_they_can_matter_and_the_ranking_is_exact() -> None:
    """A forward depth row whose far beams return nothing (they are scored as rays through the map): the
    pruned grid scoring gives exactly the values and the order of scoring every grid pose, over the best
    ranked poses, and casts rays for fewer poses than the grid has."""
    occupancy = two_identical_rooms()
    angles = np.linspace(-0.6, 0.6, 40)
    ranges = occupancy.raycast(TRUTH[None, :], angles, 2.5)[0]
    no_return = ~np.isfinite(ranges) | (ranges >= 2.5)
    scan = PreparedScan.from_arrays(np.where(no_return, np.nan, ranges), angles, 2.5, no_return=no_return)
    assert scan.n_free > 0 and scan.n_beams > 0
    search = search_in(occupancy)
    grid = search.grid()
    eligible = np.hypot(grid[:, 0] - TRUTH[0], grid[:, 1] - TRUTH[1]) >= 1.0
    everywhere = np.where(eligible, search.fit(grid, scan), -np.inf)
    cast = []
    original = search.field.no_return_log_likelihood
    search.field.no_return_log_likelihood = lambda poses, s: cast.append(len(poses)) or original(poses, s)
    pruned = search._grid_fits(grid, scan, eligible, RANKED)
    best = np.argsort(-everywhere, kind="stable")[:RANKED]
    np.testing.assert_array_equal(np.argsort(-pruned, kind="stable")[:RANKED], best)
    np.testing.assert_array_equal(pruned[best], everywhere[best])
    assert sum(cast) < np.count_nonzero(eligible)


def narrow_scan_at(occupancy: OccupancyMap, pose: np.ndarray, rng: np.random.Generator) -> PreparedScan:
    """A 70 degree depth-camera-like scan (60 beams) from ``pose``."""
    angles = np.linspace(-0.61, 0.61, 60)
    ranges = occupancy.raycast(pose[None, :], angles, 6.0)[0] + rng.normal(0.0, 0.01, len(angles))
    return PreparedScan.from_arrays(ranges, angles, 6.0, max_beams=60)


@pytest.mark.parametrize("rooms", ["identical", "box moved"])
def test_a_lookalike_must_fit_the_path_there_not_only_the_latest_scan(rooms: str) -> None:
    """The robot turned in place from facing room A's box to facing its shelf. Facing the shelf it sees
    what it would see in room B either way; where it saw the box, room B has open floor when its box was
    moved away. The latest scan alone finds room B in both maps; the path finds it only where the rooms
    are identical."""
    occupancy = two_identical_rooms() if rooms == "identical" else two_identical_rooms(box_b=(0.5, 0.3))
    rng = np.random.default_rng(0)
    now = np.array([1.3, 1.6, 0.6])
    then = np.array([1.3, 1.6, -0.35])
    latest, earlier = narrow_scan_at(occupancy, now, rng), narrow_scan_at(occupancy, then, rng)
    back = np.array([0.0, 0.0, -0.95])  # then = now + back
    search = search_in(occupancy)

    def twin_is_a_lookalike(found) -> bool:
        near_twin = np.hypot(found.poses[:, 0] - now[0] - 5.0, found.poses[:, 1] - now[1]) < 0.3
        return bool((near_twin & found.within(0.05)).any())

    assert twin_is_a_lookalike(search.search(now, latest))
    assert twin_is_a_lookalike(search.search(now, latest, [PathScan(earlier, back)])) == (rooms == "identical")


@pytest.mark.parametrize("rooms", ["identical", "box moved"])
def test_a_standing_claim_is_withdrawn_only_for_a_place_the_path_there_fits(rooms: str) -> None:
    """The same turn in place, through the localizer: the scan before is kept with its odometry (the robot
    turned 0.95 rad since). Before a claim, room B withholds it in both maps (the latest scan alone
    decides); a claim that stands is withdrawn for room B only where the rooms are identical."""
    occupancy = two_identical_rooms() if rooms == "identical" else two_identical_rooms(box_b=(0.5, 0.3))
    rng = np.random.default_rng(0)
    now, then = np.array([1.3, 1.6, 0.6]), np.array([1.3, 1.6, -0.35])
    odom_then = np.array([4.0, -2.0, 1.0])
    odom_now = se2_compose(odom_then, np.array([0.0, 0.0, 0.95]))
    config = preset("lab", estimate={"lookalike_scans": 2}, recovery={"enabled": False})
    localizer = make_localizer("amcl", occupancy, None, config, np.random.default_rng(0))
    localizer.initialize(then, np.diag([0.05**2, 0.05**2, 0.02**2]), odom_then)
    localizer.step(odom_then, narrow_scan_at(occupancy, then, rng))
    localizer.step(odom_now)  # the turn; the latest scan is searched as this step's would be
    latest = narrow_scan_at(occupancy, now, rng)

    def twin_found(standing: bool) -> bool:
        places = localizer._search_lookalikes(now, latest, standing)
        return bool((np.hypot(places[:, 0] - now[0] - 5.0, places[:, 1] - now[1]) < 0.3).any())

    assert twin_found(standing=False)
    assert twin_found(standing=True) == (rooms == "identical")
