"""Scheduling and resume of evaluation runs (counting task calls), without any localization."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.errors import MissingDependencyError
from vlmgloc.eval.runner import RunSpec, RunStore, config_hash, execute_runs


def counting_task(context: dict, spec: RunSpec) -> dict:
    """Record each call as a file (works across processes) and return a small record."""
    calls = Path(context["calls"])
    calls.mkdir(parents=True, exist_ok=True)
    (calls / f"{spec.run_id}.{os.getpid()}.{len(list(calls.iterdir()))}").write_text("x")
    if spec.seed in context.get("interrupt_on_seeds", ()):
        raise KeyboardInterrupt
    if spec.seed in context.get("fail_on_seeds", ()):
        raise ValueError(f"bad seed {spec.seed}")
    return {"value": spec.seed * 10, "pid": os.getpid()}


def specs(n_seeds: int) -> list[RunSpec]:
    h = config_hash({"a": 1})
    return [RunSpec(method, "baseline", "seq0", seed, h) for method in ("amcl", "vlmgloc") for seed in range(n_seeds)]


def n_calls(path: Path) -> int:
    return len(list(path.iterdir())) if path.is_dir() else 0


def test_config_hash_is_stable_and_sensitive() -> None:
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": [1, 2], "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})


def test_interrupted_run_resumes_without_recomputing(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "out")
    ctx = {"calls": str(tmp_path / "calls"), "interrupt_on_seeds": (2,)}
    plan = specs(4)
    with pytest.raises(KeyboardInterrupt):
        execute_runs(plan, counting_task, ctx, store, workers=1, progress=False)
    finished = [s for s in plan if store.is_done(s)]
    assert [s.seed for s in finished] == [0, 1]  # sorted plan: amcl seeds 0, 1 finished, then seed 2 was killed
    assert n_calls(tmp_path / "calls") == 3
    ctx2 = {"calls": str(tmp_path / "calls2")}
    assert execute_runs(plan, counting_task, ctx2, store, workers=1, progress=False) == []
    assert n_calls(tmp_path / "calls2") == len(plan) - 2
    assert all(store.is_done(s) for s in plan)
    record = store.load(plan[0])
    assert record["value"] == 0 and record["run_id"] == plan[0].run_id and record["seed"] == 0


def test_process_pool_saves_every_run_and_rerun_is_free(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "out")
    plan = specs(3)
    failures = execute_runs(plan, counting_task, {"calls": str(tmp_path / "c1")}, store, workers=2, progress=False)
    assert failures == []
    assert n_calls(tmp_path / "c1") == len(plan)
    records = [store.load(s) for s in plan]
    assert sorted(r["value"] for r in records) == sorted(10 * s.seed for s in plan)
    assert all(r["pid"] != os.getpid() for r in records)  # they really ran in worker processes
    assert execute_runs(plan, counting_task, {"calls": str(tmp_path / "c2")}, store, workers=2, progress=False) == []
    assert n_calls(tmp_path / "c2") == 0


def test_a_changed_config_hash_is_a_new_run(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "out")
    plan = specs(1)
    execute_runs(plan, counting_task, {"calls": str(tmp_path / "c")}, store, workers=1, progress=False)
    changed = [RunSpec(s.method, s.variant, s.sequence, s.seed, config_hash({"a": 2})) for s in plan]
    assert store.pending(changed) == changed


def test_failing_run_is_reported_and_retried(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "out")
    plan = specs(2)
    failures = execute_runs(
        plan, counting_task, {"calls": str(tmp_path / "c"), "fail_on_seeds": (1,)}, store, workers=1, progress=False
    )
    assert sorted(f.spec.method for f in failures) == ["amcl", "vlmgloc"]
    assert all("bad seed 1" in f.message for f in failures)
    assert store.pending(plan) == [f.spec for f in sorted(failures, key=lambda f: f.spec)]


def test_corrupt_record_names_the_file(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "out")
    spec = specs(1)[0]
    store.path(spec).parent.mkdir(parents=True)
    store.path(spec).write_text("{not json")
    with pytest.raises(Exception, match=spec.run_id):
        store.load(spec)


def test_ray_missing_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MissingDependencyError, match=r"vlmgloc\[scale\]"):
        execute_runs(
            specs(1), counting_task, {"calls": str(tmp_path / "c")}, RunStore(tmp_path), executor="ray", progress=False
        )


def test_records_are_strict_json(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    spec = specs(1)[0]
    store.save(spec, {"x": [1.0, None]})
    assert json.loads(store.path(spec).read_text())["x"] == [1.0, None]
    store.save(spec, {"x": float("nan"), "y": np.float64(np.inf)})  # a NaN metric never loses the run
    text = store.path(spec).read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text)["x"] is None and json.loads(text)["y"] is None


def test_ray_executor_runs_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    store = RunStore(tmp_path / "out")
    plan = specs(2)
    failures = execute_runs(
        plan, counting_task, {"calls": str(tmp_path / "c")}, store, executor="ray", workers=2, progress=False
    )
    assert failures == [] and all(store.is_done(s) for s in plan)
    assert n_calls(tmp_path / "c") == len(plan)
    assert (
        execute_runs(plan, counting_task, {"calls": str(tmp_path / "c2")}, store, executor="ray", progress=False) == []
    )
    assert n_calls(tmp_path / "c2") == 0
