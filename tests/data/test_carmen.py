"""CARMEN logs: parsing every field and every kind of bad line, the motion clock,
the full import (map + mapping run + chunks) of a simulated log, the CLI, and the real Radish logs."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.cli import main
from vlmgloc.data import Dataset, validate_dataset
from vlmgloc.data.carmen import (
    carmen_beam_angles,
    choose_chunks,
    import_carmen,
    motion_clock,
    read_carmen_log,
)
from vlmgloc.errors import ImportDataError
from vlmgloc.geometry import angle_diff, se2_relative
from vlmgloc.maps import OccupancyMap
from vlmgloc.maps.gridmap import GridMappingConfig


def flaser(ranges, pose, t, odom=None) -> str:
    odom = pose if odom is None else odom
    values = " ".join(f"{r:g}" for r in ranges)
    p = " ".join(f"{v:.6f}" for v in pose)
    o = " ".join(f"{v:.6f}" for v in odom)
    return f"FLASER {len(ranges)} {values} {p} {o} {t:.6f} pippo {t:.6f}"


def test_beam_angles_follow_carmens_reader():
    assert carmen_beam_angles(180) == pytest.approx((-math.pi / 2, math.pi / 180))
    assert carmen_beam_angles(181) == pytest.approx((-math.pi / 2, math.pi / 180))
    assert carmen_beam_angles(361) == pytest.approx((-math.pi / 2, math.pi / 360))
    assert carmen_beam_angles(360) == pytest.approx((-math.pi / 2, math.pi / 360))
    assert carmen_beam_angles(101) == pytest.approx((-math.pi / 2, math.pi / 100))
    with pytest.raises(ImportDataError):
        carmen_beam_angles(0)


def _messy_log() -> list[str]:
    r = [1.0, 2.0, 50.0, 81.9, 3.5]
    return [
        "# message formats defined: PARAM SYNC ODOM FLASER",
        "PARAM robot_front_laser_max 50 nohost 0",
        "ODOM 0 0 0 0 0 0 0.5 pippo 0.5",
        flaser(r, [1.0, 2.0, 0.5], 10.0),  # line 4: kept
        "ODOM 1 2 0.5 0 0 0 0 pippo 0",  # echo with a zero timestamp
        "NEFF 14.5",
        flaser(r, [1.5, 2.0, 7.0], 11.0),  # line 7: unwrapped angle
        flaser(r, [1.6, 2.0, 0.1], 11.0),  # line 8: duplicate timestamp
        flaser(r, [1.7, 2.0, 0.1], 10.5),  # line 9: backwards timestamp
        "FLASER 5 1.0 2.0 3.0",  # line 10: truncated
        flaser(r, [1.8, 2.0, 0.1], 12.0).replace("3.5", "abc"),  # line 11: not a number
        "RLASER 2 1 1 0 0 0 0 0 0 13 pippo 13",
        "\x00\x01garbage",  # line 13
        flaser(r, [2.0, 2.5, -3.0], 13.0, odom=[9.0, 9.0, 1.0]),  # line 14: kept
    ]


def test_reading_a_messy_log_keeps_and_reports_everything(tmp_path, caplog):
    path = tmp_path / "messy.log"
    path.write_text("\n".join(_messy_log()) + "\n")
    data = read_carmen_log(path, clock="log")
    assert len(data) == 3
    np.testing.assert_array_equal(data.lines, [4, 7, 14])
    np.testing.assert_allclose(data.t, [0.0, 1.0, 3.0])
    assert data.time_offset_s == pytest.approx(10.0)
    np.testing.assert_allclose(data.poses[:, :2], [[1.0, 2.0], [1.5, 2.0], [2.0, 2.5]])
    np.testing.assert_allclose(data.poses[:, 2], [0.5, 7.0 - 2 * math.pi, -3.0], atol=1e-6)
    np.testing.assert_allclose(data.log_odom[2], [9.0, 9.0, 1.0])
    assert data.ranges.shape == (3, 5)
    np.testing.assert_array_equal(np.isnan(data.ranges[0]), [False, False, True, True, False])
    np.testing.assert_allclose(data.ranges[0, [0, 1, 4]], [1.0, 2.0, 3.5])
    assert data.angle_min == pytest.approx(-math.pi / 2) and data.angle_increment == pytest.approx(math.pi / 4)
    assert data.params == {"robot_front_laser_max": "50"}
    rep = data.report
    assert rep.time_dropped == 2 and rep.echo_odom == 1 and rep.rear_laser_ignored == 1
    assert rep.angles_wrapped == 1 and rep.no_returns == 6 and rep.beams == 15
    assert rep.malformed == 3
    assert [p.split(": ")[0] for p in rep.problems] == [f"{path}:10", f"{path}:11", f"{path}:13"]
    assert rep.messages["FLASER"] == 7 and rep.messages["NEFF"] == 1 and rep.messages["ODOM"] == 2
    assert "duplicate or backwards" in caplog.text and "malformed" in caplog.text
    text = "\n".join(rep.lines())
    assert "3 malformed" in text and "2 scan(s)" in text and "clock: log" in text


def test_gzip_logs_read_the_same(tmp_path):
    plain, packed = tmp_path / "a.log", tmp_path / "a.log.gz"
    text = "\n".join(_messy_log()) + "\n"
    plain.write_text(text)
    with gzip.open(packed, "wt") as handle:
        handle.write(text)
    a, b = read_carmen_log(plain, clock="log"), read_carmen_log(packed, clock="log")
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.poses, b.poses)


def test_coarse_timestamps_switch_to_the_motion_clock(tmp_path, caplog):
    poses = [[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [0.6, 0.0, 1.0], [0.6, 0.0, 1.0]]
    path = tmp_path / "coarse.log"
    path.write_text("\n".join(flaser([1.0, 2.0], p, 1.13486e9) for p in poses) + "\n")
    data = read_carmen_log(path)
    assert data.report.clock == "motion" and len(data) == 4
    np.testing.assert_allclose(data.t, [0.0, 2.0, 4.0, 4.1])
    np.testing.assert_allclose(motion_clock(np.array(poses)), data.t)
    with pytest.raises(ImportDataError):
        read_carmen_log(path, clock="bogus")  # type: ignore[arg-type]
    kept = read_carmen_log(path, clock="log")
    assert len(kept) == 1 and kept.report.time_dropped == 3


def test_unreadable_input_names_the_file(tmp_path):
    with pytest.raises(ImportDataError, match="not found"):
        read_carmen_log(tmp_path / "missing.log")
    empty = tmp_path / "empty.log"
    empty.write_text("PARAM a 1 nohost 0\nODOM 0 0 0 0 0 0 1 pippo 1\n")
    with pytest.raises(ImportDataError, match=r"empty.log: no usable FLASER scans .*ODOM 1, PARAM 1"):
        read_carmen_log(empty)
    broken = tmp_path / "broken.log.gz"
    broken.write_bytes(gzip.compress(b"FLASER 1 1.0 0 0 0 0 0 0 1 h 1\n" * 100)[:60])
    with pytest.raises(ImportDataError, match="broken.log.gz"):
        read_carmen_log(broken)


# ------------------------------------------------------------------ the whole import


def _room() -> OccupancyMap:
    grid = np.zeros((100, 160), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    grid[40:60, 70:90] = 100
    return OccupancyMap.from_array(grid, 0.05)


def _simulated_log(path: Path, n: int = 240) -> np.ndarray:
    """A robot circling the pillar of an 8 x 5 m room twice (headings not wrapped), 181 beams, 2 Hz."""
    phase = np.linspace(0.0, 4 * np.pi, n)
    poses = np.column_stack([4.0 + 2.8 * np.cos(phase), 2.5 + 1.7 * np.sin(phase), phase + np.pi / 2])
    room = _room()
    angle_min, step = carmen_beam_angles(181)
    angles = angle_min + step * np.arange(181)
    ranges = room.raycast(poses, angles, max_range=50.0)
    with gzip.open(path, "wt") as handle:
        handle.write("PARAM robot_front_laser_max 50 nohost 0\n")
        for i, (pose, scan) in enumerate(zip(poses, ranges)):
            handle.write(flaser(np.round(scan, 3), pose, 100.0 + 0.5 * i) + "\n")  # headings unwrapped
            handle.write(f"ODOM {pose[0]} {pose[1]} {pose[2]} 0 0 0 0 pippo 0\n")
    return poses


def test_import_writes_a_valid_dataset_with_a_map_and_chunks(tmp_path):
    log_path = tmp_path / "room-corrected.log.gz"
    truth = _simulated_log(log_path)
    summary = import_carmen(
        log_path,
        tmp_path / "ds",
        every=2,
        seed=7,
        n_chunks=4,
        chunk_length_s=30.0,
        mapping=GridMappingConfig(resolution=0.05),
    )
    assert validate_dataset(tmp_path / "ds").ok
    ds = Dataset.open(tmp_path / "ds")
    assert ds.name == "room-corrected" and ds.domain == "lab"
    assert ds.mapping_names == ["mapping"] and ds.test_names == [f"chunk_{i:02d}" for i in range(4)]
    source = ds.info.source
    assert source["format"] == "carmen" and source["clock"] == "log" and source["seed"] == 7
    mapping = ds.sequence("mapping").load()
    assert len(mapping) == 120
    gt = np.array([f.gt for f in mapping])
    np.testing.assert_allclose(gt[:, :2], truth[::2, :2], atol=1e-6)
    np.testing.assert_allclose(angle_diff(gt[:, 2], truth[::2, 2]), 0.0, atol=1e-6)
    assert mapping[0].t == 0.0 and mapping[1].t == pytest.approx(1.0)
    scan = mapping[3].scan
    assert len(scan.ranges) == 181 and scan.angle_min == pytest.approx(-math.pi / 2)
    assert scan.range_max == 50.0
    odom = np.array([f.odom for f in mapping])
    assert np.allclose(odom[0], 0.0)
    drift = np.hypot(*(se2_relative(odom[:-1], odom[1:]) - se2_relative(gt[:-1], gt[1:]))[:, :2].T)
    assert 0.0 < drift.mean() < 0.05
    for name, start, end, count in summary.chunks:
        frames = ds.sequence(name).load()
        assert len(frames) == count and frames[0].t == start and frames[-1].t == end
        assert 29.0 <= end - start <= 30.0
    built = ds.map
    occupied = built.cell_to_world(np.argwhere(built.occupied_mask)[:, ::-1])
    assert np.mean(_room().distance_at(occupied) <= 0.075) > 0.95
    again = import_carmen(log_path, tmp_path / "ds2", every=2, seed=7, n_chunks=4, chunk_length_s=30.0)
    assert again.chunks == summary.chunks
    np.testing.assert_array_equal(again.map.grid, summary.map.grid)


def test_choose_chunks_fixed_length_within_the_log(rng):
    t = np.arange(0.0, 100.0, 0.5)
    chunks = choose_chunks(t, 10, 20.0, rng)
    assert len(chunks) == 10
    for i, j in chunks:
        assert 0 <= i < j <= len(t) and 19.5 <= t[j - 1] - t[i] <= 20.0
    assert choose_chunks(t, 3, 500.0, rng) == [(0, len(t))]


def test_cli_import_carmen(tmp_path, capsys):
    log_path = tmp_path / "room.log.gz"
    _simulated_log(log_path, n=80)
    code = main(
        [
            "import-carmen",
            str(log_path),
            "--out",
            str(tmp_path / "ds"),
            "--chunks",
            "2",
            "--chunk-length-s",
            "10",
            "--resolution",
            "0.1",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "80 scans x 181 beams" in out and "2 test chunks" in out
    assert Dataset.open(tmp_path / "ds").map.resolution == pytest.approx(0.1)
    assert main(["import-carmen", str(tmp_path / "nope.log"), "--out", str(tmp_path / "x")]) == 1
    assert main(["import-carmen", str(log_path), "--out", str(tmp_path / "y"), "--every", "0"]) == 1
    assert "not found" in capsys.readouterr().err


# ------------------------------------------------------------------ the real Radish logs


def test_real_intel_and_csail_logs(carmen_dir):
    intel = read_carmen_log(carmen_dir / "intel-corrected.log.gz")
    assert len(intel) == 906 and intel.ranges.shape[1] == 180 and intel.report.time_dropped == 4
    assert intel.report.clock == "log" and np.all(np.diff(intel.t) > 0)
    assert np.nanmax(intel.ranges) < 50.0 and np.isnan(intel.ranges).mean() == pytest.approx(0.0256, abs=0.002)
    assert np.all(np.abs(intel.poses[:, 2]) <= math.pi)
    np.testing.assert_allclose(intel.log_odom, intel.poses, atol=1e-9)  # corrected logs: both fields equal
    csail = read_carmen_log(carmen_dir / "csail-corrected.log.gz")
    assert len(csail) == 406 and csail.ranges.shape[1] == 361 and csail.report.clock == "motion"
    assert 1000.0 < csail.duration_s < 2000.0
