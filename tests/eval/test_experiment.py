"""A tiny simulated lab evaluated end to end: maps, caches, runs, results.json, report, plots, resume, CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from vlmgloc.config import load_config
from vlmgloc.data.states import STATES, read_states
from vlmgloc.eval import experiment
from vlmgloc.eval.experiment import EvaluationRequest, EvaluationResult, evaluate
from vlmgloc.eval.report import check_results


def request_for(dataset: Path, out: Path) -> EvaluationRequest:
    config = load_config(
        "lab", overrides={"encoder": {"model": "hashing"}, "particles": {"max_particles": 300, "min_particles": 100}}
    )
    return EvaluationRequest(
        dataset=dataset,
        out_dir=out,
        runs=2,
        ablations=["recovery-on", "retained-blurry"],
        config=config,
        workers=1,
        progress=False,
        tune_fcs=False,
    )


@pytest.fixture(scope="module")
def evaluated(tiny_lab_two_runs: Path, tmp_path_factory: pytest.TempPathFactory) -> EvaluationResult:
    return evaluate(request_for(tiny_lab_two_runs, tmp_path_factory.mktemp("eval")))


def test_evaluate_writes_everything(evaluated: EvaluationResult) -> None:
    out = evaluated.results_path.parent
    data = json.loads(evaluated.results_path.read_text())
    assert check_results(data) == [] and data == evaluated.results
    # the recommended block, then the paper block (each method at the paper's operating point)
    assert list(data["methods"]) == ["vlmgloc", "amcl", "fcs", "vlmgloc-paper", "amcl-paper", "fcs-paper"]
    assert all(m["runs"] == 4 for m in data["methods"].values())
    assert all(m["coverage"] is None or 0.0 <= m["coverage"] <= 1.0 for m in data["methods"].values())
    assert all(m["trust"]["runs"] == 4 for m in data["methods"].values())  # every run measured its claims
    paper_config = yaml.safe_load((out / "maps" / "baseline" / "meta.json").read_text())  # json is yaml
    assert paper_config["visibility"]["fov_source"] == "dataset camera"
    assert data["kidnap"] == {}  # no kidnap events in this dataset
    assert data["ablations"]["recovery-on"]["same_as"] == "baseline"  # the recommended preset recovers
    assert data["ablations"]["recovery-off"]["summary"]["runs"] == 4
    assert "grocery" in data["ablations"]["retained-blurry"]["skipped"]
    assert data["runtime"]["pf_hz"] > 0
    for method in ("vlmgloc", "amcl", "fcs"):
        for seq in ("test_00", "test_01"):
            for seed in (0, 1):
                assert (out / "estimates" / method / f"{seq}_seed{seed}.tum").is_file()
    assert (out / "estimates" / "ablations" / "recovery-off" / "vlmgloc" / "test_00_seed0.tum").is_file()
    run_files = sorted((out / "runs").glob("*.json"))
    for record in (json.loads(p.read_text()) for p in run_files):  # each run's states beside its estimate
        states = read_states(out / record["states"])
        assert record["states"] == str(Path(record["estimate"]).with_suffix(".states.jsonl"))
        assert len(states) == record["timing"]["steps"] and all(s.state in STATES for s in states)
        assert 0 < record["timing"]["updates"] <= record["timing"]["steps"]
    assert (out / "config.yaml").is_file() and (out / "maps" / "baseline" / "meta.json").is_file()
    assert len(list((out / "cache").glob("observations-*.npz"))) == 2  # recovery does not change observations
    assert len(list((out / "runs").glob("*.json"))) == 3 * 2 * 2 + 3 * 2 * 2 + 2 * 2  # + paper rows + recovery-off
    assert (out / "estimates" / "ablations" / "paper" / "vlmgloc" / "test_00_seed0.tum").is_file()
    assert (out / "estimates" / "ablations" / "paper-amcl" / "amcl" / "test_00_seed0.tum").is_file()
    assert (out / "estimates" / "ablations" / "paper-fcs" / "fcs" / "test_00_seed0.tum").is_file()
    for name in ("success_vs_time.png", "trajectories.png", "proposals.png"):
        assert (out / "plots" / name).stat().st_size > 1000
    report = (out / "report.md").read_text()
    assert "## Table 1: lab evaluation" in report and "plots/proposals.png" in report
    assert "| VLM-GLoc (paper) |" in report and "Coverage %" in report and "Held %" in report
    recommended, paper = report.split("The paper's settings")[0], report.split("The paper's settings")[1]
    assert "| AMCL |" in recommended and "| AMCL (paper) |" not in recommended
    assert "| AMCL (paper) |" in paper.split("##")[0] and "| FCS-MCL (paper) |" in paper.split("##")[0]


def test_paper_rows_run_their_own_settings(evaluated: EvaluationResult) -> None:
    """amcl-paper ran nav2_amcl's defaults, amcl the run's settings; their estimates differ."""
    out = evaluated.results_path.parent
    records = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    variants = {(r["method"], r["variant"]) for r in records}
    assert {("amcl", "paper-amcl"), ("fcs", "paper-fcs"), ("vlmgloc", "paper")} <= variants
    stock = (out / "estimates" / "ablations" / "paper-amcl" / "amcl" / "test_00_seed0.tum").read_text()
    assert stock != (out / "estimates" / "amcl" / "test_00_seed0.tum").read_text()


def test_rerun_resumes_without_recomputing(evaluated: EvaluationResult, tiny_lab_two_runs: Path, monkeypatch) -> None:
    calls = []
    monkeypatch.setattr(experiment, "run_task", lambda context, spec: calls.append(spec) or {})
    again = evaluate(request_for(tiny_lab_two_runs, evaluated.results_path.parent))
    assert calls == [] and again.results["methods"] == evaluated.results["methods"]


def test_same_seed_same_numbers(evaluated: EvaluationResult, tiny_lab_two_runs: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    shutil.copytree(evaluated.results_path.parent / "maps", out / "maps")
    shutil.copytree(evaluated.results_path.parent / "cache", out / "cache")
    request = request_for(tiny_lab_two_runs, out)
    request.methods, request.ablations, request.runs, request.trajectories = ["vlmgloc"], [], 1, 1
    evaluate(request)
    name = "estimates/vlmgloc/test_00_seed0.tum"
    assert (out / name).read_text() == (evaluated.results_path.parent / name).read_text()


def test_cli_evaluate(evaluated: EvaluationResult, tiny_lab_two_runs: Path, tmp_path: Path) -> None:
    from vlmgloc.cli import main

    config = tmp_path / "small.yaml"
    config.write_text("encoder: {model: hashing}\nparticles: {max_particles: 200, min_particles: 100}\n")
    out = tmp_path / "cli"
    shutil.copytree(evaluated.results_path.parent / "maps", out / "maps")  # same map settings: reused by key
    code = main(
        [
            "evaluate",
            str(tiny_lab_two_runs),
            "--out",
            str(out),
            "--methods",
            "amcl,vlmgloc",
            "--runs",
            "1",
            "--trajectories",
            "1",
            "--workers",
            "1",
            "--config",
            str(config),
            "--no-plots",
            "--no-tune-fcs",
        ]
    )
    assert code == 0
    data = json.loads((out / "results.json").read_text())
    assert set(data["methods"]) == {"amcl", "vlmgloc", "vlmgloc-paper", "amcl-paper"}
    assert data["methods"]["amcl"]["runs"] == data["methods"]["amcl-paper"]["runs"] == 1
    assert main(["evaluate", str(tiny_lab_two_runs), "--out", str(out), "--methods", "nope"]) == 1


def test_given_semantic_map_is_used_instead_of_building(
    evaluated: EvaluationResult, tiny_lab_two_runs: Path, tmp_path: Path, monkeypatch
) -> None:
    from vlmgloc.cli import main

    given = tmp_path / "prebuilt"
    shutil.copytree(evaluated.results_path.parent / "maps" / "baseline", given)
    from vlmgloc.eval import preparation

    monkeypatch.setattr(preparation, "prepare_map", lambda *args, **kwargs: pytest.fail("the map was rebuilt"))
    request = request_for(tiny_lab_two_runs, tmp_path / "given")
    request.methods, request.ablations, request.runs, request.trajectories = ["vlmgloc"], [], 1, 1
    request.semantic_map = given
    evaluate(request)
    assert not (tmp_path / "given" / "maps").exists()
    name = "estimates/vlmgloc/test_00_seed0.tum"
    assert (tmp_path / "given" / name).read_text() == (evaluated.results_path.parent / name).read_text()
    code = main(
        [
            "evaluate",
            str(tiny_lab_two_runs),
            "--out",
            str(tmp_path / "x"),
            "--methods",
            "vlmgloc",
            "--runs",
            "1",
            "--semantic-map",
            str(tmp_path / "nothing"),
        ]
    )
    assert code == 1
