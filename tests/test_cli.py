"""The CLI shell: version, help, error lines, validate."""

from __future__ import annotations

import subprocess
import sys

from vlmgloc import __version__
from vlmgloc.cli import COMMAND_MODULES, main

from tests.data.test_dataset import make_dataset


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
