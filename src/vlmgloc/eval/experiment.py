"""One evaluation of a dataset: maps, observation caches, the runs, results.json, report.md and plots.

The pipeline is: resolve the configuration and the variants (baseline + ablations) -> build or reuse a
semantic map per map-side configuration (``OUT/maps/<variant>``) -> compute the query observations of
each test sequence once per (sequence, encoder, perception settings) (``OUT/cache``) (both in
:mod:`vlmgloc.eval.preparation`) -> run methods x sequences x seeds through :mod:`vlmgloc.eval.runner`
(resumable, parallel; each run is :func:`vlmgloc.pipeline.run`, recorded frames through the live core,
writing the estimate and its ``.states.jsonl``) -> aggregate, write, plot
(:func:`vlmgloc.eval.plots.evaluation_plots`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vlmgloc.categories import SEMANTIC_METHODS, EvaluatedMethod, Method
from vlmgloc.config import Config, load_config, paper_preset_of, save_config, switch_preset
from vlmgloc.data.dataset import Dataset
from vlmgloc.errors import DatasetError, VlmGlocError
from vlmgloc.eval.ablations import (
    BASELINE,
    PAPER_VARIANTS,
    paper_method_config,
    resolve_ablations,
    result_settings,
)
from vlmgloc.eval.metrics import (
    CUTOFF_FRACTION,
    ROTATION_THRESHOLD_RAD,
    TRANSLATION_THRESHOLD_M,
    kidnap_metrics,
    threshold_sweep,
    trajectory_metrics,
)
from vlmgloc.eval.observation_cache import ObservationTable
from vlmgloc.eval.plots import evaluation_plots
from vlmgloc.eval.preparation import (
    Encoders,
    Maps,
    encoder_identity,
    estimate_path,
    file_hash,
    ground_truth,
    map_vocabulary,
    prepare_observations,
    tuned_fcs,
)
from vlmgloc.eval.report import build_results, render_report, write_results
from vlmgloc.eval.runner import Executor, RunSpec, RunStore, config_hash, default_workers, execute_runs
from vlmgloc.eval.trust import trust_of_run

if TYPE_CHECKING:
    from vlmgloc.data import Frame
    from vlmgloc.filter.types import SemanticObservation
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = [
    "METHODS",
    "SEMANTIC_METHODS",
    "EvaluationRequest",
    "EvaluationResult",
    "evaluate",
    "run_task",
    "estimate_path",
]

log = logging.getLogger(__name__)

METHODS: tuple[Method, ...] = tuple(Method)


@dataclass
class EvaluationRequest:
    """What to evaluate and where to write it.

    Attributes:
        dataset: dataset folder.
        out_dir: output folder (rerunning into it resumes).
        methods: localizers to compare (``vlmgloc``, ``amcl``, ``fcs``; a paper row such as
            ``amcl-paper`` runs that method at the paper's operating point only).
        runs: seeds per trajectory (seeds ``first_seed .. first_seed + runs - 1``).
        trajectories: use the first N test sequences (None: all).
        ablations: ablation names (see :data:`vlmgloc.eval.ablations.ABLATIONS`).
        adapter: LoRA adapter folder for the ``lora`` / ``frozen-minilm`` pair.
        config: the resolved baseline configuration (None: the recommended preset of the dataset's domain).
        paper: also run every method at the paper's operating point (``paper-<domain>`` on the same user
            settings; AMCL as nav2_amcl ships it, FCS-MCL as the paper describes it:
            :func:`vlmgloc.eval.ablations.paper_method_config`), reported as the rows ``vlmgloc-paper``,
            ``amcl-paper``, ``fcs-paper``; ``paper_adapter`` is VLM-GLoc's LoRA adapter there (the paper
            fine-tunes the lab encoder; None: the baseline's encoder).
        workers, executor: parallelism (None: one worker per core; ``local`` or ``ray``).
        tune_fcs: choose FCS-MCL's likelihood parameters on the mapping sequences first (cached).
        plots: draw the figures; progress: show progress bars.
        semantic_map: a saved semantic map folder the baseline uses instead of building one (checked
            against the dataset's occupancy map); ablations that change the map still build theirs.
    """

    dataset: Path
    out_dir: Path
    methods: Sequence[str] = METHODS
    runs: int = 5
    trajectories: int | None = None
    ablations: Sequence[str] = ()
    adapter: str | None = None
    config: Config | None = None
    paper: bool = True
    paper_adapter: str | None = None
    workers: int | None = None
    executor: Executor = "local"
    first_seed: int = 0
    tune_fcs: bool = True
    plots: bool = True
    progress: bool = True
    semantic_map: Path | None = None


@dataclass
class EvaluationResult:
    results: dict[str, Any]
    results_path: Path
    report_path: Path
    plots: dict[str, Path] = field(default_factory=dict)
    failures: int = 0


@dataclass(frozen=True)
class _VariantContext:
    config: dict[str, Any]
    map_folder: str | None
    observations: dict[str, str]


@dataclass(frozen=True)
class _Context:
    """What every worker loads once: the dataset, the variants' configs, maps and observation caches."""

    key: str
    dataset_root: str
    out_dir: str
    variants: dict[str, _VariantContext]


# ----------------------------------------------------------------------------------------- worker side
class _WorkerState:
    """Per-process memo: each worker reads the dataset, maps and observations once, not per run."""

    def __init__(self, context: _Context):
        self.context = context
        self.dataset = Dataset.open(context.dataset_root)
        self.occupancy_map = self.dataset.map
        self._frames: dict[str, list[Frame]] = {}
        self._maps: dict[str, SemanticMap] = {}
        self._observations: dict[str, list[SemanticObservation | None]] = {}

    def frames(self, sequence: str) -> list[Frame]:
        if sequence not in self._frames:
            self._frames[sequence] = self.dataset.sequence(sequence).load()
        return self._frames[sequence]

    def semantic_map(self, folder: str) -> SemanticMap:
        if folder not in self._maps:
            from vlmgloc.localization import load_semantic_map

            self._maps[folder] = load_semantic_map(self.dataset, folder)
        return self._maps[folder]

    def observations(self, path: str) -> list[SemanticObservation | None]:
        if path not in self._observations:
            self._observations[path] = ObservationTable.load(path).observations()
        return self._observations[path]


_STATES: dict[str, _WorkerState] = {}


def _state(context: _Context) -> _WorkerState:
    if context.key not in _STATES:
        _STATES.clear()
        _STATES[context.key] = _WorkerState(context)
    return _STATES[context.key]


def run_task(context: _Context, spec: RunSpec) -> dict[str, Any]:
    """One run in a worker: localize the sequence through the live core (:func:`vlmgloc.pipeline.run`),
    compute the metrics. The record names the estimate and its states file (``"states"``: state, pose
    and covariance per frame, ``vlmgloc.data.states``), both relative to the output folder."""
    from vlmgloc import pipeline
    from vlmgloc.data.states import states_path
    from vlmgloc.localization import open_localization

    state = _state(context)
    variant = context.variants[spec.variant]
    config = Config.model_validate(variant.config)
    frames = state.frames(spec.sequence)
    if not frames:
        raise DatasetError(f"test sequence '{spec.sequence}' has no frames", path=state.dataset.root)
    t, gt = ground_truth(frames, spec.sequence, context.dataset_root)
    semantic_map = None
    observations: list[SemanticObservation | None] | None = None
    if spec.method in SEMANTIC_METHODS:
        if variant.map_folder is None:
            raise VlmGlocError(f"method {spec.method} needs a semantic map but none was prepared")
        semantic_map = state.semantic_map(variant.map_folder)
        observations = state.observations(variant.observations[spec.sequence])
    setup = open_localization(
        state.dataset,
        spec.method,
        config,
        semantic_map_dir=variant.map_folder,
        semantic_map=semantic_map,
        observations_ready=True,
    )
    out = estimate_path(Path(context.out_dir), spec.method, spec.variant, spec.sequence, spec.seed)
    result = pipeline.run(
        state.dataset,
        spec.sequence,
        spec.method,
        config,
        seed=spec.seed,
        out=out,
        save_config=False,
        frames=frames,
        localization=setup,
        observations=observations,
    )
    run = result.run
    estimates = run.estimates
    metrics = trajectory_metrics(estimates, gt, t)
    kidnaps = state.dataset.sequence(spec.sequence).event_times("kidnap")
    kidnap = kidnap_metrics(estimates, gt, t, kidnaps[0]).to_dict() if kidnaps else None
    trust = trust_of_run(out, t, gt)  # from the states file the run wrote beside `out`
    return {
        "metrics": metrics.to_dict(),
        "kidnap": kidnap,
        "trust": None if trust is None else trust.to_dict(),
        "sweep": threshold_sweep(estimates, gt, t),
        "timing": {
            "steps": len(frames),
            "updates": run.updates,
            "step_s": run.step_s,
            "semantic_steps": run.semantic_steps,
        },
        "estimate": str(out.relative_to(context.out_dir)),
        "states": str(states_path(out).relative_to(context.out_dir)),
    }


# ----------------------------------------------------------------------------------------- main side
def _resolve_config(request: EvaluationRequest, dataset: Dataset) -> Config:
    if request.config is not None:
        if request.config.domain != dataset.domain:
            log.warning(
                "config preset '%s' is for the %s domain but the dataset is %s",
                request.config.preset,
                request.config.domain,
                dataset.domain,
            )
        return request.config
    return load_config(dataset.domain)


def _paper_configs(
    request: EvaluationRequest, baseline: Config, domain: str, rows: Sequence[EvaluatedMethod]
) -> dict[EvaluatedMethod, Config]:
    """Each paper row's configuration: the paper's operating point on the baseline's user settings.

    ``vlmgloc-paper`` is left out when the baseline already is the paper preset (its runs would be the
    recommended row's)."""
    paper_rows = [row for row in rows if row.paper]
    if not paper_rows:
        return {}
    paper = switch_preset(baseline, paper_preset_of(domain))
    configs = {row: paper_method_config(row, paper) for row in paper_rows}
    if baseline.preset == paper_preset_of(domain):
        configs.pop(EvaluatedMethod.VLMGLOC_PAPER, None)
    if EvaluatedMethod.VLMGLOC_PAPER in configs and request.paper_adapter is not None:
        configs[EvaluatedMethod.VLMGLOC_PAPER].encoder.adapter = str(request.paper_adapter)
    return configs


def _check_methods(methods: Sequence[str], paper: bool) -> list[EvaluatedMethod]:
    """The evaluation's rows: the requested methods (the recommended block), then the paper block
    (the paper row of each of them when ``paper``, and any paper row asked for by name)."""
    names = tuple(EvaluatedMethod)
    unknown = [m for m in methods if m not in names]
    if unknown:
        raise VlmGlocError(f"unknown method(s) {', '.join(unknown)} (choose from {', '.join(names)})")
    if not methods:
        raise VlmGlocError("no method to evaluate")
    rows = [EvaluatedMethod(m) for m in methods]
    if paper:
        rows += [EvaluatedMethod.at(row.method, paper=True) for row in rows if not row.paper]
    unique = list(dict.fromkeys(rows))
    return [row for row in unique if not row.paper] + [row for row in unique if row.paper]


def _selection(request: EvaluationRequest, dataset: Dataset) -> tuple[list[EvaluatedMethod], list[str]]:
    methods = _check_methods(request.methods, request.paper)
    sequences = dataset.test_names
    if not sequences:
        raise DatasetError("the dataset lists no test sequences", path=dataset.root / "dataset.yaml")
    if request.trajectories is not None:
        if request.trajectories < 1:
            raise VlmGlocError("--trajectories must be at least 1")
        sequences = sequences[: request.trajectories]
    if request.runs < 1:
        raise VlmGlocError("--runs must be at least 1")
    return methods, sequences


def evaluate(request: EvaluationRequest) -> EvaluationResult:
    """Run (or resume) a whole evaluation and write results.json, report.md, estimates and plots."""
    wall_started = time.perf_counter()
    dataset = Dataset.open(request.dataset)
    out_dir = Path(request.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    baseline = _resolve_config(request, dataset)
    rows, sequences = _selection(request, dataset)
    seeds = list(range(request.first_seed, request.first_seed + request.runs))
    encoders = Encoders()
    maps = Maps(dataset, out_dir, encoders, request.progress, request.semantic_map)
    if any(row.method == Method.FCS for row in rows) and request.tune_fcs:
        baseline = tuned_fcs(
            dataset,
            baseline,
            maps.folder(BASELINE, baseline),
            config_hash(maps.key(baseline), baseline.fcs.model_dump(mode="json")),
        )
    save_config(baseline, out_dir / "config.yaml")
    plan = resolve_ablations(list(request.ablations), baseline, dataset.domain, adapter=request.adapter)
    paper_configs = _paper_configs(request, baseline, dataset.domain, rows)
    rows = [row for row in rows if not row.paper or row in paper_configs]
    sequence_hash = {s: file_hash(dataset.sequence(s).frames_path) for s in sequences}

    # Which variant runs which methods: the baseline runs every recommended row's method, each paper
    # row its own variant (PAPER_VARIANTS), ablations VLM-GLoc only.
    runs_of: dict[str, list[str]] = {BASELINE: [row.value for row in rows if not row.paper]}
    for row, config in paper_configs.items():
        plan.configs[PAPER_VARIANTS[row]] = config
        runs_of[PAPER_VARIANTS[row]] = [row.method.value]
    for name in plan.ablations:
        canonical = plan.canonical(name)
        if canonical == name:
            runs_of[name] = ["vlmgloc"]
        elif "vlmgloc" not in runs_of.get(canonical, []):
            runs_of.setdefault(canonical, []).append("vlmgloc")

    variant_contexts: dict[str, _VariantContext] = {}
    variant_keys: dict[str, str] = {}
    for variant, variant_methods in runs_of.items():
        config = plan.configs[variant]
        needs_semantics = any(m in SEMANTIC_METHODS for m in variant_methods)
        map_folder = None
        observation_paths: dict[str, str] = {}
        encoder_id = encoder_identity(config) if needs_semantics else None
        if needs_semantics:
            map_folder = maps.folder(variant, config)
            class_names, dim = map_vocabulary(map_folder)
            for sequence in sequences:
                obs_key = config_hash(
                    config.perception.model_dump(mode="json"),
                    encoder_id,
                    sequence_hash[sequence],
                    config.semantic.semantic_interval,
                    dataset.domain,
                    dataset.camera.model_dump(mode="json"),
                )
                path = out_dir / "cache" / f"observations-{sequence}-{obs_key}.npz"
                prepare_observations(dataset, sequence, config, class_names, dim, obs_key, path, encoders)
                observation_paths[sequence] = str(path)
        variant_contexts[variant] = _VariantContext(
            config.to_dict(), None if map_folder is None else str(map_folder), observation_paths
        )
        variant_keys[variant] = config_hash(result_settings(config), encoder_id, maps.occupancy_hash, maps.mapping_hash)

    context = _Context(
        key=config_hash(str(dataset.root), variant_keys),
        dataset_root=str(dataset.root),
        out_dir=str(out_dir),
        variants=variant_contexts,
    )
    specs = [
        RunSpec(method, variant, sequence, seed, config_hash(variant_keys[variant], method, sequence_hash[sequence]))
        for variant, variant_methods in runs_of.items()
        for method in variant_methods
        for sequence in sequences
        for seed in seeds
    ]
    store = RunStore(out_dir)
    failures = execute_runs(
        specs,
        run_task,
        context,
        store,
        executor=request.executor,
        workers=request.workers,
        progress=request.progress,
        description=f"{dataset.name}: localization runs",
    )
    failed = {f.spec for f in failures}
    records = []
    for spec in specs:
        if spec not in failed:
            records.append(store.load(spec))
    wall_s = time.perf_counter() - wall_started
    results = build_results(
        dataset={
            "name": dataset.name,
            "domain": dataset.domain,
            "root": str(dataset.root),
            "test_sequences": sequences,
            "source": dataset.info.source,
        },
        config=baseline.result_dict(),
        protocol={
            "seeds": seeds,
            "trajectories": len(sequences),
            "translation_threshold_m": TRANSLATION_THRESHOLD_M,
            "rotation_threshold_rad": ROTATION_THRESHOLD_RAD,
            "cutoff_fraction": CUTOFF_FRACTION,
            "cutoff_by": "time",
        },
        records=records,
        methods=[row.value for row in rows],
        ablations=plan.ablations,
        skipped_ablations=plan.skipped,
        aliases=plan.aliases,
        runtime_extra={
            "workers": request.workers or default_workers(),
            "executor": request.executor,
            "wall_s": wall_s,
            "failed_runs": len(failures),
        },
    )
    results_path = write_results(out_dir / "results.json", results)
    plots: dict[str, Path] = {}
    if request.plots:
        base_variant = variant_contexts.get(BASELINE)
        plots = evaluation_plots(
            dataset,
            out_dir,
            records,
            [row.value for row in rows],
            sequences,
            seeds,
            None if base_variant is None else base_variant.map_folder,
            {} if base_variant is None else base_variant.observations,
        )
    report = render_report(results, {title: str(p.relative_to(out_dir)) for title, p in plots.items()})
    report_path = out_dir / "report.md"
    report_path.write_text(report)
    if failures:
        log.error(
            "%d run(s) failed; rerun the same command to retry them. First: %s: %s",
            len(failures),
            failures[0].spec.run_id,
            failures[0].message,
        )
    return EvaluationResult(results, results_path, report_path, plots, len(failures))


# ----------------------------------------------------------------------------------------- plots
