"""The ``pentaslice`` command. Bad input prints one line to stderr and exits 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from datetime import date
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, NoReturn

from pentaslice import __version__
from pentaslice_contracts import (
    PentasliceError,
    PrinterProfile,
    Settings,
    SettingsError,
    apply_overrides,
    builtin_profiles,
    load_profile,
    preset,
    preset_names,
    settings_schema,
)
from pentaslice_contracts.errors import InputError
from pentaslice_contracts.settings import GROUPS, flatten_settings

EXIT_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # One line, like every other input error, instead of argparse's usage block.
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _settings_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="model files (STL, OBJ, PLY, 3MF)")
    p.add_argument("-o", "--output", required=True, help="output file")
    p.add_argument("--printer", default="generic-3axis", help="built-in printer profile name or a profile .json file")
    p.add_argument("--preset", choices=None, help=f"built-in settings preset ({', '.join(preset_names())})")
    p.add_argument("--settings", metavar="FILE.json", help="settings file: {group: {option: value}}")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one setting")
    p.add_argument("--scale", type=float, help="uniform scale (same as --set load.scale_ratio=S)")
    p.add_argument("--units", choices=["mm", "in", "m"], help="unit the input files are written in")
    p.add_argument(
        "--orient",
        metavar="MODE",
        help="auto (choose each part's build direction), none (keep the file's), or an orient preset:"
        " min-support, fastest, best-surface, strongest",
    )
    p.add_argument("--rotate", metavar="RX,RY,RZ", help="turn each part by hand (degrees about X, then Y, then Z)")
    p.add_argument(
        "--supports", choices=["none", "buildplate", "everywhere"], help="where support is generated (support.mode)"
    )
    p.add_argument(
        "--support-style", choices=["lines", "grid", "columns", "tree"], help="support body pattern (support.style)"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


_ORIENT_PRESETS = ("min-support", "fastest", "best-surface", "strongest")


def _orient_overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    orient = getattr(args, "orient", None)
    if orient in ("auto", "none"):
        overrides["orient.mode"] = orient
    elif orient in _ORIENT_PRESETS:
        overrides.update({"orient.mode": "auto", "orient.preset": orient})
    elif orient is not None:
        raise SettingsError(f"--orient takes auto, none or a preset ({', '.join(_ORIENT_PRESETS)}), got '{orient}'")
    rotate = getattr(args, "rotate", None)
    if rotate is not None:
        try:
            angles = [float(part) for part in rotate.split(",")]
        except ValueError:
            angles = []
        if len(angles) != 3:
            raise SettingsError(f"--rotate expects three angles in degrees, RX,RY,RZ (like 90,0,45), got '{rotate}'")
        overrides["orient.rotate_deg"] = angles
    if getattr(args, "supports", None):
        overrides["support.mode"] = args.supports
    if getattr(args, "support_style", None):
        overrides["support.style"] = args.support_style
    return overrides


def build_parser(plugins: bool = True) -> argparse.ArgumentParser:
    """The CLI's parser; ``plugins``: also the installed parts' commands (loading them imports their packages)."""
    parser = _Parser(prog="pentaslice", description="Pentaslice: slice meshes into G-code for FFF printers.")
    parser.add_argument("--version", action="version", version=f"pentaslice {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("slice", help="slice models to G-code")
    _settings_args(s)
    s.add_argument("--report", metavar="REPORT.json", help="write a JSON report (layers, time, filament, warnings)")
    s.add_argument(
        "--mode",
        choices=["planar", "five-axis"],
        default="planar",
        help="planar: 3-axis layers with supports; five-axis: support-free components (needs a five-axis printer)",
    )
    s.add_argument(
        "-j",
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="processes for the per-layer path work (default: every core this process may use; 1: none forked)",
    )
    lay = sub.add_parser("layers", help="export layer contours as SVG, CLI (Common Layer Interface) or PNG zip")
    _settings_args(lay)
    lay.add_argument("--format", required=True, choices=["svg", "cli", "png"], help="export format")
    lay.add_argument("--pixel-mm", type=float, default=0.05, help="PNG pixel size in mm")
    lay.add_argument("--hatch-mm", type=float, default=0.1, help="CLI hatch spacing in mm")
    pr = sub.add_parser("profiles", help="list built-in printer profiles")
    pr.add_argument("--json", action="store_true", help="print the profiles as JSON")
    st = sub.add_parser("settings", help="list every setting, or print the JSON schema")
    st.add_argument("--schema", action="store_true", help="print the settings JSON schema")
    _orient_args(sub.add_parser("orient", help="rank build directions of a model by support, time, surface..."))
    if plugins:
        _add_plugin_commands(sub)
    return parser


def _orient_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="model files (STL, OBJ, PLY, 3MF)")
    p.add_argument("--preset", choices=["min-support", "fastest", "best-surface", "strongest"], help="orient preset")
    p.add_argument("--weights", metavar="NAME=W,...", help="custom weights, e.g. support=1,time=0.2")
    p.add_argument("--directions", type=int, choices=[42, 162, 642], help="uniform candidate directions")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one setting")
    p.add_argument("--top", type=int, default=10, help="candidates to print (0: all)")
    p.add_argument("--json", action="store_true", help="print every candidate with every objective as JSON")


def _add_plugin_commands(sub: Any) -> None:
    """Subcommands of installed Pentaslice parts (``pentaslice up`` comes with the worker).

    The core cannot import the service packages (they depend on it), so they register their
    commands through the ``pentaslice.commands`` entry-point group; each sets ``handler``.
    """
    for entry in entry_points(group="pentaslice.commands"):
        entry.load()(sub)


def _read_json(path: str) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise SettingsError(f"cannot read settings file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise SettingsError(f"settings file {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise SettingsError(f"settings file {path} must hold a JSON object")
    return data


def resolve_settings(args: argparse.Namespace) -> Settings:
    """Defaults, then the preset, then the settings file, then the other flags, then --set."""
    settings = Settings()
    if args.preset:
        settings = apply_overrides(settings, preset(args.preset))
    if args.settings:
        settings = apply_overrides(settings, flatten_settings(_read_json(args.settings)))
    overrides: dict[str, Any] = {}
    if args.scale is not None:
        overrides["load.scale_ratio"] = args.scale
    if args.units:
        overrides["load.units"] = args.units
    overrides.update(_orient_overrides(args))
    overrides.update(parse_set(args.set))
    return apply_overrides(settings, overrides)


def parse_set(items: Sequence[str]) -> dict[str, str]:
    """``--set KEY=VALUE`` arguments as overrides (values are typed by ``apply_overrides``)."""
    overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SettingsError(f"--set expects KEY=VALUE, got '{item}'")
        overrides[key.strip()] = value
    return overrides


def _read_sources(paths: Sequence[str]) -> Iterator[Any]:
    """ModelSource of each file, read only when the loader asks for it and then left to it.

    Missing files and directories are refused before any model is loaded.
    """
    from pentaslice.stages.load import ModelSource

    for name in paths:
        if not Path(name).exists():
            raise InputError(f"{name}: no such file")
        if Path(name).is_dir():
            raise InputError(f"{name}: is a directory, not a model file")

    def read(name: str) -> Any:
        try:
            return ModelSource(Path(name).name, Path(name).read_bytes())
        except FileNotFoundError:
            raise InputError(f"{name}: no such file") from None
        except IsADirectoryError:
            raise InputError(f"{name}: is a directory, not a model file") from None
        except OSError as exc:
            raise InputError(f"{name}: cannot read: {exc.strerror}") from None

    return (read(name) for name in paths)


def write_atomic(path: str, data: bytes) -> None:
    """Write next to the target then rename, so a failure never leaves a half-written file."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(data)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class _ProgressBar:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        filled = int(fraction * 30)
        sys.stderr.write(f"\r{stage:>6} [{'#' * filled}{'.' * (30 - filled)}] {fraction:4.0%}")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _progress(args: argparse.Namespace) -> Callable[[str, float], None] | None:
    return _ProgressBar(True) if not args.quiet and sys.stderr.isatty() else None


def _profile(args: argparse.Namespace) -> PrinterProfile:
    return load_profile(args.printer)


def _jobs(requested: int | None) -> int:
    if requested is None:
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if requested < 1:
        raise SettingsError(f"--jobs must be at least 1, got {requested}")
    return requested


def cmd_slice(args: argparse.Namespace) -> int:
    from pentaslice.pipeline import slice_model

    settings = resolve_settings(args)
    profile = _profile(args)
    if args.mode == "five-axis" and profile.kinematics != "xyzac-trt":
        raise SettingsError(
            f"--mode five-axis needs a printer whose table tilts and turns; '{profile.name}' is {profile.kinematics}"
            " (try --printer five-axis-ac)"
        )
    sources, workers = _read_sources(args.inputs), _jobs(args.jobs)
    result = slice_model(sources, settings, profile, _progress(args), mode=args.mode, workers=workers)
    write_atomic(args.output, result.gcode.text.encode())
    if args.report:
        write_atomic(args.report, (json.dumps(result.report, indent=2) + "\n").encode())
    if not args.quiet:
        for warning in result.report["warnings"]:
            sys.stderr.write(f"warning: {warning}\n")
        r = result.report
        sys.stderr.write(
            f"{args.output}: {r['layers']} layers, {r['print_time_s'] / 3600:.2f} h, {r['filament_mm'] / 1000:.2f} m"
            f" ({r['filament_g']:.1f} g) of filament\n"
        )
    return 0


def cmd_layers(args: argparse.Namespace) -> int:
    from pentaslice.exports.cli_format import layers_to_cli
    from pentaslice.exports.png import layers_to_png_zip
    from pentaslice.exports.svg import layers_to_svg
    from pentaslice.pipeline import slice_to_layers

    settings = resolve_settings(args)
    profile = _profile(args)
    stack = slice_to_layers(_read_sources(args.inputs), settings, profile, _progress(args)).stack
    bed = (profile.bed_x_mm, profile.bed_y_mm)
    if args.format == "svg":
        data = layers_to_svg(stack, bed)
    elif args.format == "cli":
        if args.hatch_mm <= 0:
            raise SettingsError(f"--hatch-mm must be > 0, got {args.hatch_mm}")
        data = layers_to_cli(stack, hatch_spacing_mm=args.hatch_mm, label=Path(args.inputs[0]).stem, date=date.today())
    else:
        if not 0.001 <= args.pixel_mm <= 10:
            raise SettingsError(f"--pixel-mm must be between 0.001 and 10, got {args.pixel_mm}")
        data = layers_to_png_zip(stack, pixel_mm=args.pixel_mm, bed_mm=bed)
    write_atomic(args.output, data)
    if not args.quiet:
        sys.stderr.write(f"{args.output}: {len(stack.layers)} layers ({args.format})\n")
    return 0


def cmd_profiles(args: argparse.Namespace) -> int:
    profiles = builtin_profiles()
    if args.json:
        print(json.dumps({name: p.model_dump() for name, p in profiles.items()}, indent=2))
        return 0
    for name, p in profiles.items():
        print(f"{name:18} {p.bed_x_mm:g} x {p.bed_y_mm:g} x {p.height_mm:g} mm  {p.dialect:15} {p.description}")
    return 0


def cmd_settings(args: argparse.Namespace) -> int:
    if args.schema:
        print(json.dumps(settings_schema(), indent=2))
        return 0
    for group, model in GROUPS.items():
        for name, field in model.model_fields.items():
            print(f"{group}.{name:32} default {field.default!r:14} {field.description or ''}")
    return 0


def _parse_weights(text: str) -> dict[str, float]:
    weights: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            weights[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise SettingsError(f"--weights expects NAME=NUMBER,..., got '{item}'")
    return weights


def cmd_orient(args: argparse.Namespace) -> int:
    from pentaslice.stages.load import load_model
    from pentaslice.stages.orient import choose_orientation

    overrides: dict[str, Any] = {}
    if args.preset:
        overrides["orient.preset"] = args.preset
    if args.directions:
        overrides["orient.directions"] = args.directions
    if args.weights:
        overrides["orient.weights"] = _parse_weights(args.weights)
    overrides.update(parse_set(args.set))
    settings = apply_overrides(Settings(), overrides)
    mesh = load_model(_read_sources(args.inputs), settings.load, load_profile("generic-3axis")).mesh
    supported = settings.support.mode != "none"
    result = choose_orientation(
        mesh, settings.orient, settings.slice.layer_height_mm, settings.support.overhang_angle_deg, supported
    )
    shown = result.candidates if args.top <= 0 else result.candidates[: args.top]
    if args.json:
        data = {"best": result.best.objectives(), "input": result.input_score.objectives(),
                "candidates": [c.objectives() for c in shown]}  # fmt: skip
        print(json.dumps(data, indent=2))
        return 0
    print(f"{'rank':>4} {'direction':>26} {'score':>8} {'support mm3':>12} {'contact mm2':>12} {'height mm':>9}"
          f" {'time s':>8} {'surface mm2':>12} {'stability':>9} {'strength':>8}")  # fmt: skip
    rows = [("input", result.input_score), *((str(i + 1), c) for i, c in enumerate(shown))]
    for rank, c in rows:
        direction = ",".join(f"{x:+.3f}" for x in c.direction)
        print(f"{rank:>5} {direction:>26} {c.score:8.4f} {c.support_volume_mm3:12.1f} {c.support_contact_mm2:12.1f}"
              f" {c.build_height_mm:9.2f} {c.build_time_s:8.0f} {c.surface_error_mm2:12.1f} {c.stability_ratio:9.3f}"
              f" {c.strength_penalty:8.3f}")  # fmt: skip
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "orient": cmd_orient,
    "slice": cmd_slice,
    "layers": cmd_layers,
    "profiles": cmd_profiles,
    "settings": cmd_settings,
}


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    command = next((w for w in words if not w.startswith("-")), None)
    # a built-in command needs no plugin: loading them (the worker, the simulator) costs 20 ms a run
    args = build_parser(plugins=command not in COMMANDS).parse_args(words)
    try:
        handler = getattr(args, "handler", None) or COMMANDS[args.command]
        return int(handler(args))
    except PentasliceError as exc:
        sys.stderr.write(f"pentaslice: error: {exc.reason}\n")
        return EXIT_INPUT
    except MemoryError:
        sys.stderr.write("pentaslice: error: out of memory: the model is too large for this machine\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("pentaslice: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
