"""``pentaslice-agent`` flags: what is accepted, and one line with exit code 2 for everything else."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pentaslice_agent.cli import UsageError, default_state_dir, main, parse_options
from pentaslice_contracts.farm import PrinterCapabilities

KEY = "pa_0123456789abcdef"


def base(tmp_path: Path, *extra: str, key: str | None = KEY) -> list[str]:
    args = ["--api", "http://127.0.0.1:9", "--printer-id", "pr_1", "--port", "/dev/ttyUSB0",
            "--state-dir", str(tmp_path / "state")]  # fmt: skip
    return args + (["--key", key] if key else []) + list(extra)


def test_single_flags_make_the_capabilities(tmp_path: Path) -> None:
    options = parse_options(
        base(tmp_path, "--kinematics", "xyzac-trt", "--build-volume", "200,210,150.5", "--nozzle", "0.6",
             "--material", "PETG", "--tag", "lab", "--tag", "enclosed", "--baud", "115200"),
        {},
    )  # fmt: skip
    assert options.capabilities == PrinterCapabilities(
        kinematics="xyzac-trt", build_volume_mm=(200.0, 210.0, 150.5), nozzle_diameter_mm=0.6, material="PETG",
        tags=["enclosed", "lab"],
    )  # fmt: skip
    assert (options.baud, options.port, options.printer_id) == (115200, "/dev/ttyUSB0", "pr_1")
    assert options.state_dir.is_dir()


def test_a_builtin_profile_fills_what_the_flags_leave_out(tmp_path: Path) -> None:
    options = parse_options(base(tmp_path, "--profile", "five-axis-ac", "--nozzle", "0.8"), {})
    assert options.capabilities.profile == "five-axis-ac"
    assert options.capabilities.kinematics == "xyzac-trt"
    assert options.capabilities.nozzle_diameter_mm == 0.8  # the flag wins over the profile
    custom = parse_options(base(tmp_path, "--profile", "my-own-printer"), {})
    assert custom.capabilities == PrinterCapabilities(profile="my-own-printer")


def test_capabilities_file(tmp_path: Path) -> None:
    caps = tmp_path / "caps.json"
    caps.write_text(json.dumps({"kinematics": "xyz", "build_volume_mm": [250, 250, 300], "tags": ["b", "a"]}))
    options = parse_options(base(tmp_path, "--capabilities", str(caps)), {})
    assert options.capabilities.build_volume_mm == (250.0, 250.0, 300.0)
    assert options.capabilities.tags == ["a", "b"]


def test_the_key_may_come_from_the_environment(tmp_path: Path) -> None:
    assert parse_options(base(tmp_path, key=None), {"PENTASLICE_AGENT_KEY": KEY}).agent_key == KEY
    assert parse_options(base(tmp_path), {"PENTASLICE_AGENT_KEY": "pa_other"}).agent_key == KEY  # the flag wins


def test_default_state_dir_follows_xdg() -> None:
    assert default_state_dir({"XDG_STATE_HOME": "/var/lib/x"}) == Path("/var/lib/x/pentaslice-agent")


def bad_cases(tmp_path: Path) -> list[tuple[list[str], str]]:
    not_json = tmp_path / "caps.txt"
    not_json.write_text("kinematics: xyz")
    a_list = tmp_path / "list.json"
    a_list.write_text("[1, 2]")
    bad_nozzle = tmp_path / "nozzle.json"
    bad_nozzle.write_text('{"nozzle_diameter_mm": 7}')
    a_file = tmp_path / "file"
    a_file.write_text("")
    return [
        (["--printer-id", "p", "--port", "/dev/x", "--key", KEY], "--api"),
        (base(tmp_path, key=None), "PENTASLICE_AGENT_KEY"),
        (base(tmp_path, key="ps_user-token"), "user token"),
        (base(tmp_path, key="abc"), "starts with 'pa_'"),
        (base(tmp_path, "--api", "farm:8000"), "http:// or https://"),
        (base(tmp_path, "--baud", "fast"), "--baud"),
        (base(tmp_path, "--baud", "0"), "--baud must be positive"),
        (base(tmp_path, "--kinematics", "delta"), "--kinematics"),
        (base(tmp_path, "--build-volume", "200,200"), "X,Y,Z"),
        (base(tmp_path, "--build-volume", "200,-1,200"), "positive"),
        (base(tmp_path, "--nozzle", "9"), "nozzle_diameter_mm"),
        (base(tmp_path, "--tag", "no spaces"), "--tag"),
        (base(tmp_path, "--capabilities", str(tmp_path / "missing.json")), "No such file"),
        (base(tmp_path, "--capabilities", str(not_json)), "not valid JSON"),
        (base(tmp_path, "--capabilities", str(a_list)), "must be a JSON object"),
        (base(tmp_path, "--capabilities", str(bad_nozzle)), "nozzle_diameter_mm"),
        (base(tmp_path, "--capabilities", str(bad_nozzle), "--nozzle", "0.4"), "exclude each other"),
        (base(tmp_path, "--state-dir", str(a_file / "sub")), "--state-dir"),
        (base(tmp_path, "--poll-wait", "0"), "--poll-wait"),
        (base(tmp_path, "--no-such-flag"), "unrecognized arguments"),
    ]


def test_bad_flags_and_files_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, expected in bad_cases(tmp_path):
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert captured.out == ""
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1, (argv, captured.err)
        assert lines[0].startswith("pentaslice-agent: ")
        assert expected in lines[0], (argv, lines[0])


def test_usage_error_is_raised_not_printed_by_the_parser(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="--kinematics"):
        parse_options(base(tmp_path, "--kinematics", "delta"), {})
