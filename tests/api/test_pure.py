"""The API's pure parts: range parsing, form values, settings parsing, configuration, SSE framing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from apikit import binary_stl, box_triangles
from hypothesis import given
from hypothesis import strategies as st

from pentaslice_api.config import DEFAULT_MAX_UPLOAD_BYTES, ApiConfig, ConfigError
from pentaslice_api.problems import ProblemError
from pentaslice_api.ranges import ByteRange, UnsatisfiableRange, parse_range
from pentaslice_api.sse import format_event, is_stream_id
from pentaslice_api.upload import clean_filename, multipart_boundary
from pentaslice_api.validation import check_complete, check_mode, check_mode_printer, parse_settings
from pentaslice_contracts import builtin_profiles
from pentaslice_contracts.jobs import JobEvent, JobStatus


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        (None, None),
        ("bytes=0-0", ByteRange(0, 1)),
        ("bytes=0-99", ByteRange(0, 100)),
        ("bytes=10-", ByteRange(10, 100)),
        ("bytes=-10", ByteRange(90, 100)),
        ("bytes=-500", ByteRange(0, 100)),
        ("bytes=50-5000", ByteRange(50, 100)),
        ("BYTES = 1 - 2", ByteRange(1, 3)),
        ("bytes=0-1,3-4", None),
        ("items=0-1", None),
        ("bytes=5-2", None),
        ("bytes=-", None),
        ("bytes=x-1", None),
        ("bytes", None),
    ],
)
def test_parse_range(header: str | None, expected: ByteRange | None) -> None:
    assert parse_range(header, 100) == expected


@pytest.mark.parametrize("header", ["bytes=100-", "bytes=500-600", "bytes=-0"])
def test_unsatisfiable_ranges(header: str) -> None:
    with pytest.raises(UnsatisfiableRange):
        parse_range(header, 100)
    with pytest.raises(UnsatisfiableRange):
        parse_range("bytes=-5", 0)


def test_content_range() -> None:
    assert ByteRange(10, 20).content_range(100) == "bytes 10-19/100"


@pytest.mark.parametrize(
    ("raw", "name"),
    [(b"part.stl", "part.stl"), (b"C:\\Users\\me\\part.stl", "part.stl"), (b"../../etc/passwd", "passwd"),
     ("Würfel.stl".encode(), "Würfel.stl"), (b"a\x00b\x1b.stl", "a_b_.stl"), (b"..", "upload"), (b"", "upload")],
)  # fmt: skip
def test_clean_filename(raw: bytes, name: str) -> None:
    assert clean_filename(raw) == name


def test_multipart_boundary() -> None:
    assert multipart_boundary('multipart/form-data; boundary="abc"') == b"abc"
    for bad, status in [(None, 415), ("application/json", 415), ("multipart/form-data", 400)]:
        with pytest.raises(ProblemError) as caught:
            multipart_boundary(bad)
        assert caught.value.status == status


def test_parse_settings_accepts_nested_flat_and_bare_keys() -> None:
    assert parse_settings("") == {}
    assert parse_settings('{"slice": {"layer_height_mm": 0.1}}') == {"slice.layer_height_mm": 0.1}
    assert parse_settings('{"path.wall_count": "3", "infill_density_ratio": 0.5}') == {
        "path.wall_count": 3,
        "path.infill_density_ratio": 0.5,
    }


def test_parse_settings_reports_rules_across_options() -> None:
    with pytest.raises(ProblemError) as caught:
        parse_settings('{"slice": {"adaptive_min_height_mm": 0.5, "adaptive_max_height_mm": 0.3}}')
    assert "must not exceed" in caught.value.detail


def test_parse_settings_refuses_nan_and_infinity() -> None:
    for value in ("NaN", "Infinity", "-Infinity"):
        with pytest.raises(ProblemError) as caught:
            parse_settings(f'{{"slice.layer_height_mm": {value}}}')
        assert caught.value.errors and caught.value.errors[0].field == "settings.slice.layer_height_mm"


def test_modes_and_the_printer_five_axis_needs() -> None:
    assert check_mode(" planar ") == "planar" and check_mode("five-axis") == "five-axis"
    profiles = builtin_profiles()
    check_mode_printer("five-axis", "five-axis-ac", profiles)
    check_mode_printer("planar", "generic-3axis", profiles)
    with pytest.raises(ProblemError) as caught:
        check_mode_printer("five-axis", "generic-3axis", profiles)
    assert caught.value.status == 422 and "five-axis printers: five-axis-ac" in caught.value.detail


def test_check_complete_knows_binary_from_ascii_stl() -> None:
    whole = binary_stl(box_triangles())
    check_complete("a.stl", "stl", whole[:4096], len(whole))
    check_complete("a.stl", "stl", whole[:4096], len(whole) + 10)  # padded: fine
    with pytest.raises(ProblemError, match="announces 12 triangles"):
        check_complete("a.stl", "stl", whole[:4096], len(whole) - 1)
    ascii_stl = b"solid x\nfacet normal 0 0 1\n"
    check_complete("a.stl", "stl", ascii_stl, len(ascii_stl))
    check_complete("a.obj", "obj", b"v 0 0 0\n", 8)


def test_config_from_env(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="PENTASLICE_REDIS_URL"):
        ApiConfig.from_env({})
    config = ApiConfig.from_env({"PENTASLICE_REDIS_URL": "redis://r:6379/0", "PENTASLICE_DATA_DIR": str(tmp_path)})
    assert config.data_dir == tmp_path and config.artifacts_url == str(tmp_path / "artifacts")
    assert config.max_upload_bytes == DEFAULT_MAX_UPLOAD_BYTES == 256 * 1024 * 1024 and config.admin_token is None
    config = ApiConfig.from_env({"PENTASLICE_REDIS_URL": "unix:///s", "XDG_DATA_HOME": str(tmp_path),
                                 "PENTASLICE_ARTIFACTS": "s3://bucket/p", "PENTASLICE_ADMIN_TOKEN": "t",
                                 "PENTASLICE_MAX_UPLOAD_BYTES": "1_000"})  # fmt: skip
    assert config.data_dir == tmp_path / "pentaslice"
    assert (config.artifacts_url, config.admin_token) == ("s3://bucket/p", "t")
    assert config.max_upload_bytes == 1000
    for bad in ("lots", "0", "-5"):
        with pytest.raises(ConfigError, match="PENTASLICE_MAX_UPLOAD_BYTES"):
            ApiConfig.from_env({"PENTASLICE_REDIS_URL": "redis://r", "PENTASLICE_MAX_UPLOAD_BYTES": bad})


def test_sse_frame() -> None:
    event = JobEvent(id="1-0", type="progress", status=JobStatus.RUNNING, stage="slice", progress=0.5)
    frame = format_event(event).decode()
    assert frame.startswith("id: 1-0\nevent: progress\ndata: {") and frame.endswith("}\n\n")
    assert "\n" not in frame.split("data: ", 1)[1].rstrip("\n")


def test_stream_ids() -> None:
    assert is_stream_id("0") and is_stream_id("1718000000000-0") and is_stream_id(f"{2**64 - 1}-{2**64 - 1}")
    for bad in ("", "-1", "1-", "1-2-3", "x", f"{2**64}-0", "1-18446744073709551616", "1 -0"):
        assert not is_stream_id(bad), bad


@given(size=st.integers(0, 10_000), first=st.integers(0, 12_000) | st.none(), last=st.integers(0, 12_000) | st.none())
def test_a_parsed_range_is_the_slice_it_names(size: int, first: int | None, last: int | None) -> None:
    header = f"bytes={'' if first is None else first}-{'' if last is None else last}"
    try:
        found = parse_range(header, size)
    except UnsatisfiableRange:
        assert (first is not None and first >= size) or (first is None and (last == 0 or size == 0))
        return
    if (first is None and last is None) or (first is not None and last is not None and last < first):
        assert found is None
        return
    assert found is not None and 0 <= found.start < found.end <= size
    content = (bytes(range(256)) * (size // 256 + 1))[:size]
    if first is None:
        expected = content[-last:] if last else b""
    else:
        expected = content[first : None if last is None else last + 1]
    assert content[found.start : found.end] == expected


def test_the_api_imports_no_geometry_and_no_worker() -> None:
    code = (
        "import sys, pentaslice_api.app, pentaslice_api.__main__;"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in"
        " ('numpy', 'pentaslice', 'pentaslice_worker', 'trimesh', 'shapely', 'manifold3d', 'scipy')))"
    )
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert found.stdout.strip() == "[]"
