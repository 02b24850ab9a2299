"""Every knob of the simulator, with realistic defaults (documented in ``docs/simulator.md``).

A :class:`SimConfig` holds one domain's world, motion, sensor and simulated-VLM settings;
:func:`default_sim_config` gives the grocery or lab defaults and :func:`load_sim_config` merges a
YAML file of overrides on top. The resolved config is written beside every simulated dataset
(``sim/config.json``), so each number in a dataset can be traced back to its settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from vlmgloc.categories import Domain
from vlmgloc.config import deep_merge
from vlmgloc.errors import ConfigError
from vlmgloc.files import read_mapping
from vlmgloc.odometry import Alphas, OdometryNoise

__all__ = [
    "GroceryWorldConfig",
    "LabWorldConfig",
    "FloorplanConfig",
    "MotionProfile",
    "OdometryDrift",
    "ScanConfig",
    "CameraConfig",
    "VlmNoiseConfig",
    "GroceryVlmConfig",
    "ChangeConfig",
    "DynamicConfig",
    "SimConfig",
    "default_sim_config",
    "load_sim_config",
]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class GroceryWorldConfig(_Section):
    """Store layout: parallel double-sided gondolas of identical geometry between perimeter wall shelves."""

    width_m: float = Field(25.0, gt=5.0, description="outer width (x) of the store")
    height_m: float = Field(13.0, gt=5.0, description="outer depth (y) of the store")
    n_gondolas: int = Field(7, ge=1, description="double-sided shelving units, all identical")
    gondola_depth_m: float = Field(1.2, gt=0.2, description="back-to-back depth of a gondola (two faces)")
    wall_shelf_depth_m: float = Field(0.6, gt=0.1)
    front_zone_m: float = Field(3.6, gt=1.0, description="checkout / entrance area depth at the front")
    back_aisle_m: float = Field(1.8, gt=0.8, description="cross aisle between the gondolas and the back wall")
    shelf_levels: tuple[float, ...] = Field((0.25, 0.65, 1.05, 1.45, 1.8), description="shelf heights (m)")
    block_width_m: tuple[float, float] = Field((0.25, 0.75), description="width range of one product's facings")
    section_length_m: tuple[float, float] = Field((1.8, 3.6), description="length range of one category section")
    n_products: int | None = Field(None, ge=20, description="cap on distinct products (None: one per shelf block)")
    popular_fraction: float = Field(0.08, ge=0.0, le=1.0, description="products stocked in 2-3 places")
    endcaps: bool = Field(True, description="promotion displays on the gondola ends (popular items)")
    gondola_rows: int = Field(
        1, ge=1, description="rows of gondolas front to back, cross aisles of back_aisle_m between"
    )


class LabWorldConfig(_Section):
    """Lab floor: a corridor, rooms to the north, an open plan of identical cubicle blocks to the south."""

    width_m: float = Field(24.0, gt=8.0)
    height_m: float = Field(14.5, gt=8.0)
    corridor_width_m: float = Field(2.0, gt=1.0)
    corridor_y_m: float = Field(7.6, gt=3.0, description="south edge of the corridor")
    n_rooms: int = Field(4, ge=1, description="rooms north of the corridor")
    n_cubicle_blocks: int = Field(4, ge=1, description="blocks of back-to-back cubicle columns")
    cubicles_per_column: int = Field(3, ge=1)
    cubicle_size_m: tuple[float, float] = Field((1.7, 1.6), description="cubicle (x, y) size")
    nameplate_probability: float = Field(0.35, ge=0.0, le=1.0, description="cubicles with a readable name card")
    second_monitor_probability: float = Field(0.45, ge=0.0, le=1.0)


class FloorplanConfig(_Section):
    """A world on a real building map (``simulate --floorplan MAP.yaml``): how objects and waypoints are laid out."""

    resolution_m: float | None = Field(
        None, gt=0.0, description="resample a finer map to cells of this size (None keeps the map's cells)"
    )
    waypoint_clearance_m: float = Field(0.5, gt=0.0, description="waypoints this far from structure and furniture")
    waypoint_spacing_m: float = Field(2.5, gt=0.3, description="least distance between two waypoints")
    edge_length_m: float = Field(6.0, gt=0.5, description="longest straight waypoint edge")
    edge_clearance_m: float = Field(0.3, gt=0.0, description="an edge passes no closer than this to an obstacle")
    min_free_area_m2: float = Field(15.0, gt=0.0, description="least area of the largest connected clear free space")
    look_fraction: float = Field(
        0.5, ge=0.0, le=1.0, description="share of waypoints (most objects near) looked around"
    )
    wall_item_spacing_m: float = Field(1.2, gt=0.2, description="lab: least distance between two wall spots")
    wall_item_fraction: float = Field(0.8, ge=0.0, le=1.0, description="lab: share of wall spots given an item")
    furniture_per_100m2: float = Field(3.0, ge=0.0, description="lab: desk islands and tables per 100 m^2 free")
    rack_min_length_m: float = Field(2.0, gt=0.0, description="grocery: shortest obstacle whose sides are shelves")
    rack_min_elongation: float = Field(2.5, ge=1.0, description="grocery: least length / width of a rack")
    rack_min_depth_m: float = Field(0.2, ge=0.0, description="grocery: thinner obstacles are walls, not racks")


class MotionProfile(_Section):
    """How the platform moves (ground truth): speeds, turn rate, stops, camera panning."""

    speed_mps: float = Field(gt=0.0, description="nominal walking / trotting speed")
    speed_jitter: float = Field(0.15, ge=0.0, lt=1.0, description="relative speed change per segment")
    turn_rate_rps: float = Field(gt=0.0, description="in-place turn rate at corners")
    stop_probability: float = Field(0.15, ge=0.0, le=1.0, description="chance of a pause at a waypoint")
    stop_duration_s: tuple[float, float] = (1.0, 4.0)
    look_around_probability: float = Field(
        0.25, ge=0.0, le=1.0, description="turn to look left and right at a waypoint"
    )
    pan_amplitude_deg: float = Field(0.0, ge=0.0, description="handheld camera: std of heading offset from the path")
    pan_period_s: tuple[float, float] = Field((5.0, 14.0), description="period range of the smooth pan components")
    heading_wobble_deg: float = Field(1.5, ge=0.0, description="gait / hand shake on the heading (white, per frame)")
    lateral_jitter_m: float = Field(0.25, ge=0.0, description="waypoints are moved this much off the centreline")
    clearance_m: float = Field(0.3, ge=0.0, description="path keeps this distance from occupied cells")


class OdometryDrift(OdometryNoise):
    """The odometry model's noise (:class:`vlmgloc.odometry.OdometryNoise`) plus per-sequence systematic errors."""

    alphas: Alphas = (0.05, 0.01, 0.02, 0.005)
    scale_bias_std: float = Field(0.02, ge=0.0, description="per-sequence multiplicative error on distance")
    yaw_bias_std_rad_per_m: float = Field(0.003, ge=0.0, description="per-sequence heading drift per metre")


class ScanConfig(_Section):
    """A planar range scan raycast in the true world (outside of the building blocks)."""

    fov_deg: float = Field(gt=0.0, le=360.0)
    beams: int = Field(ge=2)
    range_min_m: float = Field(ge=0.0)
    range_max_m: float = Field(gt=0.0)
    sigma_m: float = Field(ge=0.0, description="range noise std at 0 m")
    sigma_per_m2: float = Field(0.0, ge=0.0, description="extra std growing with range^2 (depth cameras)")
    dropout: float = Field(ge=0.0, le=1.0, description="chance a beam returns nothing (glass, black surfaces)")


class CameraConfig(_Section):
    """The RGB(-D) camera the VLM sees through (pinhole; fx from the horizontal FOV)."""

    hfov_deg: float = Field(gt=0.0, lt=180.0)
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    max_range_m: float = Field(gt=0.0, description="the paper's visibility range for this domain")
    height_m: float = Field(gt=0.0, description="camera height above the floor")


class VlmNoiseConfig(_Section):
    """The simulated VLM's failure modes. Probabilities are per object sighting unless said otherwise."""

    miss_base: float = Field(0.10, ge=0.0, le=1.0, description="miss rate of a clear, close, centred object")
    miss_at_max_range: float = Field(0.55, ge=0.0, le=1.0, description="extra miss rate at max range (linear in d)")
    miss_at_fov_edge: float = Field(0.30, ge=0.0, le=1.0, description="extra miss rate at the image edge")
    fov_edge_fraction: float = Field(0.15, ge=0.0, le=0.5, description="outer share of the half-FOV counted as edge")
    miss_small_object: float = Field(0.25, ge=0.0, le=1.0, description="extra miss for objects under 0.3 m at >3 m")
    blur_base: float = Field(0.04, ge=0.0, le=1.0, description="chance a frame is motion-blurred when still")
    blur_per_rad_s: float = Field(0.25, ge=0.0, description="added blur chance per rad/s of turn rate")
    blur_per_m_s: float = Field(0.05, ge=0.0, description="added blur chance per m/s of speed")
    blur_conf_factor: tuple[float, float] = Field((0.3, 0.65), description="confidence multiplier on a blurred frame")
    blur_extra_miss: float = Field(0.25, ge=0.0, le=1.0)
    conf_mean: float = Field(0.86, ge=0.0, le=1.0, description="verbalized confidence of a clear detection")
    conf_std: float = Field(0.07, ge=0.0)
    attribute_keep: float = Field(0.75, ge=0.0, le=1.0, description="chance a colour/material word is kept")
    feature_keep: float = Field(0.55, ge=0.0, le=1.0, description="chance a 'with ...' detail is kept (close range)")
    text_read_range_m: float = Field(3.5, gt=0.0, description="printed text is readable up to here")
    text_keep: float = Field(0.8, ge=0.0, le=1.0, description="chance readable text is included")
    text_misread: float = Field(0.12, ge=0.0, le=1.0, description="chance included text has a misread character")
    synonym_probability: float = Field(0.5, ge=0.0, le=1.0, description="chance a word is swapped for a synonym")
    colour_error: float = Field(0.05, ge=0.0, le=1.0, description="chance a colour is reported as a neighbour colour")
    class_confusion: float = Field(0.04, ge=0.0, le=1.0, description="chance the noun is a confusable class")
    perm_mistag: float = Field(0.08, ge=0.0, le=1.0, description="S <-> QS tag swapped")
    dynamic_as_qs: float = Field(0.15, ge=0.0, le=1.0, description="a dynamic object tagged QS instead of D")
    hallucinations_per_frame: float = Field(0.25, ge=0.0, description="Poisson mean of invented objects")
    hallucination_conf: tuple[float, float] = Field((0.25, 0.7))
    depth_kind: Literal["z", "range"] = Field(
        "z", description="depth_m as a depth camera's median box depth (z, along the optical axis) or as range"
    )
    depth_sigma_m: float = Field(0.03, ge=0.0, description="depth_m noise std at 0 m")
    depth_sigma_per_m2: float = Field(0.012, ge=0.0, description="extra std growing with depth^2")
    depth_background: float = Field(0.08, ge=0.0, le=1.0, description="median box depth lands on the background")
    depth_missing: float = Field(0.03, ge=0.0, le=1.0, description="depth_m absent (invalid depth)")
    box_jitter: float = Field(0.06, ge=0.0, description="box edge noise as a fraction of box size")
    max_objects: int = Field(30, ge=1, description="the VLM lists at most this many objects")


class GroceryVlmConfig(_Section):
    """Grocery-only: the shelf detector that proposes crops, and product identification errors."""

    max_crops: int = Field(24, ge=1, description="detector keeps the top-N crops per frame (crop grid size)")
    detector_miss: float = Field(0.12, ge=0.0, le=1.0, description="detector miss rate for a clear product")
    min_crop_px: float = Field(8.0, gt=0.0, description="products narrower than this in the image are not detected")
    blurry_crop_px: float = Field(28.0, gt=0.0, description="crops narrower than this are mostly unreadable")
    blurry_small_crop: float = Field(
        0.65,
        ge=0.0,
        le=1.0,
        description="added is_blurry chance of a crop at min_crop_px (linear to 0 at blurry_crop_px)",
    )
    blurry_clear_crop: float = Field(0.05, ge=0.0, le=1.0, description="is_blurry chance of a large, sharp crop")
    blurry_oblique: float = Field(0.35, ge=0.0, le=1.0, description="added is_blurry chance at 80 deg to the shelf")
    blurry_frame: float = Field(0.85, ge=0.0, le=1.0, description="is_blurry chance in a motion-blurred frame")
    blurry_correct_guess: float = Field(0.35, ge=0.0, le=1.0, description="a blurry crop's guess is still right")
    misidentify: float = Field(0.07, ge=0.0, le=1.0, description="a sharp crop read as a sibling product")
    brand_missing: float = Field(0.08, ge=0.0, le=1.0, description="brand null though the product is known")
    category_error: float = Field(0.08, ge=0.0, le=1.0, description="a neighbouring category reported")
    exact_name: float = Field(0.45, ge=0.0, le=1.0, description="the package name read verbatim")
    false_crops_per_frame: float = Field(0.4, ge=0.0, description="Poisson mean of price tags / signs / empty slots")


class ChangeConfig(_Section):
    """The month-later change applied to quasi-static objects before test recording (static stays)."""

    move_fraction: float = Field(0.18, ge=0.0, le=1.0, description="movable quasi-static objects moved")
    remove_fraction: float = Field(0.06, ge=0.0, le=1.0)
    add_fraction: float = Field(0.08, ge=0.0, le=1.0, description="new objects, as a share of movable ones")
    state_change_fraction: float = Field(0.2, ge=0.0, le=1.0, description="whiteboard text, monitor screen, door state")
    movable_classes: tuple[str, ...] = (
        "bike",
        "whiteboard",
        "robot",
        "computer",
        "monitor",
        "chair",
        "box",
        "cart",
        "plant",
        "bin",
        "product",
    )


class DynamicConfig(_Section):
    """Transient things re-drawn for every sequence: people walking, carts, a jacket on a chair."""

    people: tuple[int, int] = Field((1, 4), description="range of people walking around per sequence")
    person_radius_m: float = Field(0.25, gt=0.0)
    person_speed_mps: float = Field(0.9, gt=0.0)
    carts: tuple[int, int] = Field((0, 3), description="parked carts (lab utility carts / grocery trolleys)")
    clutter_per_100m2: float = Field(2.0, ge=0.0, description="jackets, backpacks, mugs, bags per 100 m^2")


class KidnapConfig(_Section):
    """Kidnapped-robot test trajectories (``simulate --kidnap``): carried away unseen by odometry."""

    after_s: tuple[float, float] = Field((60.0, 90.0), description="the robot is carried away after this long")
    min_distance_m: float = Field(8.0, gt=0.0, description="it lands at least this far from where it was")
    tail_s: float = Field(60.0, gt=0.0, description="then drives on for this long")
    max_tries: int = Field(40, ge=1, description="draws of a landing trajectory before giving up")


class SimConfig(_Section):
    """One domain's simulator settings."""

    domain: Domain
    frame_rate_hz: float = Field(5.0, gt=0.0)
    test_duration_s: tuple[float, float] = Field((60.0, 120.0), description="length range of a test chunk")
    kidnap: KidnapConfig = Field(default_factory=KidnapConfig)
    mapping_look_around: bool = Field(True, description="mapping turns to look at every waypoint")
    mapping_motion: MotionProfile
    test_motion: MotionProfile
    camera: CameraConfig
    scan: ScanConfig
    odometry: OdometryDrift
    vlm: VlmNoiseConfig = Field(default_factory=VlmNoiseConfig)
    grocery_vlm: GroceryVlmConfig = Field(default_factory=GroceryVlmConfig)
    dynamics: DynamicConfig = Field(default_factory=DynamicConfig)
    change: ChangeConfig = Field(default_factory=ChangeConfig)
    grocery: GroceryWorldConfig = Field(default_factory=GroceryWorldConfig)
    lab: LabWorldConfig = Field(default_factory=LabWorldConfig)
    floorplan: FloorplanConfig = Field(default_factory=FloorplanConfig)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


def _lab_defaults() -> dict[str, Any]:
    return {
        "domain": "lab",
        "mapping_motion": {
            "speed_mps": 0.5,
            "turn_rate_rps": 0.6,
            "stop_probability": 0.0,
            "look_around_probability": 1.0,
            "heading_wobble_deg": 1.5,
        },
        "test_motion": {
            "speed_mps": 0.5,
            "turn_rate_rps": 0.6,
            "stop_probability": 0.15,
            "look_around_probability": 0.25,
            "heading_wobble_deg": 1.5,
        },
        "camera": {"hfov_deg": 80.5, "width": 640, "height": 480, "max_range_m": 10.0, "height_m": 0.45},
        "scan": {
            "fov_deg": 360.0,
            "beams": 180,
            "range_min_m": 0.3,
            "range_max_m": 30.0,
            "sigma_m": 0.03,
            "sigma_per_m2": 0.0,
            "dropout": 0.02,
        },
        "odometry": {"alphas": [0.06, 0.015, 0.03, 0.008], "scale_bias_std": 0.03, "yaw_bias_std_rad_per_m": 0.005},
        "vlm": {"blur_per_rad_s": 0.25, "text_read_range_m": 3.5},
        "dynamics": {"people": [1, 3], "carts": [0, 2], "clutter_per_100m2": 2.5},
    }


def _grocery_defaults() -> dict[str, Any]:
    return {
        "domain": "grocery",
        "mapping_motion": {
            "speed_mps": 0.7,
            "turn_rate_rps": 1.0,
            "stop_probability": 0.0,
            "look_around_probability": 0.0,
            "pan_amplitude_deg": 40.0,
            "pan_period_s": [5.0, 12.0],
            "heading_wobble_deg": 2.0,
        },
        "test_motion": {
            "speed_mps": 1.0,
            "turn_rate_rps": 1.2,
            "stop_probability": 0.2,
            "look_around_probability": 0.3,
            "pan_amplitude_deg": 30.0,
            "pan_period_s": [5.0, 14.0],
            "heading_wobble_deg": 2.0,
        },
        "camera": {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 6.0, "height_m": 1.4},
        "scan": {
            "fov_deg": 60.0,
            "beams": 64,
            "range_min_m": 0.2,
            "range_max_m": 5.0,
            "sigma_m": 0.02,
            "sigma_per_m2": 0.01,
            "dropout": 0.05,
        },
        "odometry": {"alphas": [0.03, 0.005, 0.01, 0.003], "scale_bias_std": 0.015, "yaw_bias_std_rad_per_m": 0.002},
        "vlm": {"blur_base": 0.05, "blur_per_rad_s": 0.2, "blur_per_m_s": 0.05, "text_read_range_m": 2.5},
        "dynamics": {"people": [2, 5], "carts": [1, 3], "clutter_per_100m2": 0.0},
    }


_DEFAULTS = {"lab": _lab_defaults, "grocery": _grocery_defaults}


def _validate(data: dict[str, Any], path: str | Path | None = None) -> SimConfig:
    try:
        return SimConfig.model_validate(data)
    except ValidationError as error:
        parts = [f"{'.'.join(str(p) for p in e['loc']) or '(top level)'}: {e['msg']}" for e in error.errors()]
        raise ConfigError(f"invalid simulator config: {'; '.join(parts)}", path=path) from None


def default_sim_config(domain: str, **overrides: Any) -> SimConfig:
    """The realistic defaults for ``lab`` or ``grocery``, with optional nested overrides."""
    if domain not in _DEFAULTS:
        raise ConfigError(f"unknown simulator domain '{domain}' (choose lab or grocery)")
    return _validate(deep_merge(_DEFAULTS[domain](), overrides))


def load_sim_config(domain: str, path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> SimConfig:
    """Defaults for ``domain`` <- a YAML file of overrides <- ``overrides``."""
    if domain not in _DEFAULTS:
        raise ConfigError(f"unknown simulator domain '{domain}' (choose lab or grocery)")
    data = _DEFAULTS[domain]()
    if path is not None:
        path = Path(path)
        loaded = read_mapping(path, ConfigError, what="simulator config file", empty_ok=True)
        if loaded.get("domain", domain) != domain:
            raise ConfigError(f"config is for domain '{loaded['domain']}', not '{domain}'", path=path)
        data = deep_merge(data, loaded)
    if overrides:
        data = deep_merge(data, overrides)
    data["domain"] = domain
    return _validate(data, path)
