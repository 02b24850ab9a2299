"""results.json assembly against the public schema, and the report's tables."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.eval.synthetic import records, trust_run
from vlmgloc.config import preset
from vlmgloc.errors import ConfigError, VlmGlocError
from vlmgloc.eval.ablations import BASELINE, resolve_ablations
from vlmgloc.eval.metrics import trust_metrics
from vlmgloc.eval.report import (
    build_results,
    check_results,
    load_results,
    method_table,
    render_report,
    trust_table,
    write_results,
)

METHODS = ["vlmgloc", "amcl", "fcs"]


def results(**kwargs) -> dict:
    return build_results(
        dataset={"name": "toy", "domain": "lab"},
        config=preset("lab").to_dict(),
        protocol={"seeds": [0, 1, 2, 3], "trajectories": 1},
        records=records(),
        methods=METHODS,
        ablations=["no-perm-tags"],
        skipped_ablations={"frozen-minilm": "needs an adapter"},
        runtime_extra={"workers": 2, "wall_s": 3.0},
        **kwargs,
    )


def test_results_follow_the_public_schema(tmp_path) -> None:
    data = results()
    assert check_results(data) == []
    vlm, amcl, fcs = (data["methods"][m] for m in METHODS)
    assert vlm["global_success"] == 1.0 and vlm["runs"] == 4 and vlm["g_error"] == pytest.approx([0.2, 0.0])
    assert amcl["global_success"] == 0.0 and amcl["g_error"] is None and amcl["w_ate"] is None and amcl["t_ate"] is None
    assert fcs["global_success"] == 0.5 and fcs["t_ate"] == pytest.approx([0.4, 0.0])
    assert data["sensitivity"]["fcs"]["joint"]["0.7"]["global"] == 0.5
    assert data["runtime"]["pf_hz"] == pytest.approx(1000.0)
    ablation = data["ablations"]["no-perm-tags"]
    assert ablation["global_success"] == 0.75 and ablation["reference_global_success"] == 1.0
    assert ablation["relative_change"] == pytest.approx(-0.25)
    assert data["ablations"]["frozen-minilm"]["skipped"] == "needs an adapter"
    assert "MiniLM" in data["ablations"]["frozen-minilm"]["label"]
    path = write_results(tmp_path / "results.json", data)
    assert load_results(path) == json.loads(path.read_text())


def test_schema_check_catches_bad_documents(tmp_path) -> None:
    data = results()
    data["methods"]["amcl"]["g_error"] = [0.1]
    data["methods"]["vlmgloc"]["global_success"] = 1.5
    del data["methods"]["fcs"]["runs"]
    problems = check_results(data)
    assert any("amcl.g_error" in p for p in problems)
    assert any("vlmgloc.global_success" in p for p in problems)
    assert any("fcs.runs" in p for p in problems)
    with pytest.raises(VlmGlocError, match="schema"):
        write_results(tmp_path / "r.json", data)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(VlmGlocError, match="bad.json"):
        load_results(tmp_path / "bad.json")


def test_report_has_the_paper_tables() -> None:
    text = render_report(results(), plots={"Trajectories": "plots/trajectories.png"})
    assert "## Table 1: lab evaluation" in text
    assert "| VLM-GLoc | 100% | 0.20 / 0.00 |" in text
    assert "| AMCL | 0% | n/a | n/a | n/a | 0% | n/a | n/a | n/a | n/a | n/a | 4 |" in text  # no states: no trust
    assert "Table 4" in text and "-25.0%" in text and "-8.0%" in text
    assert "Appendix E" in text and "| FCS-MCL | 50 / 50 / 50 |" in text
    assert "Cached PF Hz" in text and "1000.0" in text
    assert "![Trajectories](plots/trajectories.png)" in text


def test_ablation_plan_pairs_aliases_and_skips() -> None:
    base = preset("lab")
    plan = resolve_ablations(["recovery-on", "frozen-minilm", "retained-blurry"], base, "lab")
    assert set(plan.configs) == {BASELINE, "recovery-on", "recovery-off"}
    assert plan.configs["recovery-on"].recovery.enabled and not plan.configs["recovery-off"].recovery.enabled
    assert plan.canonical("recovery-on") == BASELINE  # the recommended preset recovers: same runs
    assert plan.canonical("recovery-off") == "recovery-off"
    assert "adapter" in plan.skipped["frozen-minilm"] and "adapter" in plan.skipped["lora"]
    assert "grocery" in plan.skipped["retained-blurry"]
    with_adapter = resolve_ablations(["lora"], base, "lab", adapter="/tmp/adapter")
    assert with_adapter.configs["lora"].encoder.adapter == "/tmp/adapter"
    assert with_adapter.canonical("frozen-minilm") == BASELINE
    with pytest.raises(ConfigError, match="unknown ablation"):
        resolve_ablations(["nope"], base, "lab")


def test_result_neutral_settings_do_not_change_keys() -> None:
    from vlmgloc.eval.ablations import map_side_settings, result_settings

    base = preset("lab")
    faster = preset("lab", encoder={"batch_size": 7, "embedding_cache": "off"}, finetune={"epochs": 1})
    assert result_settings(base) == result_settings(faster)
    assert map_side_settings(base) == map_side_settings(faster)
    assert map_side_settings(base) != map_side_settings(preset("lab", perception={"drop_blurry": False}))
    assert map_side_settings(base) == map_side_settings(preset("lab", recovery={"enabled": True}))


def test_paper_row_and_kidnap_table() -> None:
    from tests.eval.synthetic import record
    from vlmgloc.eval.metrics import KidnapMetrics

    runs = records()
    for seed in range(4):
        runs.append(record("vlmgloc", "paper", seed, 50 if seed < 2 else None))
    recovered = KidnapMetrics(60.0, True, True, 12.0, True, 0.9).to_dict()
    lost = KidnapMetrics(60.0, True, False, None, False, 0.4).to_dict()
    for run in runs:
        if run["variant"] == "baseline" and run["method"] in ("vlmgloc", "amcl"):
            run["kidnap"] = recovered if run["method"] == "vlmgloc" or run["seed"] % 2 else lost
    data = build_results(
        dataset={"name": "toy", "domain": "lab"},
        config=preset("lab").to_dict(),
        protocol={"seeds": [0, 1, 2, 3], "trajectories": 1},
        records=runs,
        methods=["vlmgloc", "vlmgloc-paper", "amcl", "fcs"],
    )
    assert check_results(data) == []
    assert data["methods"]["vlmgloc-paper"]["global_success"] == 0.5  # the paper variant's VLM-GLoc runs
    assert data["methods"]["vlmgloc"]["coverage"] == 1.0
    assert (
        data["kidnap"]["vlmgloc"]["recovered"] == 1.0 and data["kidnap"]["vlmgloc"]["median_time_to_recover_s"] == 12.0
    )
    assert 0.0 < data["kidnap"]["amcl"]["recovered"] < 1.0 and "fcs" not in data["kidnap"]
    report = render_report(data)
    assert "| VLM-GLoc (paper) | 50% |" in report
    assert "## Kidnapped robot" in report and "| VLM-GLoc | 100% | 100% | 12.0 | 100% | 90% | 4 |" in report
    assert "| paper (VLM-GLoc (paper)) | 50% |" in report and "| recommended (VLM-GLoc) | 100% |" in report
    data["kidnap"]["amcl"]["recovered"] = 1.5
    assert any("kidnap.amcl.recovered" in p for p in check_results(data))


def _with_trust(runs: list[dict]) -> list[dict]:
    """VLM-GLoc's baseline runs recorded states: seeds 0, 1 the hand-made run of ``trust_run``, seeds 2, 3
    a run never right and always confident (4 frames 5 m off, unit covariance)."""
    t, est, gt, converged, cov = trust_run()
    good = trust_metrics(t, est, gt, converged, cov).to_dict()
    gt4 = np.zeros((4, 3))
    bad = trust_metrics(
        np.arange(4.0), gt4 + [5.0, 0.0, 0.0], gt4, np.ones(4, dtype=bool), np.tile(np.eye(3), (4, 1, 1))
    ).to_dict()
    for run in runs:
        if run["method"] == "vlmgloc" and run["variant"] == "baseline":
            run["trust"] = good if run["seed"] < 2 else bad
        elif run["method"] == "fcs":
            run["trust"] = None  # written by a run that had no states
    return runs


def test_trust_columns_in_results_report_and_tables() -> None:
    data = build_results(
        dataset={"name": "toy", "domain": "lab"},
        config=preset("lab").to_dict(),
        protocol={"seeds": [0, 1, 2, 3], "trajectories": 1},
        records=_with_trust(records()),
        methods=METHODS,
    )
    assert check_results(data) == []
    trust = data["methods"]["vlmgloc"]["trust"]
    # per run: held 5/7 (good runs only), false-conf 1/3 and 1, ellipse 3/7 and 0; pooled over 2 + 2 runs
    assert trust["runs"] == 4 and trust["held_share"] == pytest.approx(5 / 7)
    assert trust["false_confident_share"] == pytest.approx(2 / 3)
    assert trust["false_confident_share_pooled"] == pytest.approx((2 * 3 + 2 * 4) / (2 * 9 + 2 * 4))
    assert trust["false_confident_frames"] == 14
    assert trust["ellipse_coverage_pooled"] == pytest.approx(6 / 22)
    assert trust["confident_minus_right_s"] == -2.0
    assert data["methods"]["amcl"]["trust"] is None and data["methods"]["fcs"]["trust"] is None
    text = render_report(data)
    header, rows = method_table(data)
    assert header[7:11] == ["Held %", "False-conf %", "Ellipse 95 %", "Confident - right (s)"]
    assert rows[0][7:11] == ["71.4%", "66.7%", "21.4%", "-2.0"] and rows[1][7:11] == ["n/a"] * 4
    # no run's first claim is right, so the claim waited on no right pose ("n/a")
    assert "| VLM-GLoc | 71.4% / 71.4% | 66.7% / 53.8% | 14 | 21.4% / 27.3% | 3.0 | 0.5 | n/a | 4 |" in text
    waited = json.loads(json.dumps(data))
    waited["methods"]["vlmgloc"]["trust"]["claim_wait_s"] = 2.0
    assert trust_table(waited)[1][0][-2:] == ["2.0", "4"]
    assert "| AMCL | 71.4%" not in text  # no trust row for runs without states
    bad = json.loads(json.dumps(data))
    bad["methods"]["vlmgloc"]["trust"]["held_share"] = 1.2
    bad["methods"]["amcl"]["trust"] = {"runs": -1}
    bad["methods"]["fcs"]["trust"] = {"claim_wait_s": -1.0}
    problems = check_results(bad)
    assert any("vlmgloc.trust.held_share" in p for p in problems) and any("amcl.trust.runs" in p for p in problems)
    assert any("fcs.trust.claim_wait_s" in p for p in problems)


def test_results_without_trust_still_load_and_render(tmp_path) -> None:
    data = results()
    for summary in data["methods"].values():
        del summary["trust"]  # a results.json written before the trust metrics existed
    path = write_results(tmp_path / "old.json", data)
    old = load_results(path)
    header, rows = method_table(old)
    assert all(row[7:11] == ["n/a"] * 4 for row in rows)
    text = render_report(old)
    assert "## Trust" in text and "No run has trust metrics" in text
