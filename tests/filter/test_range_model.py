import dataclasses
import math

import numpy as np
import pytest

from vlmgloc.config import RangeModelConfig
from vlmgloc.data.contract import Scan
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.range_model import LikelihoodField, PreparedScan
from vlmgloc.maps import OccupancyMap

RANGE_MAX = 8.0
CFG = RangeModelConfig(sigma_hit=0.3, z_hit=0.95, z_rand=0.05, max_distance_m=2.0)
RAND = 0.05 / RANGE_MAX


def wall_map(origin=(0.0, 0.0, 0.0)) -> OccupancyMap:
    """4 m x 4 m at 0.1 m; one occupied column at x in [3.0, 3.1)."""
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[:, 30] = 100
    return OccupancyMap.from_array(grid, 0.1, origin)


def p_hit(d: float) -> float:
    return 0.95 * math.exp(-d * d / (2 * 0.3**2)) + RAND


def test_hand_worked_scan():
    field = LikelihoodField(wall_map(), CFG)
    pose = np.array([[1.05, 2.05, 0.0]])
    # beam 0: 2.0 m ahead ends in the wall cell (d = 0); beam 1: 1.5 m ahead, 0.5 m from the wall;
    # beam 2 (pi): 1.5 m back ends off the map (z_rand only); beam 3 (pi): 0.5 m back, 2.5 m from
    # the wall, clipped to 2.0; beam 4: NaN (skipped); beam 5: max range (skipped).
    ranges = np.array([2.0, 1.5, 1.5, 0.5, np.nan, RANGE_MAX])
    angles = np.array([0.0, 0.0, np.pi, np.pi, 0.3, 0.6])
    scan = PreparedScan.from_arrays(ranges, angles, RANGE_MAX)
    assert scan.n_beams == 4
    result = field.evaluate(pose, scan, log_likelihood=True, amcl_weight=True)
    beams = [p_hit(0.0), p_hit(0.5), RAND, p_hit(2.0)]
    assert result.n_beams == 4
    assert result.log_likelihood[0] == pytest.approx(sum(math.log(p) for p in beams), rel=1e-5)
    assert result.amcl_weight[0] == pytest.approx(1.0 + sum(p**3 for p in beams), rel=1e-5)


def test_turned_pose_and_rotated_map_origin_agree_with_distance_lookup():
    occupancy = wall_map(origin=(-1.0, 0.5, 0.4))
    field = LikelihoodField(occupancy, CFG)
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-1, 3, 50), rng.uniform(0, 4, 50), rng.uniform(-np.pi, np.pi, 50)])
    angles = np.linspace(-np.pi, np.pi, 30, endpoint=False)
    ranges = rng.uniform(0.2, 3.0, 30)
    scan = PreparedScan.from_arrays(ranges, angles, RANGE_MAX)
    got = field.evaluate(poses, scan).log_likelihood
    c, s = np.cos(poses[:, 2:3] + angles), np.sin(poses[:, 2:3] + angles)
    ends = np.stack([poses[:, 0:1] + ranges * c, poses[:, 1:2] + ranges * s], axis=-1)
    d = occupancy.distance_at(ends, outside=np.nan)
    p = np.where(np.isnan(d), RAND, 0.95 * np.exp(-(np.minimum(d, 2.0) ** 2) / 0.18) + RAND)
    assert got == pytest.approx(np.log(p).sum(axis=1), rel=1e-4)


def test_true_pose_scores_best():
    occupancy = wall_map()
    field = LikelihoodField(occupancy, CFG)
    truth = np.array([1.05, 2.05, 0.1])
    angles = np.linspace(-0.6, 0.6, 25)
    scan = PreparedScan.from_arrays(occupancy.raycast(truth, angles, RANGE_MAX), angles, RANGE_MAX)
    poses = np.array([truth, truth + [0.5, 0, 0], truth + [0, 0, 0.3], truth - [0.4, 0, 0]])
    ll = field.evaluate(poses, scan).log_likelihood
    assert int(np.argmax(ll)) == 0


def test_beam_subsample_is_even_over_valid_beams():
    ranges = np.arange(1.0, 11.0)
    ranges[[1, 4]] = np.nan
    scan = PreparedScan.from_arrays(ranges, np.arange(10.0), 20.0, max_beams=3)
    assert list(scan.angles) == [0.0, 6.0, 9.0]  # valid 0,2,3,5,6,7,8,9 -> positions 0, 3.5 (rounds to 4), 7
    empty = PreparedScan.from_arrays(np.full(4, np.nan), np.zeros(4), 5.0)
    result = LikelihoodField(wall_map(), CFG).evaluate(np.zeros((3, 3)), empty, amcl_weight=True)
    assert result.n_beams == 0 and np.all(result.log_likelihood == 0) and np.all(result.amcl_weight == 1)


def test_mounted_sensor_hand_worked():
    """A lidar 0.5 m ahead of the robot, turned 90 deg left: a 1.45 m beam at sensor angle -90 deg
    points along the robot's heading and ends 1.95 m ahead of the robot (x = 1.05), in the wall."""
    field = LikelihoodField(wall_map(), CFG)
    scan = PreparedScan.from_arrays(
        np.array([1.45, 1.0]), np.array([-np.pi / 2, 0.0]), RANGE_MAX, mount=(0.5, 0.0, np.pi / 2)
    )
    np.testing.assert_allclose(scan.local_xy, [[1.95, 0.0], [0.5, 1.0]], atol=1e-12)
    np.testing.assert_allclose(scan.angles, [0.0, np.pi / 2])
    got = field.evaluate(np.array([[1.05, 2.05, 0.0]]), scan).log_likelihood[0]
    # beam 2 ends at (1.55, 3.05), in the cell whose centre is 1.5 m from the wall cell's centre
    assert got == pytest.approx(math.log(p_hit(0.0)) + math.log(p_hit(1.5)), rel=1e-5)


def test_mount_equals_scoring_the_sensor_pose():
    """Scoring robot poses with a mounted scan = scoring the composed sensor poses with an unmounted one."""
    occupancy = wall_map()
    field = LikelihoodField(occupancy, CFG)
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(0.5, 2.5, 40), rng.uniform(0.5, 3.5, 40), rng.uniform(-np.pi, np.pi, 40)])
    angles = np.linspace(-2.3, 2.3, 25)
    ranges = rng.uniform(0.3, 3.0, 25)
    mount = (0.10, -0.04, 0.3)
    mounted = field.evaluate(poses, PreparedScan.from_arrays(ranges, angles, RANGE_MAX, mount=mount)).log_likelihood
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    sensor = np.column_stack(
        [poses[:, 0] + c * mount[0] - s * mount[1], poses[:, 1] + s * mount[0] + c * mount[1], poses[:, 2] + mount[2]]
    )
    plain = field.evaluate(sensor, PreparedScan.from_arrays(ranges, angles, RANGE_MAX)).log_likelihood
    assert mounted == pytest.approx(plain, rel=1e-4)


def test_from_scan_reads_the_scan_mount_and_rejects_nan():
    from vlmgloc.data.contract import Scan

    scan = Scan(angle_min=0.0, angle_increment=0.1, range_max=8.0, ranges=[1.0], mount=[0.1, 0.0, 0.0])
    np.testing.assert_allclose(PreparedScan.from_scan(scan).local_xy, [[1.1, 0.0]])
    assert (
        PreparedScan.from_scan(Scan(angle_min=0.0, angle_increment=0.1, range_max=8.0, ranges=[1.0])).local_xy[0, 0]
        == 1.0
    )
    from vlmgloc.errors import LocalizationError

    with pytest.raises(LocalizationError, match="mount"):
        PreparedScan.from_arrays(np.array([1.0]), np.array([0.0]), RANGE_MAX, mount=(np.nan, 0.0, 0.0))


def thick_block_map() -> OccupancyMap:
    """6 m x 4 m at 0.1 m; a block 1.5 m thick at x in [3.0, 4.5) fills the whole height."""
    grid = np.zeros((40, 60), dtype=np.int8)
    grid[:, 30:45] = 100
    return OccupancyMap.from_array(grid, 0.1)


def test_surface_field_measures_depth_inside_obstacles():
    occupancy = thick_block_map()
    surface = occupancy.surface_distance_field
    classic = occupancy.distance_field
    assert surface[20, 30] == 0.0 and surface[20, 44] == 0.0  # the boundary layers
    assert surface[20, 32] == pytest.approx(0.2) and surface[20, 37] == pytest.approx(0.7)
    assert classic[20, 37] == 0.0
    assert np.array_equal(surface[:, :30], classic[:, :30])  # free space is unchanged


@pytest.mark.parametrize(
    ("angles", "one_sided"),
    [
        (np.radians(np.linspace(-30, 30, 64)), True),
        (np.linspace(-np.pi, np.pi, 90, endpoint=False), False),
        (np.array([0.0, np.pi - 0.1, -np.pi + 0.1]), False),
        (np.radians([170.0, -170.0]), True),  # 20 deg across the +-180 deg seam
        (np.radians(np.linspace(-90, 90, 181)), False),  # a 180 deg front lidar
        (np.radians(np.linspace(-80, 80, 161)), True),
    ],
)
def test_one_sided_scans(angles, one_sided):
    scan = PreparedScan.from_arrays(np.full(len(angles), 2.0), angles, RANGE_MAX)
    assert scan.one_sided is one_sided


def test_one_sided_is_the_sensors_coverage_not_the_beams_that_returned():
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    ranges = np.where(np.abs(angles) < 0.5, 2.0, np.nan)  # only the forward beams hit anything
    assert PreparedScan.from_arrays(ranges, angles, RANGE_MAX).one_sided is False


def test_forward_camera_scan_is_not_pulled_into_a_thick_obstacle():
    """The bug the surface field fixes: a 60 deg depth row facing a thick block scores a pose 0.2 m
    *ahead* of the true one as well as the true one on the classic field (its endpoints sink into the
    block at no cost), so the filter drifted forward; the surface field keeps the true pose best."""
    occupancy = thick_block_map()
    true_pose = np.array([1.0, 2.0, 0.0])
    angles = np.radians(np.linspace(-30, 30, 31))
    ranges = occupancy.raycast(true_pose[None], angles, RANGE_MAX)[0]
    scan = PreparedScan.from_arrays(ranges, angles, RANGE_MAX)
    poses = np.array([true_pose + [shift, 0.0, 0.0] for shift in (0.0, 0.2, 0.4)])
    classic = (
        LikelihoodField(occupancy, CFG.model_copy(update={"field": "obstacle"})).evaluate(poses, scan).log_likelihood
    )
    surface = (
        LikelihoodField(occupancy, CFG.model_copy(update={"field": "surface"})).evaluate(poses, scan).log_likelihood
    )
    auto = LikelihoodField(occupancy, CFG.model_copy(update={"field": "auto"})).evaluate(poses, scan).log_likelihood
    assert classic[1] >= classic[0] - 1e-6 and classic[2] >= classic[0] - 1e-6
    assert surface[0] > surface[1] > surface[2]
    assert auto == pytest.approx(surface)


def test_fields_on_one_map_share_their_tables_and_keep_their_own_model():
    """Every localizer of an evaluation run builds a field on the same map: the per-beam tables are
    built once per map and model (not inside each run's first step), and a different sigma_hit or
    another map gets its own, with the hand-worked values."""
    occ = wall_map()
    pose = np.array([[1.05, 2.05, 0.0]])
    scan = PreparedScan.from_arrays(np.array([2.0, 1.5]), np.array([0.0, 0.0]), RANGE_MAX)
    first, second = LikelihoodField(occ, CFG), LikelihoodField(occ, CFG)
    a = first.evaluate(pose, scan).log_likelihood
    assert second._tables_for(RANGE_MAX, False)[0] is first._tables_for(RANGE_MAX, False)[0]
    np.testing.assert_allclose(second.evaluate(pose, scan).log_likelihood, a)
    assert a[0] == pytest.approx(math.log(p_hit(0.0)) + math.log(p_hit(0.5)), rel=1e-5)

    wide = LikelihoodField(occ, RangeModelConfig(sigma_hit=0.6, z_hit=0.95, z_rand=0.05, max_distance_m=2.0))
    assert wide._tables_for(RANGE_MAX, False)[0] is not first._tables_for(RANGE_MAX, False)[0]
    p_wide = 0.95 * math.exp(-0.25 / (2 * 0.6**2)) + RAND
    assert wide.evaluate(pose, scan).log_likelihood[0] == pytest.approx(
        math.log(p_hit(0.0)) + math.log(p_wide), rel=1e-5
    )
    other = LikelihoodField(wall_map(), CFG)
    assert other._tables_for(RANGE_MAX, False)[0] is not first._tables_for(RANGE_MAX, False)[0]


@pytest.mark.parametrize(
    ("field", "computed"),
    [("obstacle", {"distance_field"}), ("surface", {"surface_distance_field"}), ("auto", None)],
)
def test_field_computes_the_distance_fields_it_may_use_when_made(field, computed):
    """A field computes its map's distance fields when it is made (not at the first scan, where a
    large store's 0.7 s each would stall the filter), and only those its model may score on."""
    occ = wall_map()
    LikelihoodField(occ, RangeModelConfig(field=field))
    cached = {name for name in ("distance_field", "surface_distance_field") if name in vars(occ)}
    assert cached >= (computed or {"distance_field", "surface_distance_field"})
    if field == "obstacle":
        assert "surface_distance_field" not in cached


def _cloud(center, n=200, sigma=0.05, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(center, dtype=np.float64) + rng.normal(0.0, [sigma, sigma, 0.01], (n, 3))


def test_beam_skipping_drops_the_beam_that_ends_on_an_obstacle_the_map_lacks():
    """Cloud at x = 1.05 facing the wall at x = 3.0: beams of 1.95 m end on it for every particle; a
    beam of 1.0 m ends on a person 1 m short of the wall (no particle explains it) and is skipped.
    Scored with the mask, the scan equals the scan without that beam."""
    config = CFG.model_copy(update={"beam_skip": True})
    field = LikelihoodField(wall_map(), config)
    poses = _cloud([1.05, 2.05, 0.0])
    angles = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    ranges = 1.95 / np.cos(angles)
    ranges[2] = 1.0
    scan = PreparedScan.from_arrays(ranges, angles, RANGE_MAX)
    mask = field.beam_mask(poses, scan)
    assert mask is not None and mask.tolist() == [True, True, False, True, True]
    kept = field.evaluate(poses, scan, beams=mask)
    without = field.evaluate(poses, PreparedScan.from_arrays(np.delete(ranges, 2), np.delete(angles, 2), RANGE_MAX))
    assert kept.n_beams == 4
    assert kept.log_likelihoods() == pytest.approx(without.log_likelihoods(), rel=1e-6)


def test_beam_skipping_keeps_every_beam_when_the_cloud_explains_all_or_almost_none():
    config = CFG.model_copy(update={"beam_skip": True, "beam_skip_error_threshold": 0.5})
    field = LikelihoodField(wall_map(), config)
    angles = np.array([-0.1, 0.0, 0.1])
    on_wall = PreparedScan.from_arrays(1.95 / np.cos(angles), angles, RANGE_MAX)
    assert field.beam_mask(_cloud([1.05, 2.05, 0.0]), on_wall) is None  # nothing to skip
    # two of three beams unexplained (>= half): the cloud is suspect, not the beams
    mostly_short = PreparedScan.from_arrays(np.array([1.95 / np.cos(0.1), 0.8, 0.9]), angles, RANGE_MAX)
    assert field.beam_mask(_cloud([1.05, 2.05, 0.0]), mostly_short) is None


def test_beam_skipping_counts_particles_and_keeps_a_beam_only_above_the_threshold():
    """All particles at (1.05, 2.05): those facing +x put beam A (ahead, 1.95 m) on the wall, those facing
    +y put beam B (to their right, 1.95 m) on it. A beam is kept when more than half the particles
    explain it; with both skipped (error threshold 1.0) every beam counts again."""
    config = CFG.model_copy(update={"beam_skip": True, "beam_skip_threshold": 0.5, "beam_skip_error_threshold": 1.0})
    field = LikelihoodField(wall_map(), config)
    scan = PreparedScan.from_arrays(np.array([1.95, 1.95]), np.array([0.0, -np.pi / 2]), RANGE_MAX)

    def cloud(facing_x: int, facing_y: int) -> np.ndarray:
        return np.array([[1.05, 2.05, 0.0]] * facing_x + [[1.05, 2.05, np.pi / 2]] * facing_y)

    mask = field.beam_mask(cloud(6, 5), scan)
    assert mask is not None and mask.tolist() == [True, False]
    mask = field.beam_mask(cloud(5, 6), scan)
    assert mask is not None and mask.tolist() == [False, True]
    assert field.beam_mask(cloud(5, 5), scan) is None  # half is not more than half: both go, so all count


NO_RETURN_CFG = CFG.model_copy(update={"no_return_probability": 0.1})


def open_hall_map() -> OccupancyMap:
    """10 m x 4 m at 0.1 m: one occupied column at x in [3.0, 3.1) for y < 2 m, an unknown column at
    x in [3.0, 3.1) for y >= 2 m, free everywhere else."""
    grid = np.zeros((40, 100), dtype=np.int8)
    grid[:20, 30] = 100
    grid[20:, 30] = -1
    return OccupancyMap.from_array(grid, 0.1)


def test_a_no_return_beam_costs_its_log_probability_where_the_map_puts_an_obstacle_in_range():
    field = LikelihoodField(open_hall_map(), NO_RETURN_CFG)
    # range_max 5, sigma_hit 0.3: rays are checked from range_min (0.2) to 4.4 m
    scan = PreparedScan.from_arrays(
        np.array([np.nan, np.nan]), np.array([0.0, np.pi]), 5.0, 0.2, no_return=np.array([True, True])
    )
    assert scan.n_beams == 0 and scan.n_free == 2 and scan.n_judged == 2
    poses = np.array(
        [
            [1.05, 1.05, 0.0],  # beam 0 meets the wall 1.95 m ahead, beam 1 leaves the map: one blocked ray
            [1.05, 1.05, np.pi],  # the same two rays swapped
            [1.05, 3.05, 0.0],  # beam 0 crosses the unknown column: unknown is not an obstacle
            [7.55, 1.05, np.pi],  # beam 0 meets the wall 4.45 m ahead: beyond 4.4 m, not blocked
            [3.45, 1.05, np.pi],  # beam 0 meets the wall 0.35 m ahead: blocked
            [3.15, 1.05, np.pi],  # the wall is 0.05 m ahead, nearer than range_min: the sensor could not see it
        ]
    )
    log_p = math.log(0.1)
    expected = [log_p, log_p, 0.0, 0.0, log_p, 0.0]
    np.testing.assert_allclose(field.no_return_log_likelihood(poses, scan), expected, atol=1e-12)
    result = field.evaluate(poses, scan)
    np.testing.assert_allclose(result.log_likelihoods(), expected, atol=1e-12)
    assert result.n_beams == 2
    # a scan prepared without its no-returns (the classic field, nav2 amcl) scores nothing here
    classic = PreparedScan.from_arrays(np.array([np.nan, np.nan]), np.array([0.0, np.pi]), 5.0, 0.2)
    assert field.evaluate(poses, classic).n_beams == 0
    np.testing.assert_array_equal(field.evaluate(poses, classic).log_likelihoods(), np.zeros(6))


def test_no_return_rays_start_at_the_sensor_mount_and_add_to_the_returned_beams():
    field = LikelihoodField(open_hall_map(), NO_RETURN_CFG)
    pose = np.array([[0.55, 1.05, 0.0]])
    # a sensor 0.5 m ahead, turned by pi: its no-return ray points back from x = 1.05 and leaves the map
    back = PreparedScan.from_arrays(
        np.array([np.nan]), np.array([0.0]), 5.0, 0.2, mount=(0.5, 0.0, np.pi), no_return=np.array([True])
    )
    assert back.free_angles == pytest.approx([np.pi]) and back.sensor_xy == (0.5, 0.0)
    assert field.no_return_log_likelihood(pose, back)[0] == 0.0
    # turned forward instead, the same ray meets the wall 1.95 m ahead of the sensor
    ahead = PreparedScan.from_arrays(
        np.array([1.0, np.nan]),
        np.array([np.pi / 2, 0.0]),
        5.0,
        0.2,
        mount=(0.5, 0.0, 0.0),
        no_return=np.array([False, True]),
    )
    returns_only = dataclasses.replace(ahead, free_angles=np.zeros(0))
    total = field.evaluate(pose, ahead).log_likelihoods()[0]
    assert total == pytest.approx(field.evaluate(pose, returns_only).log_likelihoods()[0] + math.log(0.1))


def test_no_return_beams_are_subsampled_evenly():
    angles = np.linspace(-0.5, 0.5, 11)
    scan = PreparedScan.from_arrays(np.full(11, np.nan), angles, 5.0, no_return=np.ones(11, bool), max_no_returns=3)
    np.testing.assert_allclose(scan.free_angles, [-0.5, 0.0, 0.5])
    assert PreparedScan.from_arrays(np.full(11, np.nan), angles, 5.0).n_free == 0
    with pytest.raises(LocalizationError, match="no-return flags"):
        PreparedScan.from_arrays(np.full(11, np.nan), angles, 5.0, no_return=np.ones(3, bool))


def test_a_scan_says_which_beams_saw_nothing_within_range():
    scan = Scan(
        angle_min=0.0,
        angle_increment=0.1,
        range_min=0.2,
        range_max=5.0,
        ranges=[1.0, None, float("nan"), float("inf"), 5.0, 0.1, float("-inf"), 4.99],
    )
    # null, NaN, +inf and range_max itself saw nothing; 0.1 and -inf were too close, not free
    np.testing.assert_array_equal(scan.no_return_mask(), [False, True, True, True, True, False, False, False])
    prepared = PreparedScan.from_scan(scan, no_returns=True)
    assert prepared.n_beams == 2 and prepared.free_angles == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert PreparedScan.from_scan(scan).n_free == 0


def test_see_through_share_counts_beams_that_pass_a_mapped_wall_and_excuses_those_that_stop_short():
    """Hall map, wall 1.95 m ahead of the sensor at x = 1.05 (range_max 5, range_min 0.2, margin 0.3)."""
    field = LikelihoodField(open_hall_map(), NO_RETURN_CFG)
    pose = np.array([1.05, 1.05, 0.0])
    angles = np.array([0.0, 0.0, 0.0, 0.0, np.pi])
    # on the wall; 0.2 m beyond (within the margin); 1.0 m beyond (through); 1.0 m short (a person);
    # backwards 0.8 m: no wall on that ray (the map's edge is not one)
    ranges = np.array([1.95, 2.15, 2.95, 0.95, 0.8])
    scan = PreparedScan.from_arrays(ranges, angles, 5.0, 0.2)
    assert field.see_through_share(pose, scan, 0.3) == pytest.approx(1 / 5)
    assert field.see_through_share(pose, scan, 0.1) == pytest.approx(2 / 5)  # 0.2 m beyond now counts
    # a no-return beam facing the wall saw through it; one facing the open end did not
    free = PreparedScan.from_arrays(
        np.array([1.95, np.nan, np.nan]), np.array([0.0, 0.0, np.pi]), 5.0, 0.2, no_return=np.array([False, True, True])
    )
    assert free.n_judged == 3 and field.see_through_share(pose, free, 0.3) == pytest.approx(1 / 3)
    # the unknown column is not an obstacle
    assert field.see_through_share(np.array([1.05, 3.05, 0.0]), scan, 0.3) == 0.0
    # a wall 0.05 m ahead, nearer than range_min: a no-return beam is what the sensor gives there, a
    # return from 3 m passed the wall
    near = np.array([2.95, 1.05, 0.0])
    assert (
        field.see_through_share(near, PreparedScan.from_arrays(np.array([3.0]), np.array([0.0]), 5.0, 0.2), 0.3) == 1.0
    )
    blind = PreparedScan.from_arrays(np.array([np.nan]), np.array([0.0]), 5.0, 0.2, no_return=np.array([True]))
    assert field.see_through_share(near, blind, 0.3) == 0.0
    # a wall within the margin of range_max is where a beam may end unseen
    short_reach = PreparedScan.from_arrays(np.array([np.nan]), np.array([0.0]), 2.0, 0.2, no_return=np.array([True]))
    assert field.see_through_share(pose, short_reach, 0.3) == 0.0  # 1.95 m is past range_max - margin
    assert field.see_through_share(pose, PreparedScan.from_arrays(np.zeros(0), np.zeros(0), 5.0), 0.3) == 0.0


def test_see_through_rays_start_at_the_sensor_mount():
    field = LikelihoodField(open_hall_map(), NO_RETURN_CFG)
    # a sensor 0.5 m ahead of the base: the wall is 1.45 m ahead of it
    scan = PreparedScan.from_arrays(np.array([1.45, 1.95]), np.array([0.0, 0.0]), 5.0, 0.2, mount=(0.5, 0.0, 0.0))
    assert field.see_through_share(np.array([1.05, 1.05, 0.0]), scan, 0.3) == pytest.approx(1 / 2)
