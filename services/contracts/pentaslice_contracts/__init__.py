"""Pentaslice contracts: the typed vocabulary every part of Pentaslice shares.

Only pydantic and the standard library live here, so the API and the printer agent can import it
without the geometry stack.
"""

from pentaslice_contracts.errors import (
    InputError,
    MeshError,
    PentasliceError,
    SettingsError,
)
from pentaslice_contracts.formats import sniff_format
from pentaslice_contracts.jobs import JobEvent, JobRecord, JobStatus, task_name
from pentaslice_contracts.profiles import PrinterProfile, builtin_profiles, load_profile
from pentaslice_contracts.settings import (
    FiveAxisSettings,
    GcodeSettings,
    LoadSettings,
    OrientSettings,
    PathSettings,
    Settings,
    SliceSettings,
    SupportSettings,
    apply_overrides,
    preset,
    preset_names,
    settings_schema,
)

__all__ = [
    "FiveAxisSettings",
    "GcodeSettings",
    "InputError",
    "JobEvent",
    "JobRecord",
    "JobStatus",
    "LoadSettings",
    "MeshError",
    "OrientSettings",
    "PathSettings",
    "PentasliceError",
    "PrinterProfile",
    "Settings",
    "SettingsError",
    "SliceSettings",
    "SupportSettings",
    "apply_overrides",
    "builtin_profiles",
    "load_profile",
    "preset",
    "preset_names",
    "settings_schema",
    "sniff_format",
    "task_name",
]
