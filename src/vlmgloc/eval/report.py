"""From finished run records to the public ``results.json``, ``report.md`` and terminal tables.

A run record (one JSON per run, written by the runner) holds ``method``, ``variant``, ``sequence``,
``seed``, ``metrics`` (:class:`~vlmgloc.eval.metrics.TrajectoryMetrics` as a dict), ``sweep``
(:func:`~vlmgloc.eval.metrics.threshold_sweep`), ``timing`` (``steps``, ``step_s``) and ``trust``
(:class:`~vlmgloc.eval.metrics.TrustMetrics` as a dict, or absent/null when the run recorded no
states: its trust columns then read n/a). This module
only aggregates and formats; it never runs anything. The schema is documented in ``docs/evaluation.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from vlmgloc.errors import VlmGlocError
from vlmgloc.eval.ablations import ABLATIONS, BASELINE, PAPER_METHOD, PAPER_VARIANTS, row_runs
from vlmgloc.eval.metrics import (
    SWEEP_THRESHOLDS_M,
    KidnapMetrics,
    TrajectoryMetrics,
    TrustMetrics,
    aggregate,
    aggregate_kidnap,
    aggregate_sweep,
    aggregate_trust,
)
from vlmgloc.jsonio import atomic_write_text, dumps_json

__all__ = [
    "METHOD_LABELS",
    "SCHEMA_VERSION",
    "select_runs",
    "summarize_methods",
    "runtime_summary",
    "build_results",
    "check_results",
    "write_results",
    "load_results",
    "render_report",
    "method_table",
    "kidnap_table",
    "operating_point_table",
    "summarize_kidnap",
    "format_pct",
    "format_pct1",
    "format_pair",
    "trust_table",
]

SCHEMA_VERSION = 1
METHOD_LABELS = {
    "vlmgloc": "VLM-GLoc",
    PAPER_METHOD: "VLM-GLoc (paper)",
    "amcl": "AMCL",
    "amcl-paper": "AMCL (paper)",
    "fcs": "FCS-MCL",
    "fcs-paper": "FCS-MCL (paper)",
}
_METHOD_KEYS = ("global_success", "g_error", "w_ate", "tracking_success", "t_ate", "runs")


def _label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def select_runs(records: Iterable[dict[str, Any]], variant: str, method: str | None = None) -> list[dict[str, Any]]:
    """One row's runs: a paper row of the baseline (``amcl-paper``) means its method's runs of its paper
    variant (``vlmgloc.eval.ablations.PAPER_VARIANTS``)."""
    if variant == BASELINE and method in PAPER_VARIANTS:
        variant, method = row_runs(method)
    return [r for r in records if r["variant"] == variant and (method is None or r["method"] == method)]


def summarize_methods(records: Sequence[dict[str, Any]], variant: str, methods: Sequence[str]) -> dict[str, Any]:
    """``{method: summary}`` over one variant's runs (the ``methods`` block of results.json)."""
    out: dict[str, Any] = {}
    for method in methods:
        runs = select_runs(records, variant, method)
        summary = aggregate([TrajectoryMetrics.from_dict(r["metrics"]) for r in runs])
        trust = [TrustMetrics.from_dict(r["trust"]) for r in runs if r.get("trust")]
        if trust:
            summary.trust = aggregate_trust(trust)
        out[method] = summary.to_dict()
    return out


def summarize_kidnap(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """``{method: kidnap summary}`` over the baseline runs of sequences with a kidnap event ({} if none)."""
    out: dict[str, Any] = {}
    for method in methods:
        runs = [KidnapMetrics.from_dict(r["kidnap"]) for r in select_runs(records, BASELINE, method) if r.get("kidnap")]
        if runs:
            out[method] = aggregate_kidnap(runs).to_dict()
    return out


def _sensitivity(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    return {m: aggregate_sweep([r["sweep"] for r in select_runs(records, BASELINE, m)]) for m in methods}


def runtime_summary(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """Cached particle-filter rate per method: all timed steps of its baseline runs over their total time."""
    by_method: dict[str, float | None] = {}
    step_ms: dict[str, float | None] = {}
    for method in methods:
        runs = select_runs(records, BASELINE, method)
        steps = sum(int(r.get("timing", {}).get("steps", 0)) for r in runs)
        seconds = sum(float(r.get("timing", {}).get("step_s", 0.0)) for r in runs)
        ok = steps > 0 and seconds > 0
        by_method[method] = steps / seconds if ok else None
        step_ms[method] = 1000.0 * seconds / steps if ok else None
    headline = by_method.get("vlmgloc")
    if headline is None:
        headline = next((v for v in by_method.values() if v is not None), None)
    return {"pf_hz": headline, "pf_hz_by_method": by_method, "step_ms_by_method": step_ms}


def build_results(
    dataset: dict[str, Any],
    config: dict[str, Any],
    protocol: dict[str, Any],
    records: Sequence[dict[str, Any]],
    methods: Sequence[str],
    ablations: Sequence[str] = (),
    skipped_ablations: dict[str, str] | None = None,
    aliases: dict[str, str] | None = None,
    runtime_extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble the public results document from the finished run records."""
    aliases = aliases or {}
    method_block = summarize_methods(records, BASELINE, methods)
    ablation_block: dict[str, Any] = {}
    variant_summary = {BASELINE: summarize_methods(records, BASELINE, ["vlmgloc"])["vlmgloc"]}
    for name in ablations:
        source = aliases.get(name, name)
        variant_summary[name] = summarize_methods(records, source, ["vlmgloc"])["vlmgloc"]
    for name in ablations:
        ablation = ABLATIONS[name]
        summary = variant_summary[name]
        entry: dict[str, Any] = {
            "label": ablation.label,
            "domain": ablation.domain,
            "method": "vlmgloc",
            "reference": ablation.reference,
            "same_as": aliases.get(name),
            "global_success": summary["global_success"],
            "reference_global_success": None,
            "relative_change": None,
            "paper_relative_change": ablation.paper_relative_change,
            "summary": summary,
        }
        if ablation.reference is not None and ablation.reference in variant_summary:
            ref = variant_summary[ablation.reference]["global_success"]
            entry["reference_global_success"] = ref
            if ref is not None and summary["global_success"] is not None and ref > 0:
                entry["relative_change"] = (summary["global_success"] - ref) / ref
        ablation_block[name] = entry
    for name, reason in (skipped_ablations or {}).items():
        ablation_block[name] = {"label": ABLATIONS[name].label, "skipped": reason}
    runtime = runtime_summary(records, methods)
    runtime.update(runtime_extra or {})
    return {
        "schema_version": SCHEMA_VERSION,
        "dataset": dataset,
        "config": config,
        "protocol": protocol,
        "methods": method_block,
        "sensitivity": _sensitivity(records, methods),
        "ablations": ablation_block,
        "kidnap": summarize_kidnap(records, methods),
        "runtime": runtime,
    }


def _is_pair(value: Any) -> bool:
    return value is None or (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
    )


def _is_rate(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and 0.0 <= value <= 1.0)


_TRUST_RATES = (
    "held_share",
    "held_share_pooled",
    "false_confident_share",
    "false_confident_share_pooled",
    "ellipse_coverage",
    "ellipse_coverage_pooled",
)


def _trust_problems(where: str, trust: Any) -> list[str]:
    """Problems with a method's ``trust`` block (absent or null is fine: the runs recorded no states)."""
    if trust is None:
        return []
    if not isinstance(trust, dict):
        return [f"{where} must be an object or null"]
    problems = [
        f"{where}.{key} must be a number in 0..1 or null" for key in _TRUST_RATES if not _is_rate(trust.get(key))
    ]
    for key in ("runs", "false_confident_frames"):
        value = trust.get(key)
        if value is not None and (not isinstance(value, int) or value < 0):
            problems.append(f"{where}.{key} must be a non-negative integer")
    wait = trust.get("claim_wait_s")
    if wait is not None and (isinstance(wait, bool) or not isinstance(wait, (int, float)) or not wait >= 0.0):
        problems.append(f"{where}.claim_wait_s must be a non-negative number of seconds or null")
    return problems


def check_results(data: Any) -> list[str]:
    """Problems with a results document against the public schema (empty list: it conforms)."""
    problems: list[str] = []
    if not isinstance(data, dict):
        return ["results must be a JSON object"]
    for key in ("dataset", "config", "methods", "sensitivity", "ablations", "runtime"):
        if not isinstance(data.get(key), dict):
            problems.append(f"'{key}' must be an object")
    for name, summary in (data.get("methods") or {}).items():
        if not isinstance(summary, dict):
            problems.append(f"methods.{name} must be an object")
            continue
        for key in _METHOD_KEYS:
            if key not in summary:
                problems.append(f"methods.{name}.{key} is missing")
        for key in ("global_success", "tracking_success", "coverage"):
            if not _is_rate(summary.get(key)):
                problems.append(f"methods.{name}.{key} must be a number in 0..1 or null")
        for key in ("g_error", "w_ate", "t_ate"):
            if not _is_pair(summary.get(key)):
                problems.append(f"methods.{name}.{key} must be [t_m, r_rad] or null")
        if not isinstance(summary.get("runs"), int) or summary["runs"] < 0:
            problems.append(f"methods.{name}.runs must be a non-negative integer")
        if summary.get("runs") == 0 and summary.get("global_success") is not None:
            problems.append(f"methods.{name}: no runs but a success rate")
        if summary.get("global_success") == 0 and summary.get("g_error") is not None:
            problems.append(f"methods.{name}: g_error must be null when no run succeeded")
        problems += _trust_problems(f"methods.{name}.trust", summary.get("trust"))
    for name, summary in (data.get("kidnap") or {}).items():
        for key in ("recovered", "tracked_after", "localized_before", "coverage_after"):
            if not isinstance(summary, dict) or not _is_rate(summary.get(key)):
                problems.append(f"kidnap.{name}.{key} must be a number in 0..1 or null")
    runtime = data.get("runtime") or {}
    pf_hz = runtime.get("pf_hz")
    if "pf_hz" not in runtime or not (pf_hz is None or (isinstance(pf_hz, (int, float)) and pf_hz > 0)):
        problems.append("runtime.pf_hz must be a positive number or null")
    return problems


def write_results(path: str | Path, results: dict[str, Any]) -> Path:
    """Write results.json after checking it against the schema (strict JSON: a NaN or inf becomes null)."""
    problems = check_results(results)
    if problems:
        raise VlmGlocError("results do not match the schema: " + "; ".join(problems), path=path)
    return atomic_write_text(Path(path), dumps_json(results, indent=2))


def load_results(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise VlmGlocError(f"cannot read results ({error})", path=path) from None
    problems = check_results(data)
    if problems:
        raise VlmGlocError("not a vlmgloc results file: " + "; ".join(problems), path=path)
    return data


def format_pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.0f}%"


def format_pair(pair: Sequence[float] | None) -> str:
    return "n/a" if pair is None else f"{pair[0]:.2f} / {pair[1]:.2f}"


def format_pct1(value: float | None) -> str:
    """A share as a percentage with one decimal (the trust targets are 1 % and 97 %)."""
    return "n/a" if value is None else f"{100.0 * value:.1f}%"


def _format_seconds(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def _signed_seconds(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.1f}"


def _trust(summary: dict[str, Any]) -> dict[str, Any]:
    """A method's trust block, ``{}`` when its runs recorded no states or the file predates it."""
    trust = summary.get("trust")
    return trust if isinstance(trust, dict) else {}


def _signed_pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:+.1f}%"


def method_table(results: dict[str, Any], paper: bool | None = None) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the paper's Table 1/2 layout, with the trust columns before ``Runs`` (``paper``:
    only the paper rows, or only the others)."""
    header = [
        "Method",
        "Global %",
        "G-error (t/r)",
        "W-ATE (t/r)",
        "Coverage %",
        "Tracking %",
        "T-ATE (t/r)",
        "Held %",
        "False-conf %",
        "Ellipse 95 %",
        "Confident - right (s)",
        "Runs",
    ]
    rows = []
    for method, s in results["methods"].items():
        if paper is not None and (method in PAPER_VARIANTS) != paper:
            continue
        trust = _trust(s)
        rows.append(
            [
                _label(method),
                format_pct(s["global_success"]),
                format_pair(s["g_error"]),
                format_pair(s["w_ate"]),
                format_pct(s.get("coverage")),
                format_pct(s["tracking_success"]),
                format_pair(s["t_ate"]),
                format_pct1(trust.get("held_share")),
                format_pct1(trust.get("false_confident_share")),
                format_pct1(trust.get("ellipse_coverage")),
                _signed_seconds(trust.get("confident_minus_right_s")),
                str(s["runs"]),
            ]
        )
    return header, rows


def trust_table(results: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the trust details: per-run means and pooled frame shares (no rows without states)."""
    header = [
        "Method",
        "Held % (runs / frames)",
        "False-conf % (runs / frames)",
        "False-conf frames",
        "Ellipse 95 % (runs / frames)",
        "Time to right (s)",
        "Time to confident (s)",
        "Claim wait on a right pose (s)",
        "Runs measured",
    ]
    rows = []
    for method, s in results["methods"].items():
        trust = _trust(s)
        if not trust:
            continue
        rows.append(
            [
                _label(method),
                f"{format_pct1(trust.get('held_share'))} / {format_pct1(trust.get('held_share_pooled'))}",
                f"{format_pct1(trust.get('false_confident_share'))} / "
                f"{format_pct1(trust.get('false_confident_share_pooled'))}",
                str(trust.get("false_confident_frames", "n/a")),
                f"{format_pct1(trust.get('ellipse_coverage'))} / {format_pct1(trust.get('ellipse_coverage_pooled'))}",
                _format_seconds(trust.get("time_to_right_s")),
                _format_seconds(trust.get("time_to_confident_s")),
                _format_seconds(trust.get("claim_wait_s")),
                str(trust.get("runs", "n/a")),
            ]
        )
    return header, rows


def operating_point_table(results: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """VLM-GLoc at the paper's and at the recommended operating point, side by side (no rows without both)."""
    methods, kidnap = results["methods"], results.get("kidnap") or {}
    if PAPER_METHOD not in methods or "vlmgloc" not in methods:
        return [], []
    header = [
        "Operating point",
        "Global %",
        "Tracking %",
        "T-ATE (t/r)",
        "Coverage %",
        "Kidnap recovered %",
        "Median time to recover (s)",
    ]
    rows = []
    for method, name in ((PAPER_METHOD, f"paper ({_label(PAPER_METHOD)})"), ("vlmgloc", "recommended (VLM-GLoc)")):
        s, k = methods[method], kidnap.get(method, {})
        rows.append(
            [
                name,
                format_pct(s["global_success"]),
                format_pct(s["tracking_success"]),
                format_pair(s["t_ate"]),
                format_pct(s.get("coverage")),
                format_pct(k.get("recovered")),
                _format_seconds(k.get("median_time_to_recover_s")),
            ]
        )
    return header, rows


def kidnap_table(results: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the kidnapped-robot table (empty rows when no sequence had a kidnap)."""
    header = [
        "Method",
        "Localized before %",
        "Recovered %",
        "Median time to recover (s)",
        "Tracked after %",
        "Coverage after %",
        "Runs",
    ]
    rows = []
    for method, s in (results.get("kidnap") or {}).items():
        rows.append(
            [
                _label(method),
                format_pct(s["localized_before"]),
                format_pct(s["recovered"]),
                _format_seconds(s.get("median_time_to_recover_s")),
                format_pct(s["tracked_after"]),
                format_pct(s["coverage_after"]),
                str(s["runs"]),
            ]
        )
    return header, rows


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _sweep_cell(cells: dict[str, Any], key: str) -> str:
    values = [cells.get(f"{t:g}", {}).get(key) for t in SWEEP_THRESHOLDS_M]
    return " / ".join("n/a" if v is None else f"{100.0 * v:.0f}" for v in values)


def _ablation_rows(results: dict[str, Any]) -> list[list[str]]:
    rows = []
    for name, entry in results["ablations"].items():
        if "skipped" in entry:
            rows.append([entry["label"], "skipped", "", "", entry["skipped"], ""])
            continue
        if entry["reference"] is None:
            continue
        same = f" (same config as {entry['same_as']})" if entry.get("same_as") else ""
        rows.append(
            [
                f"{entry['label']} [`{name}`]{same}",
                format_pct(entry["global_success"]),
                entry["reference"],
                format_pct(entry["reference_global_success"]),
                _signed_pct(entry["relative_change"]),
                _signed_pct(entry["paper_relative_change"]),
            ]
        )
    return rows


def render_report(results: dict[str, Any], plots: dict[str, str] | None = None) -> str:
    """``report.md``: the paper's tables for this dataset, runtime, and the plots (relative paths)."""
    dataset = results["dataset"]
    protocol = results.get("protocol", {})
    domain = dataset.get("domain", "?")
    number = {"lab": "1", "grocery": "2"}.get(domain, "1/2")
    lines = [
        f"# Evaluation: {dataset.get('name', '?')} ({domain})",
        "",
        f"{protocol.get('trajectories', '?')} test trajectories x {len(protocol.get('seeds', [])) or '?'} seeds per "
        f"method. Convergence: translation < {protocol.get('translation_threshold_m', 0.7)} m and |heading| < "
        f"pi/4 in the map frame, no alignment; success needs it within the first "
        f"{100 * protocol.get('cutoff_fraction', 0.95):.0f}% of the trajectory (by {protocol.get('cutoff_by', 'time')}). "
        "Errors are translation (m) / rotation (rad), means over the successful runs; n/a where none succeeded.",
    ]
    source = dataset.get("source")
    if isinstance(source, dict) and source:
        lines += ["", "Data source: " + ", ".join(f"{k} {v}" for k, v in source.items()) + "."]
    elif source:
        lines += ["", f"Data source: {source}."]
    lines += ["", f"## Table {number}: {domain} evaluation"]
    header, paper_rows = method_table(results, paper=True)
    header, rows = method_table(results, paper=False)
    if paper_rows and rows:  # one block per operating point: each method against its own kind
        lines += [
            "",
            "Recommended settings (`lab` / `grocery` presets, docs/localization.md):",
            "",
            _markdown_table(header, rows),
            "",
            "The paper's settings (VLM-GLoc: Appendix A; AMCL: nav2_amcl's defaults; FCS-MCL: Section 5):",
            "",
            _markdown_table(header, paper_rows),
        ]
    else:
        lines += ["", _markdown_table(header, rows or paper_rows)]

    extra_rows = []
    for method, s in results["methods"].items():
        ttc = s.get("time_to_converge_s")
        extra_rows.append(
            [_label(method), "n/a" if ttc is None else f"{ttc:.1f}", format_pct(s.get("ate_tracking_success"))]
        )
    lines += [
        "",
        "Coverage: share of frames with an estimate from the first convergence on (the frames W-ATE "
        "is computed over). Time to converge (s, successful runs) and the lenient tracking rate of Section 6 "
        "(globally successful with W-ATE translation below the threshold):",
        "",
        _markdown_table(["Method", "Time to converge (s)", "ATE-threshold tracking %"], extra_rows),
    ]

    header, rows = trust_table(results)
    lines += [
        "",
        "## Trust: what the localizer claims",
        "",
        "Right: within the convergence thresholds (no pose is not right); confident: the run's states "
        "file says `converged` (without one: the filter's own converged flag). Held: right frames among "
        "those from the first right frame on. False-conf: confident but not right, among the frames from "
        "the first confident or first right frame on. "
        "Ellipse 95 %: confident frames whose x-y error lies inside their own 95 % covariance ellipse "
        "(no or singular covariance: not covered). Confident - right: time of the first confident frame "
        "minus time of the first right one (negative: confident before right). Means over the runs where "
        "each is defined / the same share over all runs' frames together; n/a where no run measured it.",
    ]
    lines += ["", _markdown_table(header, rows) if rows else "No run has trust metrics (its record predates them)."]

    header, rows = kidnap_table(results)
    if rows:
        lines += [
            "",
            "## Kidnapped robot",
            "",
            "Each test sequence has a kidnap event (the robot carried away unseen by odometry). Recovered: "
            "converged again within the first 80% of the time left after the kidnap; tracked after: the final "
            "converged stretch starts after the kidnap, within its 95% cutoff.",
            "",
            _markdown_table(header, rows),
        ]

    header, rows = operating_point_table(results)
    if rows:
        lines += [
            "",
            "## Operating points: the paper's settings vs the recommended ones (VLM-GLoc)",
            "",
            "Same runs as above; `paper-*` reproduces the paper's Appendix A, the recommended preset keeps "
            "range weighting after convergence and recovers from wrong modes (docs/localization.md).",
            "",
            _markdown_table(header, rows),
        ]

    ablation_rows = _ablation_rows(results)
    if ablation_rows:
        lines += [
            "",
            "## Table 4: ablations (VLM-GLoc global localization success)",
            "",
            _markdown_table(
                ["Condition", "Global %", "Reference", "Reference %", "Relative change", "Paper"], ablation_rows
            ),
        ]

    sweep_rows = []
    for method, cells in results["sensitivity"].items():
        if not cells:
            continue
        sweep_rows.append(
            [
                _label(method),
                _sweep_cell(cells["translation_only"], "global"),
                _sweep_cell(cells["translation_only"], "tracking"),
                _sweep_cell(cells["joint"], "global"),
                _sweep_cell(cells["joint"], "tracking"),
            ]
        )
    if sweep_rows:
        thresholds = " / ".join(f"{t:g} m" for t in SWEEP_THRESHOLDS_M)
        lines += [
            "",
            f"## Appendix E: threshold sensitivity ({thresholds}; heading pi/4 in joint)",
            "",
            _markdown_table(
                [
                    "Method",
                    "Translation-only global %",
                    "Translation-only tracking %",
                    "Joint global %",
                    "Joint tracking %",
                ],
                sweep_rows,
            ),
        ]

    runtime = results["runtime"]
    runtime_rows = []
    for method, hz in runtime.get("pf_hz_by_method", {}).items():
        ms = runtime.get("step_ms_by_method", {}).get(method)
        runtime_rows.append(
            [_label(method), "n/a" if hz is None else f"{hz:.1f}", "n/a" if ms is None else f"{ms:.2f}"]
        )
    if runtime_rows:
        lines += [
            "",
            "## Runtime (Appendix B: cached particle filter, live VLM excluded)",
            "",
            _markdown_table(["Method", "Cached PF Hz", "Step (ms)"], runtime_rows),
        ]
        notes = []
        if runtime.get("workers"):
            notes.append(f"{runtime['workers']} parallel worker(s)")
        if runtime.get("wall_s") is not None:
            notes.append(f"evaluation wall time {runtime['wall_s']:.0f} s")
        if notes:
            lines += ["", "Measured per step inside the runs (one core per worker); " + ", ".join(notes) + "."]

    if plots:
        lines += ["", "## Plots", ""]
        for title, rel in plots.items():
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    return "\n".join(lines).rstrip() + "\n"
