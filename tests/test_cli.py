"""The CLI shell: version, help, error lines, validate."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.fixtures.datasets import make_dataset
from vlmgloc import __version__
from vlmgloc.cli import COMMAND_MODULES, main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vlmgloc.cli", *args], capture_output=True, text=True, timeout=120)


def test_version_and_help_list_every_command():
    out = run_cli("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"vlmgloc {__version__}"
    help_text = run_cli("--help").stdout
    for module in COMMAND_MODULES:
        command = module.rsplit(".", 1)[1].replace("_", "-")
        assert command in help_text, f"{command} missing from --help"


def test_core_import_does_not_pull_torch():
    code = "import sys, vlmgloc, vlmgloc.maps, vlmgloc.data, vlmgloc.config, vlmgloc.cli; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_validate_ok_and_errors(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    assert main(["validate", str(tmp_path / "ds")]) == 0
    assert "dataset is valid" in capsys.readouterr().out
    frames = tmp_path / "ds/sequences/test_00/frames.jsonl"
    frames.write_text(frames.read_text() + "{broken\n")
    assert main(["validate", str(tmp_path / "ds")]) == 1
    err = capsys.readouterr().err
    assert "frames.jsonl:4" in err and "malformed JSON" in err


def test_user_error_is_one_red_line_not_a_traceback(tmp_path):
    out = run_cli("validate", str(tmp_path / "missing"))
    assert out.returncode == 1
    assert "Traceback" not in out.stderr
    assert "dataset folder not found" in out.stderr and str(tmp_path / "missing") in out.stderr


def test_usage_errors_and_bracketed_messages_print_cleanly(tmp_path, capsys):
    assert main(["no-such-command"]) == 2
    assert "No such command" in capsys.readouterr().err
    bad = tmp_path / "map.yaml"
    bad.write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n")
    (tmp_path / "dataset.yaml").write_text(
        "name: x\ndomain: lab\ncamera: {hfov_deg: 60, width: 64, height: 48}\nsequences: {mapping: [], test: []}\n"
    )
    out = run_cli("validate", str(tmp_path))
    assert out.returncode == 1 and "[x, y, yaw]" in out.stderr and "Traceback" not in out.stderr


# ------------------------------------------------------------------ bad input: one clean line each (issue 15)
def _png_claiming(width: int, height: int) -> bytes:
    """A tiny 16-bit PNG whose header claims ``width`` x ``height`` (a decompression bomb's signature)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 1000))
        + chunk(b"IEND", b"")
    )


def _set_yaml(root, path: str, key: str, value) -> None:
    import yaml

    data = yaml.safe_load((root / path).read_text())
    data[key] = value
    (root / path).write_text(yaml.safe_dump(data))


def _first_frame(root, change) -> None:
    import json

    path = root / "sequences/test_00/frames.jsonl"
    lines = path.read_text().splitlines()
    lines[0] = change(json.loads(lines[0]))
    path.write_text("\n".join(lines) + "\n")


def _deep(data: dict) -> str:
    import json

    return json.dumps(data)[:-1] + ', "deep": ' + "[" * 1200 + "]" * 1200 + "}"


def _bomb_map(root) -> None:
    (root / "map.pgm").write_bytes(b"P5\n20000 20000\n255\n" + b"\x00" * 100)


BAD_DATASETS = [
    # (case, break the dataset, what the one error line must say)
    ("frame nested 1200 deep", lambda r: _first_frame(r, _deep), "frames.jsonl:1: nested more than 64"),
    (
        "non-UTF-8 dataset.yaml",
        lambda r: (r / "dataset.yaml").write_bytes((r / "dataset.yaml").read_bytes() + b"\nnote: caf\xe9\n"),
        "not UTF-8 text (byte 0xe9",
    ),
    ("resolution 1e300", lambda r: _set_yaml(r, "map.yaml", "resolution", 1e300), "'resolution' 1e+300"),
    ("resolution 1e-300", lambda r: _set_yaml(r, "map.yaml", "resolution", 1e-300), "'resolution' 1e-300"),
    ("origin 1e308", lambda r: _set_yaml(r, "map.yaml", "origin", [1e308, 0.0, 0.0]), "'origin'"),
    ("format_version 99", lambda r: _set_yaml(r, "dataset.yaml", "format_version", 99), "format_version 99"),
    ('"t": true', lambda r: _first_frame(r, lambda d: __import__("json").dumps(d | {"t": True})), "frames.jsonl:1: t"),
    (
        '"t": "1.0"',
        lambda r: _first_frame(r, lambda d: __import__("json").dumps(d | {"t": "1.0"})),
        "frames.jsonl:1: t",
    ),
    (
        "400-digit t",
        lambda r: _first_frame(r, lambda d: __import__("json").dumps(d).replace('"t": 0.0', '"t": ' + "9" * 400)),
        "frames.jsonl:1: t",
    ),
    (
        "odom 1e308",
        lambda r: _first_frame(r, lambda d: __import__("json").dumps(d | {"odom": [1e308, 0, 0]})),
        "frames.jsonl:1: odom",
    ),
    ("20000^2 map PGM", _bomb_map, "pixels accepted (maps.io.MAX_MAP_PIXELS)"),
]


@pytest.mark.parametrize("case,breaker,expected", BAD_DATASETS, ids=[c[0] for c in BAD_DATASETS])
def test_each_bad_dataset_is_one_clean_line(tmp_path, capsys, case, breaker, expected):
    make_dataset(tmp_path / "ds")
    breaker(tmp_path / "ds")
    assert main(["validate", str(tmp_path / "ds")]) == 1  # an exception escaping main fails the test
    captured = capsys.readouterr()
    assert expected in captured.out + captured.err, captured.out + captured.err


def test_unknown_keys_are_kept_and_reported_once(tmp_path, caplog):
    make_dataset(tmp_path / "ds")
    _set_yaml(tmp_path / "ds", "dataset.yaml", "mapp", "typo.yaml")
    for _ in range(2):
        _first_frame(tmp_path / "ds", lambda d: __import__("json").dumps(d | {"odometry_source": "wheel"}))
    assert main(["validate", str(tmp_path / "ds")]) == 0
    assert "unknown key(s) mapp" in caplog.text
    assert caplog.text.count("unknown frame key(s) odometry_source") == 1


BAD_OUTPUTS = [
    (
        "localize --seed -1",
        ["localize", "{ds}", "--sequence", "test_00", "--method", "amcl", "--seed", "-1", "--out", "{tmp}/e.tum"],
        2,
        "'--seed'",
    ),
    (
        "localize --out DIR",
        ["localize", "{ds}", "--sequence", "test_00", "--method", "amcl", "--out", "{tmp}"],
        1,
        "is a folder",
    ),
    (
        "localize --out frames.jsonl",
        [
            "localize",
            "{ds}",
            "--sequence",
            "test_00",
            "--method",
            "amcl",
            "--out",
            "{ds}/sequences/test_00/frames.jsonl",
        ],
        1,
        "would overwrite the dataset",
    ),
    (
        "localize --out dataset.yaml",
        ["localize", "{ds}", "--sequence", "test_00", "--method", "amcl", "--out", "{ds}/dataset.yaml"],
        1,
        "would overwrite the dataset",
    ),
    ("build-map --out FILE", ["build-map", "{ds}", "--encoder", "hashing", "--out", "{tmp}/file.txt"], 1, "is a file"),
    (
        "build-map --out sequences",
        ["build-map", "{ds}", "--encoder", "hashing", "--out", "{ds}/sequences/x"],
        1,
        "would overwrite the dataset",
    ),
    ("annotate --seed -1", ["annotate", "{ds}", "--backend", "replay", "--seed", "-1"], 2, "'--seed'"),
]


@pytest.mark.parametrize("case,args,code,expected", BAD_OUTPUTS, ids=[c[0] for c in BAD_OUTPUTS])
def test_each_bad_output_option_is_one_clean_line(tmp_path, capsys, case, args, code, expected):
    make_dataset(tmp_path / "ds")
    (tmp_path / "file.txt").write_text("mine\n")
    before = (tmp_path / "ds/sequences/test_00/frames.jsonl").read_bytes()
    argv = [a.format(ds=tmp_path / "ds", tmp=tmp_path) for a in args]
    assert main(argv) == code
    captured = capsys.readouterr()
    assert expected in captured.out + captured.err and "Traceback" not in captured.err
    assert (tmp_path / "ds/sequences/test_00/frames.jsonl").read_bytes() == before
    assert (tmp_path / "file.txt").read_text() == "mine\n"


def test_bad_images_and_answers_are_clean_errors_or_drops(tmp_path):
    """The library-level cases: image bombs, 400-digit numbers, control characters."""
    from vlmgloc.data.depth import load_depth_image
    from vlmgloc.errors import DatasetError
    from vlmgloc.perception.parsing import annotation_from_dict, parse_vlm_text

    bomb = tmp_path / "depth.png"
    bomb.write_bytes(_png_claiming(20000, 20000))
    assert bomb.stat().st_size < 2000
    with pytest.raises(DatasetError, match="pixels accepted"):
        load_depth_image(bomb)
    huge = "9" * 400
    result = parse_vlm_text(f'[{{"label": "door", "perm": "S", "conf": {huge}}}]', "lab")
    assert result.kept == 0 and "confidence" in result.problems[0] and len(result.problems[0]) < 200
    assert annotation_from_dict({"objects": [{"label": "door", "perm": "S", "conf": 10**400}]}, "lab").objects == ()
    assert (
        annotation_from_dict(
            {"objects": [{"label": "door", "perm": "S", "conf": 0.5, "box": [10**400, 0, 1, 1]}]}, "lab"
        ).objects
        == ()
    )
    text = parse_vlm_text('[{"label": "\\u001b[31mred\\u001b[0m door\\u0007\\u202e", "perm": "S", "conf": 1}]', "lab")
    assert text.annotation.objects[0].label == "red door"
