"""Typed, nested settings and the four presets: two operating points per domain.

* ``paper-lab`` / ``paper-grocery`` reproduce the paper's headline settings (Appendix A, Table 5).
* ``lab`` / ``grocery`` are the recommended settings a user gets by default: what holds the pose best in
  our measurements (``docs/localization.md`` lists every difference from the paper with its reason).

The bare ``Config()`` equals ``preset("lab")``: the section defaults are the recommended lab values and
the other presets are overrides on top. What belongs to the data (the camera model behind the semantic
map's visibility) is not a preset value: ``semantic_map.fov_deg`` / ``max_range_m`` default to the
dataset's camera. A run's configuration is ``preset <- YAML file <- command-line overrides``; the resolved
result is written beside every output (``config.yaml``) so any number can be traced to its settings.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from vlmgloc.categories import Domain, RangeMode
from vlmgloc.errors import ConfigError
from vlmgloc.files import read_mapping
from vlmgloc.geometry import ELLIPSE_CHI2_95
from vlmgloc.odometry import Alphas, OdometryNoise

__all__ = [
    "Domain",
    "PresetName",
    "PRESET_DOMAIN",
    "paper_preset_of",
    "PerceptionConfig",
    "SemanticMapConfig",
    "EncoderConfig",
    "MotionConfig",
    "RangeModelConfig",
    "UpdateGateConfig",
    "ParticleFilterConfig",
    "EstimateConfig",
    "SemanticFilterConfig",
    "RecoveryConfig",
    "AmclConfig",
    "FcsConfig",
    "DEPRECATED_KEYS",
    "migrate_deprecated",
    "FinetuneConfig",
    "Config",
    "preset",
    "PRESETS",
    "load_config",
    "save_config",
    "deep_merge",
    "switch_preset",
]

log = logging.getLogger(__name__)

PresetName = Literal["lab", "grocery", "paper-lab", "paper-grocery"]
PRESET_DOMAIN: dict[str, Domain] = {
    "lab": Domain.LAB,
    "grocery": Domain.GROCERY,
    "paper-lab": Domain.LAB,
    "paper-grocery": Domain.GROCERY,
}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class PerceptionConfig(_Section):
    """Which VLM detections are trusted (Section 4.1) and how scene strings are written."""

    min_confidence: float = Field(0.3, ge=0.0, le=1.0, description="drop detections below this confidence")
    drop_dynamic: bool = Field(True, description="drop [Dynamic] items (people, carts)")
    drop_blurry: bool = Field(
        True, description="grocery: drop is_blurry crops (off = 'retained blurry crops' ablation)"
    )
    include_perm_tags: bool = Field(True, description="prefix items with [Static]/[Quasi-Static] tags")
    include_brand_category: bool = Field(True, description="grocery: 'name, brand, category' per product")
    max_scene_items: int = Field(24, ge=1, description="keep the nearest N items (MiniLM reads 256 tokens)")
    max_objects_per_answer: int = Field(
        200,
        ge=1,
        description="keep at most this many objects (products) of one VLM answer, the first ones; the rest are "
        "counted and dropped (a runaway answer must not cost memory and time in every later step)",
    )


class SemanticMapConfig(_Section):
    """The discrete semantic map over free space (Appendix A, 'semantic map' rows)."""

    grid_spacing_m: float = Field(0.5, gt=0.0, description="spacing of the map's pose cells over free space (m)")
    heading_bins: int = Field(24, ge=1, description="headings per pose cell, evenly spaced over the full turn")
    fov_deg: float | None = Field(
        None,
        gt=0.0,
        le=360.0,
        description="visibility FOV; None: the dataset camera's (set it only to override the data)",
    )
    max_range_m: float | None = Field(
        None, gt=0.0, description="visibility range; None: the dataset camera's max_range_m, else default_max_range_m"
    )
    default_max_range_m: float = Field(
        10.0, gt=0.0, description="visibility range where neither this config nor the dataset camera states one"
    )
    min_observations: int = Field(3, ge=1, description="landmarks kept after this many mapping sightings")
    fusion_radius_m: float = Field(0.75, gt=0.0, description="detections closer than this may be one object")
    label_similarity: float = Field(0.55, ge=0.0, le=1.0, description="min label similarity to fuse")
    merge_by_extent: bool = Field(
        False,
        description="absorb minor satellite clusters within an object's extent (fewer split landmarks; "
        "measured on landmark counts, not yet on localization, so off by default)",
    )
    clearance_m: float = Field(0.0, ge=0.0, description="pose cells need this much free space around them")


class EncoderConfig(_Section):
    """The sentence encoder f_phi (MiniLM-L6-v2, optionally with a LoRA adapter)."""

    model: str = Field(
        "all-MiniLM-L6-v2",
        description="sentence-transformers model name or local folder; 'hashing': the fast test encoder (no weights)",
    )
    adapter: str | None = Field(None, description="folder of a LoRA adapter made by `vlmgloc finetune`")
    batch_size: int = Field(64, ge=1, description="texts per encoder call")
    device: str = Field("cpu", description="torch device the encoder runs on (cpu, cuda, cuda:1, ...)")
    precision: Literal["auto", "fp32", "bf16", "fp16"] = Field(
        "auto",
        description="inference arithmetic: auto = bf16 on a CPU with native bf16 (AVX512-BF16/AMX), fp16 on CUDA, "
        "else fp32; bf16/fp16 run under torch.autocast (cosine to fp32 >= 0.9999)",
    )
    backend: Literal["auto", "torch", "onnx"] = Field(
        "auto",
        description="who runs the model: torch (sentence-transformers), onnx (ONNX Runtime fp32, fused BERT kernels, "
        "exported once from the same weights), auto = onnx for fp32 on a CPU, else torch",
    )
    embedding_cache: str | None = Field(
        None,
        description="SQLite file caching embeddings by encoder fingerprint + text; None: $VLMGLOC_EMBEDDING_CACHE "
        "or ~/.cache/vlmgloc/embeddings.sqlite; 'off': no cache",
    )


class MotionConfig(OdometryNoise):
    """The filter's odometry noise (:class:`vlmgloc.odometry.OdometryNoise` with the filter's defaults)."""

    alphas: Alphas = Field(
        (0.05, 0.02, 0.02, 0.01),
        description="odometry noise (a1, a2, a3, a4): rotation variance per rad^2 turned and per m^2 travelled, "
        "translation variance per m^2 travelled and per rad^2 turned",
    )
    min_translation_std_m: float = Field(0.005, ge=0.0, description="floor on translation noise per step")
    min_rotation_std_rad: float = Field(0.002, ge=0.0, description="floor on rotation noise per step")


class RangeModelConfig(_Section):
    """Likelihood field range model against the map's distance field."""

    sigma_hit: float = Field(0.30, gt=0.0, description="std of a beam end's distance to the nearest obstacle (m)")
    z_hit: float = Field(0.95, ge=0.0, le=1.0, description="weight of the Gaussian hit term in a beam's likelihood")
    z_rand: float = Field(0.05, ge=0.0, le=1.0, description="weight of the uniform random-return term")
    max_beams: int = Field(60, ge=1, description="beam subsample per scan")
    max_distance_m: float = Field(2.0, gt=0.0, description="distance field is clipped here")
    field: Literal["auto", "surface", "obstacle"] = Field(
        "auto",
        description="obstacle: the classic likelihood field (distance 0 anywhere inside an occupied region); "
        "surface: distance to the obstacle surface, inside obstacles too; auto: surface for a scan narrower "
        "than 180 deg (a forward depth camera), obstacle otherwise (docs/localization.md)",
    )
    beam_log_likelihood_floor: float = Field(-20.0, description="no beam adds less than this")
    no_returns: Literal["auto", "always", "never"] = Field(
        "auto",
        description="score the beams that saw nothing within range: a particle whose ray from the sensor meets a "
        "mapped obstacle within range adds log(no_return_probability) per such beam, so a scan that returns "
        "nothing (a depth camera facing an open hall) still says where the robot is not; auto: for one-sided "
        "scans (a forward depth camera, whose no-returns are mostly free space), not for a lidar sweep (whose "
        "few no-returns are mostly dropouts); never: skipped, the classic field and nav2 amcl (paper presets). "
        "AMCL always skips them (docs/localization.md, 'No-return beams')",
    )
    max_no_return_beams: int = Field(
        16, ge=1, description="no-return beam subsample per scan (each is a raycast per particle; neighbours agree)"
    )
    no_return_probability: float = Field(
        0.1,
        gt=0.0,
        le=1.0,
        description="chance that a beam aimed at an obstacle within range returns nothing (glass, black surfaces)",
    )
    beam_skip: bool = Field(
        False,
        description="nav2 amcl's do_beamskip: once the cloud holds one tight mode, weigh it by the beams most "
        "particles explain (a beam ending on an obstacle the map lacks pulls the cloud off); off in every preset: "
        "it raised the lab's held share but cost global success (docs/localization.md, 'Beam skipping')",
    )
    beam_skip_distance: float = Field(
        0.5, gt=0.0, description="a particle explains a beam whose endpoint lies this close to an obstacle (m)"
    )
    beam_skip_threshold: float = Field(
        0.3, ge=0.0, le=1.0, description="keep a beam explained by more than this share of the particles"
    )
    beam_skip_error_threshold: float = Field(
        0.9, gt=0.0, le=1.0, description="when this share of the beams or more would go, keep every beam"
    )


class UpdateGateConfig(_Section):
    """The loop's one motion gate, nav2 amcl's ``update_min_d`` / ``update_min_a``: a frame runs a filter
    step when the base moved this far or turned this much since the last step (the first frame, a
    ready semantic observation and ``nomotion_update`` always step; ``docs/robot.md``)."""

    update_min_d: float = Field(0.0, ge=0.0, description="VLM-GLoc and FCS-MCL: step after this much travel (m)")
    update_min_a: float = Field(0.0, ge=0.0, description="VLM-GLoc and FCS-MCL: or this much rotation (rad)")
    amcl_update_min_d: float = Field(0.25, ge=0.0, description="AMCL: step after this much travel (m), as nav2")
    amcl_update_min_a: float = Field(0.2, ge=0.0, description="AMCL: or this much rotation (rad), as nav2")

    def for_method(self, method: str) -> tuple[float, float]:
        """(update_min_d, update_min_a) of ``method`` (``amcl``, ``vlmgloc`` or ``fcs``)."""
        if method == "amcl":
            return self.amcl_update_min_d, self.amcl_update_min_a
        return self.update_min_d, self.update_min_a


class ParticleFilterConfig(_Section):
    """KLD-adaptive MCL (Fox 2001) sizes and resampling."""

    max_particles: int = Field(1500, ge=1, description="KLD sampling never draws more particles than this")
    min_particles: int = Field(200, ge=1, description="nor fewer than this")
    initial_particles: int | None = Field(None, description="particles at start (default: max_particles)")
    kld_epsilon: float = Field(0.05, gt=0.0, description="KLD bound between sample and true posterior")
    kld_delta: float = Field(0.01, gt=0.0, lt=1.0, description="1 - delta is the bound's confidence")
    kld_bin_xy_m: float = Field(0.5, gt=0.0, description="KLD histogram bin size in x and y (m)")
    kld_bin_theta_rad: float = Field(math.radians(10.0), gt=0.0, description="KLD histogram bin size in heading")
    resample_ess_ratio: float = Field(0.5, gt=0.0, le=1.0, description="resample when ESS/N falls below")


class EstimateConfig(_Section):
    """Dominant-mode pose estimate (Appendix C)."""

    dbscan_eps: float = Field(1.0, gt=0.0, description="DBSCAN neighbourhood radius in (x, y, heading scaled) space")
    dbscan_min_weight: float = Field(0.02, ge=0.0, description="min cluster weight fraction to count as a core")
    heading_scale_m: float = Field(1.0, gt=0.0, description="metres per radian of heading in the features")
    top_weight_fraction: float = Field(
        0.9, gt=0.0, le=1.0, description="cluster the particles carrying this much weight"
    )
    max_cluster_points: int = Field(400, ge=10, description="cap on pooled voxels fed to DBSCAN")
    converged_spread_m: float = Field(1.0, gt=0.0, description="Estimate.converged only while the mode is this tight")
    min_mode_weight: float = Field(
        0.1, ge=0.0, le=1.0, description="no pose while the dominant mode holds less weight (paper presets: 0.3)"
    )
    min_mode_lead: float = Field(
        3.0,
        ge=0.0,
        description="the live core publishes no pose while the dominant mode holds less than this multiple of the "
        "heaviest competing mode's weight (0: off; paper presets)",
    )
    max_competing_ratio: float = Field(
        0.1,
        ge=0.0,
        description="Estimate.converged only while the heaviest competing mode holds at most this share of the "
        "dominant mode's weight",
    )
    confirm_updates: int = Field(
        8,
        ge=0,
        description="Estimate.converged once the tight, single mode has survived this many measurement updates in a "
        "row without jumping (a freshly seeded cloud collapses in one resample)",
    )
    jump_m: float = Field(
        1.0,
        gt=0.0,
        description="the mode jumped (confirmation restarts) when it moves this far from where odometry puts it",
    )
    min_range_health: float = Field(
        -0.5,
        description="Estimate.converged only while the scans fit the pose: the mean per-beam range log likelihood "
        "there, median over health_window scans, is at least this",
    )
    max_see_through: float | None = Field(
        0.4,
        ge=0.0,
        le=1.0,
        description="Estimate.converged only while at most this share of the beams see through the map at the pose "
        "(end see_through_margin_m beyond the first mapped obstacle on their ray), median over health_window scans "
        "(None: off; paper presets)",
    )
    see_through_margin_m: float = Field(
        0.3, gt=0.0, description="a beam sees through when it ends this far beyond the mapped obstacle"
    )
    health_window: int = Field(3, ge=1, description="scans whose median range health and see-through share decide")
    min_alone_travel_m: float = Field(
        0.0,
        ge=0.0,
        description="Estimate.converged only once the mode has been tight and alone, without a jump, over at least this "
        "much odometry travel (m): identical rooms are told apart by what the robot sees as it moves on, so a mode "
        "that won early has not yet been tested against its look-alikes (0: off; every preset)",
    )
    lookalike_check: bool = Field(
        True,
        description="Estimate.converged only while no other place on the map fits the latest scan within "
        "lookalike_fit_margin of the mode without the method's own semantic evidence ruling it out; the map is "
        "searched when the mode is first claimable and every lookalike_every scans after (off in the paper presets)",
    )
    lookalike_fit_margin: float = Field(
        0.05,
        ge=0.0,
        description="a place fitting the scan within this of the mode's per-beam range log likelihood is a look-alike",
    )
    lookalike_semantic_margin: float = Field(
        0.5,
        ge=0.0,
        description="a look-alike is ruled out when the method's semantic log likelihood of the recent observations "
        "(median over the last lookalike_observations) is more than this below the mode's (VLM-GLoc: alpha * tau * "
        "cosine, so 0.5 is a cosine 0.05 lower at tau 10)",
    )
    lookalike_observations: int = Field(
        3, ge=1, description="recent semantic observations a look-alike is checked against"
    )
    lookalike_every: int = Field(5, ge=1, description="scans between two searches while the mode is held")
    lookalike_scans: int = Field(
        1,
        ge=1,
        description="a claim that stands is withdrawn only for a look-alike that fits each of the latest this many "
        "scans (each where the place stood when it was taken, by the odometry since) within lookalike_fit_margin of "
        "the mode; before a claim the latest scan alone decides (1: the latest scan for both)",
    )
    max_converged_ellipse_m: float | None = Field(
        0.8,
        gt=0.0,
        description="Estimate.converged only while the 95 % x-y ellipse of the covariance it publishes has a semi-major "
        "axis of at most this (m): the filter's own uncertainty within what a claim of knowing the pose can mean "
        "(None: off; paper presets)",
    )
    covariance_floor_xy_m: float = Field(
        0.08,
        ge=0.0,
        description="standard deviation added to the covariance in x and y (errors the cloud cannot see; paper "
        "presets: 0.05)",
    )
    covariance_floor_theta_rad: float = Field(0.0, ge=0.0, description="and in heading")

    @model_validator(mode="after")
    def _floor_leaves_room_to_converge(self) -> EstimateConfig:
        """A covariance floor whose own 95 % ellipse reaches ``max_converged_ellipse_m`` would keep every
        estimate from being converged, whatever the evidence: refused, with both settings named."""
        limit = self.max_converged_ellipse_m
        reach = math.sqrt(ELLIPSE_CHI2_95) * self.covariance_floor_xy_m
        if limit is not None and reach >= limit:
            raise ValueError(
                f"covariance_floor_xy_m {self.covariance_floor_xy_m} m alone gives a 95 % ellipse of {reach:.2f} m, "
                f"not under max_converged_ellipse_m {limit} m, so no estimate could be converged: lower the floor, "
                "raise the limit or set it to null"
            )
        return self


class SemanticFilterConfig(_Section):
    """VLM-GLoc's semantic and hierarchical schedule (Section 4.3, Appendix A)."""

    semantic_interval: int = Field(5, ge=1, description="apply semantics every Nth frame")
    temperature: float = Field(10.0, gt=0.0, description="tau in exp(tau * cos)")
    alpha: float = Field(1.0, ge=0.0, description="semantic exponent alpha_t")
    top_k: int = Field(400, ge=1, description="inverse semantic proposal candidates")
    seed_fraction: float = Field(0.5, ge=0.0, le=1.0, description="share of the initial particles seeded")
    seed_sigma_xy_m: float = Field(0.30, ge=0.0, description="std in x and y of particles seeded at a candidate")
    seed_sigma_theta_rad: float = Field(0.16, ge=0.0, description="and in heading")
    convergence_spread_m: float = Field(3.0, gt=0.0, description="sigma_conv on the median spread")
    beta_before: float = Field(0.0, ge=0.0, description="range exponent before spatial convergence")
    beta_after: float = Field(0.10, ge=0.0, description="range exponent after spatial convergence")
    range_mode: RangeMode = Field(
        RangeMode.RERANK,
        description="rerank: the scan also reranks the proposal's candidates whenever particles are seeded",
    )
    beta_rerank: float = Field(
        1.0, ge=0.0, description="rerank: weight of the scan's log likelihood added to a candidate's logit"
    )
    rerank_top_k: int = Field(10, ge=1, description="rerank: the best candidates the scan re-scores")
    range_log_cap: float | None = Field(
        0.5, description="grocery: adaptive cap, the median particle's range log-weight gap to the best per update"
    )
    rerank_heading_steps: int = Field(5, ge=1, description="rerank: headings tried across one heading bin")
    rerank_xy_steps: int = Field(3, ge=1, description="rerank: positions tried per axis across one grid cell")
    retrieval: Literal["auto", "exact", "hnsw"] = Field(
        "auto",
        description="exact: each semantic update scans every distinct map string; hnsw: the proposal from an "
        "approximate faiss HNSW index and the weights from the particles' strings only; auto: hnsw for maps of "
        ">= hnsw_min_strings strings (docs/scale.md)",
    )
    hnsw_min_strings: int = Field(50_000, ge=0, description="retrieval auto: maps this large use hnsw")
    hnsw_ef_search: int = Field(128, ge=1, description="hnsw: candidates per query (more: slower, higher recall)")


class RecoveryConfig(_Section):
    """Re-injection from a wrong mode (beyond the paper; on in the recommended presets, off in paper-*)."""

    enabled: bool = Field(True, description="re-inject particles when the health signals say the mode is wrong")
    window: int = Field(3, ge=1, description="semantic updates whose median health signal decides")
    semantic_drop: float = Field(
        0.10,
        ge=0.0,
        description="recover, and withdraw converged, when the median over the window of the map's best cosine "
        "minus the mode's best is above this",
    )
    range_threshold: float = Field(-2.5, description="recover when mean per-beam range log-likelihood falls below")
    dispute_window: int = Field(6, ge=1, description="semantic updates of the mode whose median gap may dispute it")
    dispute_gap: float | None = Field(
        0.2,
        ge=0.0,
        description="withdraw converged while the mode's median semantic gap over its last dispute_window updates, "
        "which challenges it survives do not restart, is above this (None: off)",
    )
    inject_fraction: float = Field(0.5, ge=0.0, le=1.0, description="share of the particles replaced per recovery")
    uniform_share: float = Field(0.2, ge=0.0, le=1.0, description="of the injected particles, share drawn uniformly")
    inject_weight: float | None = Field(
        0.25,
        gt=0.0,
        lt=1.0,
        description="total weight the particles of a recovery that enters the cloud at once carry (the others keep "
        "their relative weights); null: each gets the mean weight 1/N",
    )
    cooldown: int = Field(10, ge=0, description="frames between two recoveries")
    challenge_updates: int = Field(
        3,
        ge=0,
        description="while the estimate is converged, recovery candidates are scored apart from the cloud for this "
        "many semantic updates before they may enter it (0: they enter at once)",
    )
    challenge_log_ratio: float = Field(
        3.0, ge=0.0, description="and enter only if the best explains the evidence this much (log) better than the mode"
    )
    challenge_fit_margin: float | None = Field(
        0.3,
        ge=0.0,
        description="nor while the mode fits the latest scan (its best particle's per-beam range log likelihood at "
        "least estimate.min_range_health) and the winning place's best candidate fits it worse by more than this per "
        "beam (None: off)",
    )


class AmclConfig(_Section):
    """The AMCL baseline's own settings (Nav2 amcl's names in brackets); its laser model is ``range_model``,
    its motion gate ``gate.amcl_update_min_d`` / ``_a`` (the loop's)."""

    aggregation: Literal["cubed_sum", "product"] = Field(
        "cubed_sum", description="beam combination: ROS amcl's 1 + sum p^3, or the product of beams"
    )
    alpha_slow: float = Field(
        0.001,
        ge=0.0,
        le=1.0,
        description="Augmented MCL long-term likelihood average rate (recovery_alpha_slow); 0: no injection",
    )
    alpha_fast: float = Field(
        0.1,
        ge=0.0,
        le=1.0,
        description="Augmented MCL short-term likelihood average rate (recovery_alpha_fast); 0: no injection",
    )


class FcsConfig(_Section):
    """FCS-MCL (ShelfAware-style fixed-class semantic MCL): likelihood parameters and its range schedule."""

    sigma_count: float = Field(1.0, gt=0.0, description="std of a class's item count, query against map view")
    count_scale: float = Field(
        1.0,
        gt=0.0,
        description="share of the items of the map's view a query reports (detector cap, misses): the count "
        "term compares n_q with count_scale * n_m; the tuning measures it on the mapping frames",
    )
    sigma_distance_m: float = Field(1.5, gt=0.0, description="std of a class's mean distance (m)")
    sigma_angle_rad: float = Field(0.5, gt=0.0, description="std of a class's mean bearing (rad)")
    weight: float = Field(1.0, ge=0.0, description="exponent on the class-vector likelihood")
    presence_penalty: float = Field(
        1.0, ge=0.0, description="log-likelihood cost per class seen in only one of query and map"
    )
    convergence_spread_m: float = Field(3.0, gt=0.0, description="the cloud's median spread that counts as converged")
    beta_before: float = Field(0.0, ge=0.0, description="range exponent before spatial convergence")
    beta_after: float = Field(0.10, ge=0.0, description="range exponent after spatial convergence")
    range_log_cap: float | None = Field(0.5, description="adaptive range cap, as semantic.range_log_cap")


class FinetuneConfig(_Section):
    """LoRA triplet fine-tuning (Appendix A, 'Lab LoRA training' and 'Lab text augmentation')."""

    rank: int = Field(16, ge=1, description="LoRA rank r of the adapter matrices")
    lora_alpha: int = Field(32, ge=1, description="LoRA scaling alpha (the update is scaled by alpha / r)")
    lora_dropout: float = Field(0.1, ge=0.0, lt=1.0, description="dropout on the LoRA branch while training")
    target_modules: tuple[str, ...] = Field(
        ("query", "key", "value"), description="BERT attention projections given LoRA"
    )
    margin: float = Field(0.5, gt=0.0, description="triplet loss margin on the cosine distance 1 - cos")
    epochs: int = Field(30, ge=1, description="passes over the training triplets")
    batch_size: int = Field(32, ge=1, description="triplets per optimizer step")
    learning_rate: float = Field(2e-5, gt=0.0, description="optimizer learning rate")
    negative_distance_m: float = Field(3.0, gt=0.0, description="T: negatives are scenes farther than this")
    max_triplets: int = Field(256, ge=1, description="cap on training triplets (CPU budget; see docs/finetuning.md)")
    heldout_fraction: float = Field(0.2, ge=0.0, lt=1.0, description="share of the pose blocks held out from training")
    heldout_block_m: float = Field(4.0, gt=0.0, description="held-out poses are whole square blocks of this side")
    max_steps: int | None = Field(None, description="stop after this many optimizer steps (tests)")
    augmentations: tuple[str, ...] = Field(
        ("quasi_static_dropout", "dynamic_removal", "item_shuffle", "subset_drop", "composed_perturbation"),
        description="positive-side perturbations (vlmgloc.semantic.augment.AUGMENTATIONS names)",
    )
    qs_variant_cap: int = Field(4, ge=0, description="exhaustive 1-2 quasi-static removals kept per positive")
    drop_min: int = Field(1, ge=0, description="quasi-static and subset dropout remove drop_min..drop_max items")
    drop_max: int = Field(2, ge=0, description="see drop_min")
    pair_kinds: tuple[str, ...] = Field(("query_map", "vlm_pair", "same_cell"), description="positive pair sources")
    query_map_weight: float = Field(
        2.0, ge=0.0, description="sampling weight of (VLM query, map string) pairs vs others"
    )
    hard_negative_top: int = Field(8, ge=1, description="hard negative drawn among this many most similar")
    random_negative_fraction: float = Field(0.2, ge=0.0, le=1.0, description="share of uniformly random far negatives")
    freeze_base_dropout: bool = Field(
        True, description="switch off MiniLM's own dropout while training (LoRA dropout stays; ~3x faster on CPU)"
    )
    max_seq_length: int = Field(128, ge=8, description="token cap while training (MiniLM was trained at 128)")
    length_chunk: int | None = Field(
        16,
        ge=1,
        description="encode a batch's 3 x batch_size sequences sorted by token count in chunks of this many, each "
        "padded to its own longest (same batches and loss, less padding); None: one padded forward per column",
    )
    torch_threads: int | None = Field(
        None, ge=1, description="torch CPU threads while training with train_workers 1 (None: torch default)"
    )
    train_workers: int | None = Field(
        None,
        ge=1,
        description="shards of each batch trained side by side, each on its own thread with one torch thread (no "
        "per-operation barrier between cores); None: the usable CPU cores, or 1 when torch_threads is set; 1: one "
        "shard on torch_threads",
    )
    eval_distance_m: float = Field(1.0, gt=0.0, description="retrieved cell is correct within this distance")
    eval_angle_deg: float = Field(45.0, gt=0.0, le=180.0, description="and within this heading difference")
    eval_max_queries: int = Field(400, ge=1, description="cap on held-out / test queries per evaluation")
    seed: int = Field(0, description="seed of the split, the triplet sampling and the training")


class Config(BaseModel):
    """Every setting of a vlmgloc run, grouped as in the paper's Appendix A."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    preset: PresetName = Field(
        "lab",
        description="the operating point these settings start from: lab / grocery (ours), paper-lab / paper-grocery",
    )
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)
    semantic_map: SemanticMapConfig = Field(default_factory=SemanticMapConfig)
    encoder: EncoderConfig = Field(default_factory=EncoderConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    range_model: RangeModelConfig = Field(default_factory=RangeModelConfig)
    gate: UpdateGateConfig = Field(default_factory=UpdateGateConfig)
    particles: ParticleFilterConfig = Field(default_factory=ParticleFilterConfig)
    estimate: EstimateConfig = Field(default_factory=EstimateConfig)
    semantic: SemanticFilterConfig = Field(default_factory=SemanticFilterConfig)
    recovery: RecoveryConfig = Field(default_factory=RecoveryConfig)
    amcl: AmclConfig = Field(default_factory=AmclConfig)
    fcs: FcsConfig = Field(default_factory=FcsConfig)
    finetune: FinetuneConfig = Field(default_factory=FinetuneConfig)

    @model_validator(mode="before")
    @classmethod
    def _accept_deprecated_keys(cls, data: Any) -> Any:
        """Settings under their old names (:data:`DEPRECATED_KEYS`) still load, with a warning."""
        return migrate_deprecated(data) if isinstance(data, dict) else data

    @property
    def domain(self) -> Domain:
        """The domain (front end, class vocabulary) of this configuration's preset."""
        return PRESET_DOMAIN[self.preset]

    def to_dict(self) -> dict[str, Any]:
        """Every setting, as plain data (YAML / JSON)."""
        return self.model_dump(mode="json")

    def result_dict(self) -> dict[str, Any]:
        """The settings a localization result depends on, as written beside it (``save_config``, results.json).

        That is every section but ``finetune``, which only says how ``vlmgloc finetune`` trains an adapter:
        it is kept when the run's encoder loads one (``encoder.adapter``), and left out otherwise, so a
        result does not list training knobs that played no part in it (loading gives their defaults).
        """
        data = self.to_dict()
        if self.encoder.adapter is None:
            data.pop("finetune")
        return data


def _lab() -> dict[str, Any]:
    """Recommended lab settings: the section defaults (range after convergence, recovery on, injections at
    a quarter of the weight, a 0.08 m covariance floor)."""
    return {"preset": "lab"}


def _grocery() -> dict[str, Any]:
    """Recommended grocery settings: the paper's grocery map and reweighting (cap 1.0), recovery on, its
    injections at the mean weight (``inject_weight`` 0.25 measured worse on the store tuning worlds)."""
    return {
        "preset": "grocery",
        "semantic_map": {"heading_bins": 8, "default_max_range_m": 6.0, "min_observations": 2},
        "semantic": {"range_mode": "reweight", "range_log_cap": 1.0},
        "recovery": {"inject_weight": None},
    }


def _paper_common() -> dict[str, Any]:
    """What both paper presets share: the classic range field without no-return beams, Appendix A's
    estimate (min mode weight 0.3, a 0.05 m covariance floor), no recovery, no see-through check, no
    ellipse bound on converged, no look-alike check, no dispute."""
    return {
        "range_model": {"field": "obstacle", "no_returns": "never"},
        "estimate": {
            "min_mode_weight": 0.3,
            "min_mode_lead": 0.0,
            "covariance_floor_xy_m": 0.05,
            "max_see_through": None,
            "max_converged_ellipse_m": None,
            "lookalike_check": False,
        },
        "recovery": {"enabled": False, "window": 5, "inject_fraction": 0.3, "dispute_gap": None},
    }


def _paper_lab() -> dict[str, Any]:
    """The paper's lab headline setting: no online range weighting, lidar reranks the proposal only."""
    return {
        "preset": "paper-lab",
        "semantic": {"range_mode": "rerank", "beta_after": 0.0, "range_log_cap": None, "retrieval": "exact"},
        **_paper_common(),
    }


def _paper_grocery() -> dict[str, Any]:
    """The paper's grocery setting: range reweighting after convergence with the adaptive 0.5 cap
    (``min_observations`` 2 is ours: Appendix A gives none for the grocery map)."""
    return {
        "preset": "paper-grocery",
        "semantic_map": {"heading_bins": 8, "default_max_range_m": 6.0, "min_observations": 2},
        "semantic": {"range_mode": "reweight", "beta_after": 0.10, "range_log_cap": 0.5, "retrieval": "exact"},
        **_paper_common(),
    }


PRESETS: dict[str, Any] = {"lab": _lab, "grocery": _grocery, "paper-lab": _paper_lab, "paper-grocery": _paper_grocery}


def paper_preset_of(domain: str) -> str:
    """The paper-faithful preset of a domain (``paper-lab`` / ``paper-grocery``)."""
    return f"paper-{PRESET_DOMAIN.get(domain, domain)}"


DEPRECATED_KEYS: dict[tuple[str, str], tuple[str, str]] = {
    ("range_model", "amcl_aggregation"): ("amcl", "aggregation"),
    ("range_model", "amcl_update_min_d_m"): ("gate", "amcl_update_min_d"),
    ("range_model", "amcl_update_min_a_rad"): ("gate", "amcl_update_min_a"),
    ("recovery", "alpha_slow"): ("amcl", "alpha_slow"),
    ("recovery", "alpha_fast"): ("amcl", "alpha_fast"),
}
"""Old ``(section, key)`` -> new ``(section, key)``: AMCL-only settings that sat in shared sections."""


def migrate_deprecated(data: dict[str, Any], path: str | Path | None = None) -> dict[str, Any]:
    """``data`` with every :data:`DEPRECATED_KEYS` setting moved to its new place, one warning line each.

    Giving a setting under both names is an error unless the two values agree.
    """
    moved: dict[str, Any] | None = None
    for (old_section, old_key), (new_section, new_key) in DEPRECATED_KEYS.items():
        section = data.get(old_section)
        if not isinstance(section, dict) or old_key not in section:
            continue
        if moved is None:
            moved = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
        value = moved[old_section].pop(old_key)
        target = moved.setdefault(new_section, {})
        if not isinstance(target, dict):
            raise ConfigError(f"'{new_section}' must be a mapping of settings", path=path)
        if new_key in target and target[new_key] != value:
            raise ConfigError(
                f"{old_section}.{old_key} ({value!r}) and {new_section}.{new_key} ({target[new_key]!r}) are one "
                f"setting: keep {new_section}.{new_key} only",
                path=path,
            )
        target[new_key] = value
        where = f"{path}: " if path is not None else ""
        log.warning("%s%s.%s is deprecated, use %s.%s", where, old_section, old_key, new_section, new_key)
    return data if moved is None else moved


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Recursively merge ``override`` into a copy of ``base`` (mappings merge, other values replace)."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _changed(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """The entries of ``new`` that differ from ``old`` (recursively for mappings)."""
    out: dict[str, Any] = {}
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(old.get(key), dict):
            nested = _changed(old[key], value)
            if nested:
                out[key] = nested
        elif old.get(key) != value:
            out[key] = value
    return out


def switch_preset(config: Config, name: str) -> Config:
    """``config`` moved to preset ``name``: every setting in which the two presets differ takes the new
    preset's value, everything else (a user's own overrides: particle counts, encoder, ...) is kept.

    This is how an evaluation runs the paper's operating point beside the recommended one on the same
    user settings.
    """
    changes = _changed(preset(config.preset).to_dict(), preset(name).to_dict())
    try:
        return Config.model_validate(deep_merge(config.to_dict(), changes))
    except ValidationError as error:
        raise ConfigError(f"invalid configuration: {_validation_message(error)}") from None


def _validation_message(error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        parts.append(f"{where}: {item['msg']}")
    return "; ".join(parts)


def preset(name: str, **overrides: Any) -> Config:
    """A named preset (``lab``, ``grocery``, ``paper-lab``, ``paper-grocery``) with optional nested overrides."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset '{name}' (choose from {', '.join(PRESETS)})")
    data = deep_merge(PRESETS[name](), overrides)
    try:
        return Config.model_validate(data)
    except ValidationError as error:
        raise ConfigError(f"invalid configuration: {_validation_message(error)}") from None


def load_config(
    preset_name: str | None = None,
    path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> Config:
    """Resolve ``preset <- YAML file <- overrides``.

    The YAML may name its own ``preset``; an explicit ``preset_name`` wins. Unknown keys are errors.
    """
    file_data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        file_data = migrate_deprecated(read_mapping(path, ConfigError, what="config file", empty_ok=True), path)
    name = preset_name or file_data.get("preset") or "lab"
    if name not in PRESETS:
        raise ConfigError(f"unknown preset '{name}' (choose from {', '.join(PRESETS)})", path=path)
    data = deep_merge(PRESETS[name](), file_data)
    data["preset"] = name
    if overrides:
        data = deep_merge(data, migrate_deprecated(overrides))
    try:
        return Config.model_validate(data)
    except ValidationError as error:
        raise ConfigError(f"invalid configuration: {_validation_message(error)}", path=path) from None


def save_config(config: Config, path: str | Path, *, full: bool = False) -> Path:
    """Write the resolved configuration as YAML, the file that sits beside every result
    (:meth:`Config.result_dict`: the fine-tuning section only with a fine-tuned encoder); ``full``: every
    section (an adapter folder's record of how it was trained)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config.to_dict() if full else config.result_dict(), sort_keys=False))
    return path
