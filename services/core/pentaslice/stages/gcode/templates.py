"""Start/end G-code templates: ``{name}`` placeholders from a fixed set, no expressions."""

from __future__ import annotations

import re
from collections.abc import Mapping

from pentaslice_contracts.errors import SettingsError
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings

TEMPLATE_VARIABLES: tuple[str, ...] = (
    "first_layer_nozzle_temp_c",
    "first_layer_bed_temp_c",
    "nozzle_temp_c",
    "bed_temp_c",
    "bed_x_mm",
    "bed_y_mm",
    "height_mm",
    "layer_count",
    "filament_diameter_mm",
    "nozzle_diameter_mm",
)
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")


def template_names(template: str) -> list[str]:
    """Every placeholder written in ``template``, in order (``{bed_temp_c}`` -> ``bed_temp_c``)."""
    return [m.group(1).strip() for m in _PLACEHOLDER.finditer(template)]


def check_template(template: str, where: str) -> None:
    """Raise ``SettingsError`` if ``template`` uses a name outside ``TEMPLATE_VARIABLES``."""
    unknown = [name for name in template_names(template) if name not in TEMPLATE_VARIABLES]
    if unknown:
        raise SettingsError(
            f"{where} uses unknown template variable '{{{unknown[0]}}}' (templates take plain names, no"
            f" expressions); allowed: {', '.join(TEMPLATE_VARIABLES)}"
        )


def _plain(value: float) -> str:
    return f"{value:.4f}".rstrip("0").rstrip(".")


def template_values(settings: GcodeSettings, profile: PrinterProfile, layer_count: int) -> dict[str, str]:
    """The text each variable stands for; ``height_mm`` is the machine's build height."""
    values: dict[str, float] = {
        "first_layer_nozzle_temp_c": settings.first_layer_nozzle_temp_c,
        "first_layer_bed_temp_c": settings.first_layer_bed_temp_c,
        "nozzle_temp_c": settings.nozzle_temp_c,
        "bed_temp_c": settings.bed_temp_c,
        "bed_x_mm": profile.bed_x_mm,
        "bed_y_mm": profile.bed_y_mm,
        "height_mm": profile.height_mm,
        "layer_count": layer_count,
        "filament_diameter_mm": profile.filament_diameter_mm,
        "nozzle_diameter_mm": profile.nozzle_diameter_mm,
    }
    return {name: _plain(value) for name, value in values.items()}


def render_template(template: str, values: Mapping[str, str], where: str) -> list[str]:
    """``template`` with every placeholder replaced, as lines (no trailing empty line)."""
    check_template(template, where)
    text = _PLACEHOLDER.sub(lambda m: values[m.group(1).strip()], template)
    return text.rstrip("\n").split("\n") if text.strip() else []
