"""Checks of the upload form (settings, printer, mode, file format) that answer 415 or 422 problems."""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Mapping
from difflib import get_close_matches
from typing import Any

from pentaslice_api.problems import FieldProblem, ProblemError
from pentaslice_contracts import PrinterProfile, Settings, SettingsError, apply_overrides, sniff_format
from pentaslice_contracts.errors import InputError
from pentaslice_contracts.formats import MESH_FORMATS
from pentaslice_contracts.jobs import STAGES_BY_MODE
from pentaslice_contracts.settings import all_keys, flatten_settings

MODES = ("planar", "five-axis", "orient")
"""orient: the orientation preview (ingest and orient only, no G-code), for the upload page."""
_KEY_IN_REASON = re.compile(r"setting '([^']*)'")
_ALLOWED_IN_REASON = re.compile(r"\(allowed: ([^)]*)\)\s*$")
_CLI_HINT = "`pentaslice settings` lists them"
_API_HINT = "GET /v1/settings/schema lists them"


def _settings_problem(errors: list[FieldProblem]) -> ProblemError:
    detail = "; ".join(error.message for error in errors)
    return ProblemError(422, detail, kind="invalid-settings", title="Invalid settings", errors=errors)


def _field_problem(error: SettingsError, fallback_key: str) -> FieldProblem:
    reason = error.reason.replace(_CLI_HINT, _API_HINT)
    key_match = _KEY_IN_REASON.search(reason)
    allowed = _ALLOWED_IN_REASON.search(reason)
    key = key_match.group(1) if key_match else fallback_key
    return FieldProblem(field=f"settings.{key}", message=reason, allowed=allowed.group(1) if allowed else None)


def full_key(key: str) -> str:
    """``group.option`` of a key given as ``group.option`` or a unique bare option name."""
    keys = all_keys()
    if key in keys:
        return key
    owners = [k for k in keys if k.split(".", 1)[1] == key]
    return owners[0] if len(owners) == 1 else key


def parse_settings(raw: str) -> dict[str, Any]:
    """The validated overrides of a ``settings`` form field, as flat ``group.option`` -> value.

    Accepts ``{"slice": {"layer_height_mm": 0.1}}``, ``{"slice.layer_height_mm": 0.1}`` or
    ``{"layer_height_mm": 0.1}``. Every bad key is reported, not only the first.
    """
    if not raw.strip():
        return {}
    try:
        data = json.loads(raw)
    except json.JSONDecodeError as exc:
        message = f"settings is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        raise _settings_problem([FieldProblem(field="settings", message=message)]) from None
    except RecursionError:
        message = "settings is nested too deeply"
        raise _settings_problem([FieldProblem(field="settings", message=message)]) from None
    if not isinstance(data, dict):
        message = 'settings must be a JSON object such as {"slice": {"layer_height_mm": 0.1}}'
        raise _settings_problem([FieldProblem(field="settings", message=message)])
    flat = flatten_settings(data)
    errors = []
    for key, value in flat.items():
        try:
            apply_overrides(Settings(), {key: value})
        except SettingsError as exc:
            errors.append(_field_problem(exc, key))
    if errors:
        raise _settings_problem(errors)
    try:
        settings = apply_overrides(Settings(), flat)  # rules across options (adaptive min <= max)
    except SettingsError as exc:
        raise _settings_problem([_field_problem(exc, "")]) from None
    resolved: dict[str, Any] = {}
    for key in flat:
        group, name = full_key(key).split(".", 1)
        resolved[f"{group}.{name}"] = getattr(getattr(settings, group), name)
    return resolved


def check_mode_printer(mode: str, printer: str, profiles: Mapping[str, PrinterProfile]) -> None:
    """422 for five-axis mode on a printer whose table cannot tilt and turn (the job would only fail later)."""
    kinematics = profiles[printer].kinematics
    if mode == "five-axis" and kinematics != "xyzac-trt":
        five = [name for name, p in profiles.items() if p.kinematics == "xyzac-trt"]
        message = (
            f"mode 'five-axis' needs a printer whose table tilts and turns; '{printer}' is {kinematics}"
            f" (five-axis printers: {', '.join(five) or 'none'})"
        )
        raise ProblemError(
            422, message, kind="mode-needs-five-axis-printer", errors=[FieldProblem(field="printer", message=message)]
        )


def check_printer(name: str, profiles: Mapping[str, PrinterProfile]) -> str:
    """A built-in printer profile name (never a path: the API does not read server files)."""
    name = name.strip()
    if name in profiles:
        return name
    close = get_close_matches(name, list(profiles), n=3)
    hint = f"did you mean {', '.join(close)}?" if close else "GET /v1/profiles lists them"
    message = f"unknown printer '{name}'; {hint}"
    raise ProblemError(
        422,
        message,
        kind="unknown-printer",
        errors=[FieldProblem(field="printer", message=message, allowed=", ".join(profiles))],
    )


def check_mode(mode: str) -> str:
    mode = mode.strip()
    if mode in STAGES_BY_MODE:
        return mode
    if mode in MODES:
        message = f"mode '{mode}' is not available yet (it lands with issue 5); use mode 'planar'"
        kind = "mode-not-available"
    else:
        message = f"unknown mode '{mode}'"
        kind = "invalid-form"
    raise ProblemError(
        422, message, kind=kind, errors=[FieldProblem(field="mode", message=message, allowed=", ".join(STAGES_BY_MODE))]
    )


def sniff(filename: str, head: bytes) -> str:
    """The format of an upload from its name and first bytes; 415 for what is no mesh or point cloud."""
    try:
        return sniff_format(filename, head)
    except InputError as exc:
        raise ProblemError(415, exc.reason, kind="unsupported-format", title="Unsupported file format") from None


def check_kind(filename: str, found: str, mode: str) -> None:
    """415 for a point cloud outside five-axis mode (PLY may be either, so only XYZ and PCD are refused)."""
    if found not in MESH_FORMATS and mode != "five-axis":
        raise ProblemError(
            415,
            f"{filename} is a point cloud ({found}); point clouds are sliced only in five-axis mode",
            kind="unsupported-format",
            title="Unsupported file format",
        )


def check_complete(filename: str, found: str, head: bytes, size: int) -> None:
    """422 for a binary STL shorter than its header's triangle count says (a cut-off upload or copy).

    The exact size is known only once the upload ends; it is the one cheap check that catches a
    truncated binary STL before a worker spends time on it. Longer files pass (some exporters pad).
    """
    if found != "stl" or (b"\0" not in head and head.lstrip()[:5].lower() == b"solid"):
        return  # ASCII STL (or another format)
    if size < 84:
        message = f"{filename} is cut short: {size} bytes, less than the 84-byte header of a binary STL"
    else:
        (count,) = struct.unpack_from("<I", head, 80)
        expected = 84 + 50 * count
        if size >= expected:
            return
        message = (
            f"{filename} is cut short: its header announces {count} triangles ({expected} bytes)"
            f" but the file has {size} bytes"
        )
    raise ProblemError(422, message, kind="truncated-file", errors=[FieldProblem(field="file", message=message)])
