"""Every user-facing option, defined once: type, unit (in the name), bounds, default, description.

Options are grouped by the pipeline stage that reads them, so a stage receives only its own group.
Keys are addressed as ``group.option`` (``slice.layer_height_mm``); a bare option name is accepted
when it is unique across groups.
"""

from __future__ import annotations

import difflib
import json
from importlib import resources
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pentaslice_contracts.errors import SettingsError


class _Group(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


class LoadSettings(_Group):
    """Read by ``load_model``: how the input files become one placed mesh."""

    units: Literal["mm", "in", "m"] = Field("mm", description="Unit the input file is written in.")
    scale_ratio: float = Field(1.0, gt=0.0, le=1000.0, description="Uniform scale applied after unit conversion.")
    arrange_spacing_mm: float = Field(
        5.0, ge=0.0, le=100.0, description="Gap between parts when several inputs are arranged side by side."
    )


class SliceSettings(_Group):
    """Read by ``slice_layers``: where the layers are and which contour each layer keeps."""

    layer_height_mm: float = Field(0.2, ge=0.02, le=1.0, description="Height of every layer after the first.")
    first_layer_height_mm: float = Field(0.2, ge=0.02, le=1.0, description="Height of the first layer.")
    adaptive_layers: bool = Field(False, description="Vary layer height with the surface slope (cusp-height bound).")
    adaptive_min_height_mm: float = Field(0.08, ge=0.02, le=1.0, description="Thinnest adaptive layer.")
    adaptive_max_height_mm: float = Field(0.3, ge=0.02, le=1.0, description="Thickest adaptive layer.")
    adaptive_cusp_height_mm: float = Field(
        0.05, ge=0.001, le=1.0, description="Largest staircase (cusp) height allowed on sloped surfaces."
    )
    contour_mode: Literal["mid", "inside", "outside"] = Field(
        "mid",
        description="Section at mid-layer, the intersection (undersize) or union (oversize) of the"
        " sections at the layer's bottom and top.",
    )
    gap_close_mm: float = Field(
        2.0, ge=0.0, le=20.0, description="Largest gap in a section that is closed to repair an open mesh."
    )

    @model_validator(mode="after")
    def _adaptive_bounds(self) -> SliceSettings:
        if self.adaptive_min_height_mm > self.adaptive_max_height_mm:
            raise ValueError(
                f"adaptive_min_height_mm ({self.adaptive_min_height_mm}) must not exceed"
                f" adaptive_max_height_mm ({self.adaptive_max_height_mm})"
            )
        return self


InfillPattern = Literal["rectilinear", "grid", "triangles", "concentric", "staggered"]


class PathSettings(_Group):
    """Read by ``plan_paths``: walls, skins, infill and travel."""

    line_width_mm: float = Field(0.4, ge=0.1, le=2.0, description="Extrusion line width.")
    first_layer_line_width_mm: float = Field(0.4, ge=0.1, le=2.0, description="Line width on the first layer.")
    wall_count: int = Field(2, ge=0, le=50, description="Number of perimeters.")
    outer_wall_first: bool = Field(False, description="Print the outer wall before the inner ones.")
    seam: Literal["aligned", "nearest", "rear"] = Field("aligned", description="Where each wall loop starts.")
    gap_fill: bool = Field(True, description="Fill regions too thin for a wall with single lines.")
    top_layers: int = Field(4, ge=0, le=100, description="Solid layers under a top surface.")
    bottom_layers: int = Field(4, ge=0, le=100, description="Solid layers over a bottom surface.")
    skin_anchor_mm: float = Field(
        2.0,
        ge=0.0,
        le=20.0,
        description="How far top and bottom skins reach into the sparse infill beside them, to anchor their"
        " edges and thicken shells on slopes (PrusaSlicer: 3 mm, Cura: about a wall thickness).",
    )
    skin_edge_support_layers: int = Field(
        0,
        ge=0,
        le=10,
        description="Infill layers under a skin's edge that trace it, so the ends of skin lines reaching past"
        " the skin below (on a sloped top) land on a line rather than on an open infill cell (Cura's Skin Edge"
        " Support Layers). 0: off.",
    )
    skin_angle_deg: float = Field(45.0, ge=-180.0, le=180.0, description="Direction of solid skin lines.")
    infill_pattern: InfillPattern = Field("rectilinear", description="Sparse infill pattern.")
    infill_density_ratio: float = Field(0.2, ge=0.0, le=1.0, description="Sparse infill density, 0..1.")
    infill_angle_deg: float = Field(45.0, ge=-180.0, le=180.0, description="Direction of sparse infill lines.")
    infill_wall_overlap_ratio: float = Field(
        0.1,
        ge=-1.0,
        le=1.0,
        description="Overlap of infill and skin into the innermost wall, as a part of a line width.",
    )
    retract_min_travel_mm: float = Field(2.0, ge=0.0, le=100.0, description="Retract on travel longer than this.")
    retract_on_wall_crossing: bool = Field(True, description="Retract on any travel that crosses a wall.")
    z_hop_mm: float = Field(0.0, ge=0.0, le=10.0, description="Lift the nozzle by this much on retracted travel.")
    min_feature_mm: float = Field(
        0.05, ge=0.0, le=5.0, description="Paths and regions narrower than this are dropped as noise."
    )


class GcodeSettings(_Group):
    """Read by ``write_gcode``: speeds, temperatures, retraction, cooling and output format."""

    print_speed_mm_s: float = Field(50.0, gt=0.0, le=1000.0, description="Speed of extruding moves.")
    outer_wall_speed_mm_s: float = Field(50.0, gt=0.0, le=1000.0, description="Speed of the outer wall.")
    inner_wall_speed_mm_s: float = Field(50.0, gt=0.0, le=1000.0, description="Speed of inner walls.")
    skin_speed_mm_s: float = Field(50.0, gt=0.0, le=1000.0, description="Speed of top and bottom skins.")
    infill_speed_mm_s: float = Field(50.0, gt=0.0, le=1000.0, description="Speed of sparse infill.")
    travel_speed_mm_s: float = Field(150.0, gt=0.0, le=1000.0, description="Speed of travel moves.")
    first_layer_speed_mm_s: float = Field(25.0, gt=0.0, le=1000.0, description="Speed of every move on layer 1.")
    nozzle_temp_c: float = Field(210.0, ge=0.0, le=450.0, description="Nozzle temperature.")
    first_layer_nozzle_temp_c: float = Field(210.0, ge=0.0, le=450.0, description="Nozzle temperature on layer 1.")
    bed_temp_c: float = Field(60.0, ge=0.0, le=150.0, description="Bed temperature.")
    first_layer_bed_temp_c: float = Field(60.0, ge=0.0, le=150.0, description="Bed temperature on layer 1.")
    fan_ratio: float = Field(1.0, ge=0.0, le=1.0, description="Part-cooling fan speed, 0..1.")
    fan_start_layer: int = Field(2, ge=1, le=1000, description="First layer (1-based) with the fan on.")
    retract_length_mm: float = Field(1.0, ge=0.0, le=20.0, description="Filament pulled back on retraction.")
    retract_speed_mm_s: float = Field(35.0, gt=0.0, le=200.0, description="Retraction and prime speed.")
    min_layer_time_s: float = Field(5.0, ge=0.0, le=600.0, description="Slow down layers faster than this.")
    min_print_speed_mm_s: float = Field(10.0, gt=0.0, le=1000.0, description="Slowdown never goes below this.")
    extrusion_multiplier_ratio: float = Field(1.0, gt=0.0, le=3.0, description="Scales every extrusion.")
    filament_density_g_cm3: float = Field(1.24, gt=0.0, le=25.0, description="Filament density for the mass estimate.")
    relative_e: bool = Field(True, description="Relative extrusion (M83); absolute (M82) otherwise.")
    arc_fitting: bool = Field(False, description="Replace runs of points on a circle by G2/G3 arcs.")
    arc_tolerance_mm: float = Field(0.02, ge=0.001, le=1.0, description="Largest deviation of a fitted arc.")
    decimal_places: int = Field(3, ge=1, le=6, description="Decimals written for X, Y and Z.")


OrientPreset = Literal["min-support", "fastest", "best-surface", "strongest"]
ORIENT_OBJECTIVES = ("support", "contact", "time", "height", "surface", "stability", "strength")
"""The objective names ``orient.weights`` may weigh (see ``pentaslice orient --help``)."""


class OrientSettings(_Group):
    """Read by ``choose_orientation``: which build direction each part is printed in, and how the
    parts are then placed on the bed."""

    mode: Literal["auto", "none"] = Field(
        "auto",
        description="auto: choose each part's build direction by the preset; none: keep the file's orientation"
        " (orient.rotate_deg still applies).",
    )
    rotate_deg: tuple[float, float, float] | None = Field(
        None,
        description="Turn each part by hand about X, then Y, then Z (degrees); replaces the automatic choice.",
    )
    preset: OrientPreset = Field(
        "min-support", description="Which objectives the choice favours; orient.weights replaces it when given."
    )
    directions: Literal[42, 162, 642] = Field(
        162, description="Uniform candidate directions (icosahedron subdivision) before refinement."
    )
    hull_faces: int = Field(
        16, ge=0, le=200, description="Largest flat faces of the convex hull whose normals are also tried."
    )
    refine: bool = Field(True, description="Refine around the best few candidates with finer steps.")
    load_direction: tuple[float, float, float] | None = Field(
        None, description="Main load direction in the input's frame; layers crossing it are penalised."
    )
    weights: dict[str, float] | None = Field(
        None, description=f"Custom weights of the normalised objectives ({', '.join(ORIENT_OBJECTIVES)})."
    )
    ray_grid_cells: int = Field(
        128, ge=16, le=1024, description="Rays across the part's bounding-sphere diameter for the support ray cast."
    )
    min_stability_ratio: float = Field(
        0.0,
        ge=-1.0,
        le=1.0,
        description="Orientations whose centre of mass lies less far inside the bed contact than this are refused.",
    )
    layer_overhead_s: float = Field(
        3.0, ge=0.0, le=600.0, description="Time estimate: fixed time per layer (travel, layer change, cooling)."
    )
    volumetric_flow_mm3_s: float = Field(
        8.0, gt=0.0, le=200.0, description="Time estimate: mean extrusion rate of part and support."
    )
    support_density_ratio: float = Field(
        0.15, ge=0.0, le=1.0, description="Time estimate: share of the support volume that is extruded."
    )

    @field_validator("rotate_deg")
    @classmethod
    def _finite_rotation(cls, value: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if value is not None and any(not -3600.0 <= c <= 3600.0 for c in value):
            raise ValueError("rotate_deg takes three angles between -3600 and 3600 degrees")
        return value

    @field_validator("load_direction")
    @classmethod
    def _nonzero_load(cls, value: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if value is not None and sum(c * c for c in value) < 1e-12:
            raise ValueError("load_direction must not be the zero vector")
        return value

    @field_validator("weights")
    @classmethod
    def _known_weights(cls, value: dict[str, float] | None) -> dict[str, float] | None:
        if value is None:
            return None
        unknown = sorted(set(value) - set(ORIENT_OBJECTIVES))
        if unknown:
            raise ValueError(f"unknown objective {', '.join(unknown)}; valid: {', '.join(ORIENT_OBJECTIVES)}")
        if any(not 0.0 <= w <= 1e6 for w in value.values()) or not any(value.values()):
            raise ValueError("weights must be between 0 and 1e6, and not all 0")
        return value


SupportMode = Literal["none", "buildplate", "everywhere"]
SupportStyle = Literal["lines", "grid", "columns", "tree"]


class SupportSettings(_Group):
    """Read by ``plan_supports``, and by slicing and paths for the support it planned."""

    mode: SupportMode = Field(
        "everywhere",
        description="none: no support; buildplate: only support that stands on the bed; everywhere: also"
        " support standing on the part.",
    )
    style: SupportStyle = Field(
        "lines",
        description="lines: zigzag lines; grid: lines both ways; columns: pillars on a lattice; tree: branches"
        " that merge towards the bed and avoid the part.",
    )
    overhang_angle_deg: float = Field(
        45.0,
        ge=1.0,
        le=89.0,
        description="Downward faces tilted more than this from vertical need support (also used by orientation).",
    )
    bridge_max_mm: float = Field(
        10.0,
        ge=0.0,
        le=100.0,
        description="Flat spans anchored on both sides up to this length are bridged and get no support.",
    )
    xy_gap_mm: float = Field(0.6, ge=0.0, le=10.0, description="Horizontal gap between support and the part.")
    horizontal_expansion_mm: float = Field(
        0.0,
        ge=0.0,
        le=5.0,
        description="Grow the support regions under the overhangs by this much where the part leaves room"
        " (still xy_gap_mm from it), so the part's free edges rest on support reaching past them rather than"
        " on a line right under them: the whole support of the lines, grid and columns styles, the roofs of"
        " the tree style (not its branches). Cura's Support Horizontal Expansion.",
    )
    z_gap_mm: float = Field(
        0.2, ge=0.0, le=2.0, description="Vertical gap between the top of the support and the part above it."
    )
    line_spacing_mm: float = Field(2.5, ge=0.5, le=20.0, description="Distance between support body lines.")
    pattern_angle_deg: float = Field(0.0, ge=-180.0, le=180.0, description="Direction of support body lines.")
    outline: bool = Field(
        True,
        description="Lines and grid styles: print a loop round every support region, so the part's edges over"
        " the support rest on it.",
    )
    interface_layers: int = Field(2, ge=0, le=20, description="Dense layers at the top of the support, under the part.")
    interface_spacing_mm: float = Field(
        0.6, ge=0.2, le=10.0, description="Distance between lines of the interface layers."
    )
    column_size_mm: float = Field(2.0, ge=0.5, le=20.0, description="Columns style: width of each square pillar.")
    column_pitch_mm: float = Field(
        4.0, ge=1.0, le=50.0, description="Columns style: distance between pillar centres on the lattice."
    )
    tree_branch_angle_deg: float = Field(
        40.0, ge=0.0, le=75.0, description="Tree style: steepest lean of a branch from vertical."
    )
    tree_tip_diameter_mm: float = Field(
        1.0, ge=0.4, le=10.0, description="Tree style: diameter of a branch where it touches the part."
    )
    tree_tip_spacing_mm: float = Field(
        2.5, ge=0.5, le=20.0, description="Tree style: distance between branch tips under an overhang."
    )
    tree_max_diameter_mm: float = Field(
        8.0, ge=0.5, le=50.0, description="Tree style: thickest a trunk grows as branches merge."
    )
    resolution_mm: float = Field(
        0.4, ge=0.05, le=5.0, description="Spacing of the ray grid that finds where support is needed."
    )

    @model_validator(mode="after")
    def _column_fit(self) -> SupportSettings:
        if self.column_size_mm >= self.column_pitch_mm:
            raise ValueError(
                f"column_size_mm ({self.column_size_mm}) must be smaller than column_pitch_mm ({self.column_pitch_mm})"
            )
        if self.tree_tip_diameter_mm > self.tree_max_diameter_mm:
            raise ValueError(
                f"tree_tip_diameter_mm ({self.tree_tip_diameter_mm}) must not exceed tree_max_diameter_mm"
                f" ({self.tree_max_diameter_mm})"
            )
        return self


class FiveAxisSettings(_Group):
    """Read by ``segment_branches`` and the five-axis slicing, path and G-code strategies."""

    sample_points: int = Field(
        100_000, ge=2_000, le=2_000_000, description="Surface samples taken from a mesh to segment it."
    )
    min_points: int = Field(
        2_000, ge=100, le=1_000_000, description="A point cloud with fewer points than this is refused."
    )
    normal_neighbours: int = Field(
        16, ge=4, le=200, description="Neighbours whose PCA plane gives a point's normal when the cloud has none."
    )
    outlier_neighbours: int = Field(
        16, ge=2, le=200, description="Neighbours whose mean distance decides whether a point is an outlier."
    )
    outlier_std_ratio: float = Field(
        2.5,
        ge=0.5,
        le=20.0,
        description="Points whose mean neighbour distance exceeds the mean by this many deviations are dropped.",
    )
    voxel_resolution_mm: float | None = Field(
        None,
        gt=0.0,
        le=50.0,
        description="Octree leaf size; None scales it with the part (1/100 of its diagonal).",
    )
    seed_resolution_mm: float | None = Field(
        None,
        gt=0.0,
        le=200.0,
        description="Supervoxel seed spacing; None scales it with the part (1/25 of its diagonal).",
    )
    spatial_weight: float = Field(1.0, ge=0.0, le=10.0, description="Supervoxel distance: weight of position (w_s).")
    normal_weight: float = Field(4.0, ge=0.0, le=10.0, description="Supervoxel distance: weight of normals (w_n).")
    tilt_limit_deg: float = Field(
        45.0,
        ge=0.0,
        le=90.0,
        description="Largest tilt of a segmentation plane's normal from its parent's build direction.",
    )
    skeleton_turn_deg: float = Field(
        45.0,
        ge=5.0,
        le=90.0,
        description="Split again where the skeleton turns further than this from the component's build direction.",
    )
    overhang_angle_deg: float = Field(
        45.0, ge=1.0, le=89.0, description="Surface tilted further than this from its component's direction overhangs."
    )
    safe_lift_mm: float = Field(
        5.0, ge=0.0, le=100.0, description="Clearance above the part when the table turns between components."
    )
    collision_clearance_mm: float = Field(
        0.5, ge=0.0, le=20.0, description="Distance the nozzle body keeps from printed material and the table."
    )
    baseline: bool = Field(
        True, description="Also slice the part 3-axis with supports and report the savings against it."
    )


class Settings(_Group):
    """All settings, one group per stage that reads them."""

    load: LoadSettings = LoadSettings()
    slice: SliceSettings = SliceSettings()
    path: PathSettings = PathSettings()
    gcode: GcodeSettings = GcodeSettings()
    orient: OrientSettings = OrientSettings()
    support: SupportSettings = SupportSettings()
    fiveaxis: FiveAxisSettings = FiveAxisSettings()


GROUPS: dict[str, type[_Group]] = {
    "load": LoadSettings,
    "slice": SliceSettings,
    "path": PathSettings,
    "gcode": GcodeSettings,
    "orient": OrientSettings,
    "support": SupportSettings,
    "fiveaxis": FiveAxisSettings,
}


def all_keys() -> list[str]:
    """Every valid ``group.option`` key."""
    return [f"{g}.{name}" for g, model in GROUPS.items() for name in model.model_fields]


def _resolve_key(key: str) -> tuple[str, str]:
    valid = all_keys()
    if key in valid:
        group, name = key.split(".", 1)
        return group, name
    owners = [k for k in valid if k.split(".", 1)[1] == key]
    if len(owners) == 1:
        group, name = owners[0].split(".", 1)
        return group, name
    bare = {k.split(".", 1)[1] for k in valid}
    close = difflib.get_close_matches(key, valid + sorted(bare), n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else "; `pentaslice settings` lists them"
    raise SettingsError(f"unknown setting '{key}'{hint}")


def _describe_bounds(model: type[_Group], name: str) -> str:
    field = model.model_fields[name]
    parts = []
    for meta in field.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            value = getattr(meta, attr, None)
            if value is not None:
                parts.append(f"{sym} {value}")
    return " and ".join(parts)


def _validation_reason(exc: ValidationError, group: str) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    key = f"{group}.{loc}" if loc else group
    model = GROUPS[group]
    name = str(err["loc"][0]) if err["loc"] else ""
    bounds = _describe_bounds(model, name) if name in model.model_fields else ""
    allowed = f" (allowed: {bounds})" if bounds else ""
    return f"setting '{key}': {err['msg']}, got {err.get('input')!r}{allowed}"


def _parse_value(raw: Any) -> Any:
    if not isinstance(raw, str):
        return raw
    text = raw.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(settings: Settings, overrides: dict[str, Any]) -> Settings:
    """Return a copy of ``settings`` with ``overrides`` (``group.option`` -> value) applied.

    String values are read as JSON where they parse (``0.1``, ``true``), else as plain strings.
    Raises ``SettingsError`` naming the key, the problem and the allowed range.
    """
    changes: dict[str, dict[str, Any]] = {}
    for key, raw in overrides.items():
        group, name = _resolve_key(key)
        changes.setdefault(group, {})[name] = _parse_value(raw)
    updated: dict[str, _Group] = {}
    for group, values in changes.items():
        current = getattr(settings, group).model_dump()
        current.update(values)
        try:
            updated[group] = GROUPS[group].model_validate(current)
        except ValidationError as exc:
            raise SettingsError(_validation_reason(exc, group)) from None
    return settings.model_copy(update=updated)


def flatten_settings(data: dict[str, Any]) -> dict[str, Any]:
    """``{group: {option: value}}`` (or already flat ``{group.option: value}``) -> flat overrides."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict) and key in GROUPS:
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    return flat


def settings_schema() -> dict[str, Any]:
    """JSON schema of every settings group (served by the API, printed by the CLI)."""
    return Settings.model_json_schema()


def preset_names() -> list[str]:
    files = resources.files("pentaslice_contracts").joinpath("presets").iterdir()
    return sorted(f.name.removesuffix(".json") for f in files if f.name.endswith(".json"))


def preset(name: str) -> dict[str, Any]:
    """The flat overrides of a built-in preset (``bench-baseline``...)."""
    if name not in preset_names():
        raise SettingsError(f"unknown preset '{name}'; built-in presets: {', '.join(preset_names())}")
    text = resources.files("pentaslice_contracts").joinpath("presets", f"{name}.json").read_text()
    data: dict[str, Any] = json.loads(text)
    data.pop("description", None)
    return data
