"""No failed or interrupted run replaces an earlier recording (MCAP, particles); outputs that are inputs are refused.

Faults are injected where they happen for real: an exception or a KeyboardInterrupt inside the ``with`` block of
the recorder, and in the ``localize`` command an observer that raises Ctrl-C in the middle of the run."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")

from tests.viz.steps import record as step  # noqa: E402
from tests.viz.steps import small_map  # noqa: E402
from vlmgloc.cli import main  # noqa: E402
from vlmgloc.viz.foxglove_live import FoxglovePublisher  # noqa: E402
from vlmgloc.viz.observers import run_observers  # noqa: E402
from vlmgloc.viz.particle_run import ParticleRecorder, load_particle_run  # noqa: E402


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def estimates_in(path: Path, topic: str = "/estimate") -> int:
    with path.open("rb") as handle:
        return sum(c.topic == topic for _, c, _ in mcap_reader.make_reader(handle).iter_messages())


def earlier_recording(path: Path, steps: int = 8) -> str:
    with FoxglovePublisher(small_map(), port=None, record=path) as publisher:
        for i in range(steps):
            publisher.on_step(step(i, 1.0 + i))
    return digest(path)


@pytest.mark.parametrize("fault", [RuntimeError("the bag ended in a corrupt chunk"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_run_keeps_the_earlier_mcap_and_its_own_steps_beside_it(tmp_path, fault, caplog):
    prev = tmp_path / "prev.mcap"
    before = earlier_recording(prev)
    caplog.set_level(logging.WARNING)
    with pytest.raises(type(fault)):
        with FoxglovePublisher(small_map(), port=None, record=prev) as publisher:
            for i in range(3):
                publisher.on_step(step(i, 1.0 + i))
            raise fault
    assert digest(prev) == before and estimates_in(prev) == 8
    kept = tmp_path / "prev.interrupted.mcap"
    assert estimates_in(kept) == 3  # finished, so it reads back
    assert not list(tmp_path.glob("*.partial"))
    assert "prev.interrupted.mcap" in caplog.text and "earlier prev.mcap is unchanged" in caplog.text


def test_a_run_that_fails_before_its_first_step_leaves_the_earlier_file_and_nothing_else(tmp_path):
    prev = tmp_path / "prev.mcap"
    before = earlier_recording(prev)
    with pytest.raises(RuntimeError):
        with run_observers(small_map(), record=prev, save_particles=tmp_path / "p.npz"):
            raise RuntimeError("topic missing")
    assert digest(prev) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prev.mcap"]


def test_a_second_interrupted_run_does_not_replace_the_first_interrupted_one(tmp_path):
    prev = tmp_path / "prev.mcap"
    earlier_recording(prev)
    for steps in (2, 4):
        with pytest.raises(KeyboardInterrupt):
            with run_observers(small_map(), record=prev) as view:
                for i in range(steps):
                    view.on_step(step(i, 1.0 + i))
                raise KeyboardInterrupt
    assert estimates_in(tmp_path / "prev.interrupted.mcap") == 2
    assert estimates_in(tmp_path / "prev.interrupted-2.mcap") == 4
    assert estimates_in(prev) == 8


def test_a_finished_run_replaces_the_earlier_recording(tmp_path):
    prev = tmp_path / "prev.mcap"
    earlier_recording(prev)
    with run_observers(small_map(), record=prev) as view:
        for i in range(5):
            view.on_step(step(i, 1.0 + i))
    assert estimates_in(prev) == 5 and not list(tmp_path.glob("*interrupted*"))


def test_an_interrupted_particle_recording_keeps_the_earlier_npz(tmp_path):
    path = tmp_path / "run.npz"
    first = ParticleRecorder(path)
    for i in range(6):
        first.on_step(step(i, float(i)))
    first.close()
    before = digest(path)
    with pytest.raises(KeyboardInterrupt):
        with run_observers(small_map(), save_particles=path) as view:
            for i in range(2):
                view.on_step(step(i, float(i)))
            raise KeyboardInterrupt
    assert digest(path) == before and len(load_particle_run(path)) == 6
    assert len(load_particle_run(tmp_path / "run.interrupted.npz")) == 2


def test_ctrl_c_in_localize_keeps_the_earlier_recording(viz_lab, tmp_path, monkeypatch):
    prev = tmp_path / "prev.mcap"
    before = earlier_recording(prev)
    (tmp_path / "est.tum").write_text("# an earlier estimate\n1.0 0 0 0 0 0 0 1\n")
    real = FoxglovePublisher.on_step

    def interrupted_at_step_20(self, record):
        if self.steps == 20:
            raise KeyboardInterrupt
        real(self, record)

    monkeypatch.setattr(FoxglovePublisher, "on_step", interrupted_at_step_20)
    args = ["localize", str(viz_lab), "--sequence", "test_00", "--out", str(tmp_path / "est.tum"), "--no-progress"]
    assert main([*args, "--record", str(prev)]) == 130
    assert digest(prev) == before
    assert (tmp_path / "est.tum").read_text().startswith("# an earlier estimate")  # the estimate too
    # every step the run finished is in it (a particle cloud per step; a searching step may publish no pose)
    assert estimates_in(tmp_path / "prev.interrupted.mcap", "/particles") == 20


def test_localize_bag_refuses_recording_into_its_input_bag_or_dataset_before_any_work(viz_lab, tmp_path, capsys):
    bag = tmp_path / "input_bag"
    bag.mkdir()
    (bag / "input_bag.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 40)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    before = {p.name: digest(p) for p in bag.iterdir()}
    base = ["localize-bag", str(bag), "--dataset", str(viz_lab), "--vlm", "none"]
    cases = {
        "the bag's own mcap": (
            [*base, "--out", str(tmp_path / "o1"), "--record", str(bag / "input_bag.mcap")],
            "input_bag",
        ),
        "inside the bag": ([*base, "--out", str(tmp_path / "o2"), "--record", str(bag / "view.mcap")], "input_bag"),
        "the bag file given": (
            [
                "localize-bag",
                str(bag / "input_bag.mcap"),
                "--dataset",
                str(viz_lab),
                "--out",
                str(tmp_path / "o3"),
                "--record",
                str(bag / "input_bag.mcap"),
            ],
            "this run reads or writes",
        ),
        "inside the output bag": (
            [*base, "--out", str(tmp_path / "o4"), "--record", str(tmp_path / "o4" / "v.mcap")],
            "o4",
        ),
        "the dataset's sequences": (
            [*base, "--out", str(tmp_path / "o5"), "--record", str(viz_lab / "sequences" / "v.mcap")],
            "dataset's own files",
        ),
        "--out inside the dataset's sequences": (
            [*base, "--out", str(viz_lab / "sequences" / "run9")],
            "dataset's own files",
        ),
        "--out under a file": ([*base, "--out", str(bag / "metadata.yaml" / "run9")], "which is a file"),
    }
    for name, (args, message) in cases.items():
        assert main(args) == 1, name
        err = " ".join(capsys.readouterr().err.split())
        assert message in err and "Traceback" not in err, (name, err)
    assert {p.name: digest(p) for p in bag.iterdir()} == before
    assert not (viz_lab / "sequences" / "run9").exists() and not list(tmp_path.glob("o*"))


def test_interrupted_recordings_read_back_as_arrays(tmp_path):
    """The kept particle file is a complete npz (every array), not a truncated one."""
    path = tmp_path / "run.npz"
    with pytest.raises(RuntimeError):
        with run_observers(small_map(), save_particles=path) as view:
            view.on_step(step(0, 0.0))
            raise RuntimeError("late failure")
    run = load_particle_run(tmp_path / "run.interrupted.npz")
    assert np.allclose(run.t, [0.0]) and not path.exists()
