"""The upload and job pages in Chromium against the real API and worker: upload pi_3mm.stl, watch
it reach succeeded, move the layer slider and see the drawing change, download the G-code; bad
files show their errors; the 2D view stands in where WebGL is missing; Benchy's time to an
interactive preview is measured (printed, not asserted)."""

from __future__ import annotations

import hashlib
import struct
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, expect
from webkit import (
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_ARGS,
    MODELS,
    ConsoleWatch,
    Stack,
    canvas_pixels,
    changed_share,
    drop_file,
    running_stack,
    shoot,
    sign_in,
    unlabelled_controls,
)

from pentaslice.gcode_reader import read_gcode
from pentaslice_store import connect
from pentaslice_store.jobs import JobStore

SLICE_TIMEOUT_MS = 120_000


@pytest.fixture(scope="module")
def stack(redis_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(redis_url, tmp_path_factory.mktemp("web-jobs")) as running:
        yield running


@pytest.fixture(scope="module")
def pi_job(stack: Stack) -> dict[str, Any]:
    """pi_3mm.stl sliced through the API, for the tests that do not upload it themselves."""
    if not (MODELS / "pi_3mm.stl").exists():
        pytest.skip(f"shared test models not found at {MODELS}")
    return stack.wait_finished(stack.upload(MODELS / "pi_3mm.stl")["id"])


def press(page: Any, key: str, times: int) -> None:
    for _ in range(times):
        page.keyboard.press(key)


def test_upload_watch_slider_and_download(stack: Stack, watched: Any, models_dir: Path) -> None:
    page = watched.page
    sign_in(page, stack.url, stack.token())
    assert unlabelled_controls(page) == []
    page.get_by_label("Model file").set_input_files(str(models_dir / "pi_3mm.stl"))
    expect(page.locator("#file-chosen")).to_contain_text("pi_3mm.stl")
    expect(page.locator("#orient-note")).to_contain_text("Shown as in the file")
    page.get_by_label("Build direction").select_option("rotate")
    page.get_by_label("Turn about X, then Y, then Z (°)").fill("90, 0, 0")
    expect(page.locator("#orient-note")).to_contain_text("as it will be placed")
    upright = canvas_pixels(page, ".orient-canvas")
    page.get_by_label("Turn about X, then Y, then Z (°)").fill("0, 0, 0")
    flat = canvas_pixels(page, ".orient-canvas")
    assert changed_share(upright, flat) > 0.01, "the orientation preview follows the turn"
    page.get_by_label("Turn about X, then Y, then Z (°)").fill("90, 0, 0")
    page.get_by_label("Layer height (mm)", exact=True).fill("0.25")
    page.get_by_role("button", name="Slice").click()

    page.wait_for_url("**/#/jobs/*")
    job_id = page.url.rsplit("/", 1)[1]
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SLICE_TIMEOUT_MS)
    expect(page.locator("#job-stages")).to_contain_text("gcode: done")
    job = stack.job(job_id)
    expected = {"slice.layer_height_mm": 0.25, "orient.mode": "none", "orient.rotate_deg": [90.0, 0.0, 0.0]}
    assert job["settings"] == expected, "only the changed settings were sent"
    layers = job["report"]["layers"]
    expect(page.locator("#report-summary")).to_contain_text(f"Layers{layers}")
    expect(page.locator("#report-summary")).to_contain_text(f"{job['report']['filament_g']:.1f} g")

    # The preview: all layers shown, then the slider moved down by keyboard; the drawing changes.
    preview = page.locator("#preview")
    expect(preview).to_have_attribute("data-loaded", "true", timeout=30_000)
    expect(page.locator("#preview-status")).to_have_text(f"All {layers} layers loaded.")
    assert unlabelled_controls(page) == []
    expect(page.locator("#layer-readout")).to_contain_text(f"Layer {layers} of {layers}")
    everything = canvas_pixels(page)
    page.get_by_label("Layer", exact=True).focus()
    page.keyboard.press("Home")
    press(page, "ArrowRight", layers // 2 - 1)
    expect(page.locator("#layer-readout")).to_contain_text(f"Layer {layers // 2} of {layers}")
    half = canvas_pixels(page)
    assert changed_share(everything, half) > 0.01, "the lower half of the layers draws differently"
    page.get_by_label("Single layer").check()
    one = canvas_pixels(page)
    assert changed_share(half, one) > 0.005, "one layer alone draws differently from the stack under it"
    page.get_by_label("Travel moves").check()
    with_travel = canvas_pixels(page)
    assert changed_share(one, with_travel) > 0.0005, "travel moves add lines"
    shoot(page, "job-pi-preview-half")

    # The G-code download is the stored artifact, byte for byte.
    with page.expect_download() as info:
        page.get_by_role("button", name="Download G-code").click()
    saved = Path(info.value.path())
    stored = stack.artifact(job, "gcode")
    assert hashlib.sha256(saved.read_bytes()).digest() == hashlib.sha256(stored).digest()
    assert info.value.suggested_filename == "pi_3mm.gcode"
    assert read_gcode(saved.read_text()).layer_count == layers
    expect(page.get_by_role("status").filter(has_text="Downloaded pi_3mm.gcode")).to_be_visible()

    # The jobs list shows it too, with its final state.
    page.get_by_role("link", name="Jobs", exact=True).click()
    row = page.locator(f'#jobs-table tr[data-job="{job_id}"]')
    expect(row).to_contain_text("succeeded")
    expect(row.get_by_role("link", name="pi_3mm.stl")).to_be_visible()


def test_bad_files_show_what_is_wrong(stack: Stack, watched: Any, tmp_path: Path) -> None:
    page = watched.page
    # The browser itself logs each refused request; those console lines are expected here.
    watched.console.allow(r"Failed to load resource: the server responded with a status of 4\d\d .*?/v1/jobs")
    watched.console.allow(r"Failed to load resource: the server responded with a status of 401 .*?/v1/profiles")
    page.goto(stack.url)
    page.get_by_label("API token").fill("ps_not-a-token")
    page.get_by_role("button", name="Sign in").click()
    expect(page.locator("#token-error")).to_have_text("The API does not know this token (or it was revoked).")
    page.get_by_label("API token").fill(stack.token())
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_selector("#upload-form")

    drop_file(page, ".drop-zone", "notes.stl", b"these are my notes, not a mesh\n" * 10)
    expect(page.locator("#file-chosen")).to_contain_text("notes.stl")
    page.get_by_role("button", name="Slice").click()
    problem = page.locator("#upload-problem .problem")
    expect(problem).to_contain_text("The upload was refused")
    expect(problem).to_contain_text("notes.stl")
    expect(page.locator("#file-error")).to_contain_text("notes.stl")
    shoot(page, "upload-refused")

    # A setting out of its bounds is caught before sending, next to its field.
    page.get_by_label("Layer height (mm)", exact=True).fill("7")
    page.get_by_role("button", name="Slice").click()
    expect(page.locator("#setting-slice-layer_height_mm-error")).to_contain_text("at most 1")
    page.get_by_label("Layer height (mm)", exact=True).fill("0.2")

    # A file the API takes but the pipeline refuses: the job fails, and its page says why.
    flat = tmp_path / "flat.stl"
    flat.write_bytes(flat_stl())
    page.get_by_label("Model file").set_input_files(str(flat))
    page.get_by_role("button", name="Slice").click()
    page.wait_for_url("**/#/jobs/*")
    expect(page.locator("#job-status")).to_have_text("failed", timeout=SLICE_TIMEOUT_MS)
    box = page.locator("#job-error-box")
    expect(box).to_contain_text("The job failed in stage ingest")
    job = stack.job(page.url.rsplit("/", 1)[1])
    expect(box).to_contain_text(job["error"]["reason"])
    expect(page.get_by_role("button", name="Retry job")).to_be_visible()


def flat_stl() -> bytes:
    """One triangle: a mesh without volume."""
    triangle = struct.pack("<12fH", 0, 0, 0, 0, 0, 0, 10, 0, 0, 0, 10, 0, 0)
    return b"flat".ljust(80, b" ") + struct.pack("<I", 1) + triangle


def test_without_webgl_the_2d_view_shows_the_layer(browser: Browser, stack: Stack, pi_job: dict[str, Any]) -> None:
    playwright = browser.browser_type
    no_gl = playwright.launch(executable_path=str(CHROMIUM), headless=True, args=[*CHROMIUM_ARGS, "--disable-3d-apis"])
    try:
        page = no_gl.new_page(viewport={"width": 1280, "height": 900})
        console = ConsoleWatch(page)
        sign_in(page, stack.url, stack.token())
        page.goto(f"{stack.url}/#/jobs/{pi_job['id']}")
        expect(page.locator("#view-note")).to_contain_text("no WebGL")
        expect(page.locator("#preview")).to_have_attribute("data-loaded", "true", timeout=30_000)
        layers = pi_job["report"]["layers"]
        top = canvas_pixels(page)
        page.get_by_label("Layer", exact=True).focus()
        page.keyboard.press("Home")
        expect(page.locator("#layer-readout")).to_contain_text(f"Layer 1 of {layers}")
        first = canvas_pixels(page)
        assert changed_share(top, first) > 0.005, "the first layer draws differently from the top one"
        shoot(page, "job-pi-preview-2d")
        assert console.unexpected() == []
    finally:
        no_gl.close()


def test_a_job_without_preview_json_streams_its_gcode(stack: Stack, watched: Any, pi_job: dict[str, Any]) -> None:
    """Jobs sliced before preview.json existed: the G-code is streamed once and drawn as it arrives."""
    client = connect(stack.redis_url)
    try:
        stored = JobStore(client).get(pi_job["id"])
        assert stored is not None
        older = stored.model_copy(update={
            "id": uuid.uuid4().hex,
            "artifacts": {k: v for k, v in stored.artifacts.items() if k not in ("preview", "preview_mesh")},
        })  # fmt: skip
        JobStore(client).create(older)
    finally:
        client.close()
    page = watched.page
    sign_in(page, stack.url, stack.token())
    page.goto(f"{stack.url}/#/jobs/{older.id}")
    layers = pi_job["report"]["layers"]
    expect(page.locator("#preview")).to_have_attribute("data-loaded", "true", timeout=30_000)
    expect(page.locator("#preview-status")).to_have_text(f"All {layers} layers loaded.")
    expect(page.get_by_label("Model")).to_be_disabled()
    top = canvas_pixels(page)
    page.get_by_label("Layer", exact=True).focus()
    page.keyboard.press("Home")
    expect(page.locator("#layer-readout")).to_contain_text(f"Layer 1 of {layers}")
    assert changed_share(top, canvas_pixels(page)) > 0.01


def test_benchy_list_live_then_preview_time_to_interactive(
    stack: Stack, watched: Any, models_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The jobs list follows Benchy's slicing live; then the time from opening its job page to the first
    layer range drawn with the controls answering is measured (printed, not asserted)."""
    page = watched.page
    sign_in(page, stack.url, stack.token())
    job = stack.upload(models_dir / "3DBenchy.stl")
    page.get_by_role("link", name="Jobs", exact=True).click()
    row = page.locator(f'#jobs-table tr[data-job="{job["id"]}"]')
    expect(row).to_contain_text("running", timeout=30_000)
    expect(row.locator("td").nth(4)).not_to_have_text("–", timeout=30_000)  # a stage name
    stages_seen = set()
    while "succeeded" not in (row.text_content() or ""):
        stages_seen.add(row.locator("td").nth(4).text_content())
        assert row.locator("progress").count() == 1
        page.wait_for_timeout(200)
        assert stack.job(job["id"])["status"] in ("queued", "running", "succeeded"), stack.job(job["id"])["error"]
    assert len(stages_seen - {"–"}) >= 2, f"the stage column moved on live: {stages_seen}"
    job = stack.job(job["id"])
    assert job["status"] == "succeeded", job["error"]

    page.goto("about:blank")
    page.goto(f"{stack.url}/#/jobs/{job['id']}")
    expect(page.locator("#preview")).to_have_attribute("data-interactive", "true", timeout=30_000)
    marks = page.evaluate(
        "() => Object.fromEntries(performance.getEntriesByType('mark').map(m => [m.name, m.startTime]))"
    )
    interactive_ms = marks["pentaslice:preview-interactive"]
    since_page_ms = interactive_ms - marks["pentaslice:job-page-open"]
    expect(page.locator("#preview")).to_have_attribute("data-loaded", "true", timeout=60_000)
    loaded_ms = page.evaluate("() => performance.now()")
    gcode_lines = job["report"]["gcode_lines"]
    ranged = "preview.json" in job["artifacts"]
    figure = (
        f"3DBenchy preview interactive {interactive_ms / 1000:.2f} s after navigation"
        f" ({since_page_ms / 1000:.2f} s after the job page opened); all {job['report']['layers']} layers"
        f" by {loaded_ms / 1000:.2f} s; {gcode_lines} G-code lines, {'layer ranges' if ranged else 'streamed'}"
    )
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "benchy-time-to-interactive.txt").write_text(figure + "\n")
    with capsys.disabled():
        print(f"\n{figure}")
    page.get_by_label("Layer", exact=True).focus()
    page.keyboard.press("PageDown")
    shoot(page, "job-benchy-preview")
