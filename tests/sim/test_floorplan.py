"""Worlds on a real map (``simulate --floorplan``): objects on free-space faces, a clear connected
waypoint graph, the map's frame kept, deterministic, and a dataset that validates."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.cli import main
from vlmgloc.data import validate_dataset
from vlmgloc.errors import ConfigError, MapError
from vlmgloc.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, load_map
from vlmgloc.sim import World, default_sim_config, simulate
from vlmgloc.sim.floorplan import WALL_KINDS, load_floorplan, make_floorplan_world, resample_map
from vlmgloc.sim.trajectory import adjacency

RES = 0.05
ORIGIN = (-3.0, 1.5, 0.0)
WALL_CLASSES = {k.cls for k in WALL_KINDS if k.depth == 0.0}
SHORT = {"test_duration_s": [10.0, 12.0]}
SPLIT_M = 8.0


def write_map(path: Path, grid: np.ndarray, resolution: float = RES, origin: tuple[float, ...] = ORIGIN) -> Path:
    """A map_server map written by hand: a binary PGM (row 0 at the top) and its YAML."""
    pixels = np.full(grid.shape, 205, dtype=np.uint8)
    pixels[grid == FREE] = 254
    pixels[grid == OCCUPIED] = 0
    image = path.with_suffix(".pgm")
    header = f"P5\n{grid.shape[1]} {grid.shape[0]}\n255\n".encode()
    image.write_bytes(header + np.flipud(pixels).tobytes())
    path.write_text(
        f"image: {image.name}\nmode: trinary\nresolution: {resolution}\norigin: [{origin[0]}, {origin[1]}, {origin[2]}]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return path


def cells(metres: float, resolution: float = RES) -> int:
    return int(round(metres / resolution))


def two_rooms() -> np.ndarray:
    """16 m x 8 m inside 0.15 m walls, split by a wall at x = 8 m with a 1 m door, unknown around."""
    margin, wall = cells(0.5), cells(0.15)
    grid = np.full((cells(8.0) + 2 * margin, cells(16.0) + 2 * margin), UNKNOWN, dtype=np.int8)
    grid[margin:-margin, margin:-margin] = OCCUPIED
    grid[margin + wall : -margin - wall, margin + wall : -margin - wall] = FREE
    mid = margin + cells(SPLIT_M)
    grid[margin:-margin, mid - 1 : mid + 2] = OCCUPIED
    door = margin + cells(3.0)
    grid[door : door + cells(1.0), mid - 1 : mid + 2] = FREE
    return grid


def store() -> np.ndarray:
    """14 m x 10 m with three racks (1.2 m x 6 m, drawn as outlines around unknown, like a real map), the
    last one joined to the east wall by a thin shelf line."""
    margin, wall = cells(0.5), cells(0.15)
    grid = np.full((cells(10.0) + 2 * margin, cells(14.0) + 2 * margin), UNKNOWN, dtype=np.int8)
    grid[margin:-margin, margin:-margin] = OCCUPIED
    grid[margin + wall : -margin - wall, margin + wall : -margin - wall] = FREE
    for x in (3.0, 6.4, 9.8):
        c0, r0 = margin + cells(x), margin + cells(2.0)
        grid[r0 : r0 + cells(6.0), c0 : c0 + cells(1.2)] = OCCUPIED
        grid[r0 + 2 : r0 + cells(6.0) - 2, c0 + 2 : c0 + cells(1.2) - 2] = UNKNOWN
    row = margin + cells(5.0)
    grid[row : row + 2, margin + cells(11.0) : -margin] = OCCUPIED
    return grid


@pytest.fixture(scope="module")
def rooms_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_map(tmp_path_factory.mktemp("fp") / "rooms.yaml", two_rooms())


@pytest.fixture(scope="module")
def store_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_map(tmp_path_factory.mktemp("fp") / "store.yaml", store())


@pytest.fixture(scope="module")
def lab_world(rooms_yaml: Path) -> World:
    return make_floorplan_world(load_floorplan(rooms_yaml), default_sim_config("lab"), np.random.default_rng(4))


@pytest.fixture(scope="module")
def grocery_world(store_yaml: Path) -> World:
    return make_floorplan_world(load_floorplan(store_yaml), default_sim_config("grocery"), np.random.default_rng(4))


def structure_clearance(world: World, xy: np.ndarray) -> np.ndarray:
    """Metres from world points to the nearest structure cell, occupied or unknown (0 inside it)."""
    occ = OccupancyMap(world.structure, world.resolution, world.origin)
    blocking = OccupancyMap(
        np.where(occ.occupied_mask | occ.unknown_mask, OCCUPIED, FREE).astype(np.int8), world.resolution, world.origin
    )
    return blocking.distance_at(xy, outside=0.0) * ~blocking.is_occupied(xy)


def test_the_structure_is_the_map_in_its_own_frame(lab_world: World, rooms_yaml: Path) -> None:
    source = load_map(rooms_yaml)
    assert lab_world.origin == ORIGIN and lab_world.resolution == RES
    assert np.array_equal(lab_world.structure, source.grid)
    published = lab_world.occupancy()
    # the published map is the input map plus the footprints of furniture a lidar sees
    assert np.array_equal(published.grid[source.occupied_mask], source.grid[source.occupied_mask])
    assert (published.grid[source.unknown_mask] == UNKNOWN).all()


def test_wall_items_sit_on_structure_and_face_into_free_space(lab_world: World) -> None:
    items = [o for o in lab_world.objects if o.cls in WALL_CLASSES]
    assert len(items) >= 8
    xy = np.array([o.xy for o in items])
    normal = np.array([[math.cos(o.normal or 0.0), math.sin(o.normal or 0.0)] for o in items])
    assert (structure_clearance(lab_world, xy - 0.05 * normal) <= 0.08).all(), "an item floats off its wall"
    assert (structure_clearance(lab_world, xy + 0.6 * normal) >= 0.3).all(), "an item faces a wall or the outside"
    # the two rooms' walls both carry items
    assert (xy[:, 0] < ORIGIN[0] + 0.5 + SPLIT_M).any() and (xy[:, 0] > ORIGIN[0] + 0.5 + SPLIT_M).any()


def test_standing_furniture_stays_in_free_space(lab_world: World) -> None:
    standing = [o for o in lab_world.objects if o.footprint is not None]
    assert standing
    source = OccupancyMap(lab_world.structure, lab_world.resolution, lab_world.origin)
    published = lab_world.occupancy()
    # every footprint cell was free in the map (nothing drawn into walls or the outside)
    added = published.occupied_mask & ~source.occupied_mask
    assert added.any() and source.free_mask[added].all()


def test_the_waypoint_graph_is_connected_and_its_edges_are_clear(lab_world: World) -> None:
    nodes, edges = lab_world.nodes, lab_world.edges
    assert len(nodes) >= 5 and edges
    nbrs = adjacency(len(nodes), edges)
    seen, stack = {0}, [0]
    while stack:
        for m in nbrs[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    assert len(seen) == len(nodes)
    occ = lab_world.occupancy()
    # sampled waypoints keep 0.5 m; those bridging the doorway keep the edges' 0.3 m
    clearance = occ.distance_at(nodes)
    assert (clearance >= 0.3 - 1e-6).all() and (clearance >= 0.5 - 1e-6).mean() >= 0.6
    for a, b in edges:
        t = np.linspace(0.0, 1.0, 60)[:, None]
        points = nodes[a] + t * (nodes[b] - nodes[a])
        assert (occ.distance_at(points) >= 0.3 - 1e-6).all(), (a, b)
        assert occ.is_free(points).all()
    # both rooms are visited: the route goes through the doorway
    split = ORIGIN[0] + 0.5 + SPLIT_M
    assert (nodes[:, 0] < split).any() and (nodes[:, 0] > split).any()
    assert set(lab_world.look_nodes) <= set(range(len(nodes)))


def test_same_seed_same_world_other_seed_other_world(rooms_yaml: Path, lab_world: World) -> None:
    cfg = default_sim_config("lab")
    structure = load_floorplan(rooms_yaml)
    again = make_floorplan_world(structure, cfg, np.random.default_rng(4))
    other = make_floorplan_world(structure, cfg, np.random.default_rng(5))
    assert json.dumps(again.to_json()) == json.dumps(lab_world.to_json())
    assert json.dumps(other.to_json()) != json.dumps(lab_world.to_json())


def test_products_line_the_racks_and_aisles_differ_in_stock(grocery_world: World) -> None:
    products = [o for o in grocery_world.objects if o.cls == "product"]
    assert len(products) > 100
    xy = np.array([o.xy for o in products])
    normal = np.array([[math.cos(o.normal or 0.0), math.sin(o.normal or 0.0)] for o in products])
    assert (structure_clearance(grocery_world, xy) <= 0.1).all(), "a product stands off its shelf"
    assert (structure_clearance(grocery_world, xy + 0.4 * normal) >= 0.3).all(), "a product faces a wall"
    margin = ORIGIN[0] + 0.5
    by_rack = {}
    for x in (3.0, 6.4, 9.8):
        near = [p for p in products if margin + x - 0.2 <= p.x <= margin + x + 1.4]
        assert len({round(p.normal or 0.0, 2) for p in near}) >= 2, "both sides of a rack are stocked"
        by_rack[x] = {p.attributes["category"] for p in near}
    assert len({frozenset(c) for c in by_rack.values()}) > 1, "every rack carries the same categories"
    assert {"rack_0", "rack_1", "rack_2"} <= set(grocery_world.regions)


def test_resampling_keeps_the_frame_and_thin_walls(tmp_path: Path) -> None:
    grid = np.full((100, 150), FREE, dtype=np.int8)
    grid[:, 70] = OCCUPIED  # a wall one 0.03 m cell thick
    grid[:10, :] = UNKNOWN
    fine = load_floorplan(write_map(tmp_path / "fine.yaml", grid, resolution=0.03))
    coarse = resample_map(fine, 0.05)
    assert coarse.origin == fine.origin
    assert coarse.size_m[0] == pytest.approx(fine.size_m[0], abs=0.05)
    assert coarse.size_m[1] == pytest.approx(fine.size_m[1], abs=0.05)
    wall_x = fine.cell_to_world(np.array([70, 50]))[0]
    column = coarse.world_to_cell(np.array([wall_x, 2.5]))[0]
    assert coarse.occupied_mask[20:, column].all()
    assert coarse.unknown_mask[0, 0] and coarse.free_mask[-1, 0]
    assert load_floorplan(tmp_path / "fine.yaml", resolution_m=0.05).grid.shape == coarse.grid.shape


def test_a_resolution_finer_than_the_map_keeps_it_and_says_so(
    rooms_yaml: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level("WARNING", logger="vlmgloc.sim.floorplan"):
        kept = load_floorplan(rooms_yaml, resolution_m=0.02)
    assert kept.resolution == RES and kept.grid.shape == two_rooms().shape
    assert "coarser than floorplan.resolution_m" in caplog.text


def test_bad_maps_are_clear_errors(tmp_path: Path, rooms_yaml: Path) -> None:
    with pytest.raises(MapError, match="not found"):
        load_floorplan(tmp_path / "missing.yaml")
    no_image = tmp_path / "no_image.yaml"
    no_image.write_text("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="gone.pgm") as error:
        load_floorplan(no_image)
    assert error.value.path == no_image
    rotated = write_map(tmp_path / "rotated.yaml", two_rooms(), origin=(0.0, 0.0, 0.5))
    with pytest.raises(MapError, match="rotated") as error:
        load_floorplan(rotated)
    assert error.value.path == rotated
    closet = np.full((40, 40), OCCUPIED, dtype=np.int8)
    closet[3:-3, 3:-3] = FREE
    small = write_map(tmp_path / "closet.yaml", closet)
    with pytest.raises(ConfigError, match="too small or too fragmented") as error:
        simulate("lab", tmp_path / "out", floorplan=small, progress=False)
    assert error.value.path == small
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="no rack"):
        make_floorplan_world(load_floorplan(rooms_yaml), default_sim_config("grocery"), np.random.default_rng(0))
    code = main(["simulate", "--domain", "lab", "--floorplan", str(small), "--out", str(tmp_path / "cli"), "--quiet"])
    assert code == 1
    args = ["simulate", "--domain", "grocery", "--floorplan", str(rooms_yaml), "--scale", "2", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "scaled")]) == 1
    assert not (tmp_path / "cli").exists() and not (tmp_path / "scaled").exists()


def test_simulate_on_a_floorplan_writes_a_valid_dataset(tmp_path: Path, rooms_yaml: Path) -> None:
    config = tmp_path / "short.yaml"
    config.write_text("test_duration_s: [10.0, 12.0]\n")
    out = tmp_path / "ds"
    args = ["simulate", "--domain", "lab", "--floorplan", str(rooms_yaml), "--out", str(out), "--seed", "7"]
    code = main([*args, "--trajectories", "1", "--months-later", "--config", str(config), "--quiet"])
    assert code == 0
    report = validate_dataset(out)
    assert report.ok, report.problems[:5]
    published = load_map(out / "map.yaml")
    assert published.origin == ORIGIN and published.resolution == RES
    assert published.grid.shape == two_rooms().shape
    info = json.loads((out / "sim" / "config.json").read_text())
    assert info["floorplan"] == str(rooms_yaml) and info["months_later"]
    changes = json.loads((out / "sim" / "world_test.json").read_text())["changes"]
    assert changes["moved"] or changes["removed"] or changes["state_changed"]
    assert main(["validate", str(out)]) == 0


def test_simulate_grocery_on_a_floorplan_same_seed_same_bytes(tmp_path: Path, store_yaml: Path) -> None:
    cfg = default_sim_config("grocery", **SHORT)
    runs = [
        simulate(
            "grocery",
            tmp_path / name,
            seed=2,
            n_trajectories=1,
            change_fraction=0.2,
            config=cfg,
            progress=False,
            floorplan=store_yaml,
        )
        for name in ("a", "b")
    ]
    assert validate_dataset(runs[0].root).ok
    files = sorted(p.relative_to(runs[0].root) for p in runs[0].root.rglob("*") if p.is_file())
    assert Path("sim/world_test.json") in files and Path("map.pgm") in files
    for name in files:
        assert (runs[0].root / name).read_bytes() == (runs[1].root / name).read_bytes(), name
