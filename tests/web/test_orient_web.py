"""The upload page's orientation preview in Chromium against the real API and worker: an automatic
preset's choice is previewed by an orient job (the canvas shows the part turned, the scores come with
units), changing the preset drops it, Slice then prints exactly the previewed turn; a bad file's
preview says what is wrong."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect
from webkit import Stack, canvas_pixels, changed_share, drop_file, running_stack, shoot, sign_in, unlabelled_controls

SLICE_TIMEOUT_MS = 120_000


@pytest.fixture(scope="module")
def stack(redis_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(redis_url, tmp_path_factory.mktemp("web-orient")) as running:
        yield running


def orient_jobs(stack: Stack) -> list[dict[str, Any]]:
    listed = stack.http.get(f"{stack.url}/v1/jobs?limit=100", headers=stack.user()).json()["items"]
    return [job for job in listed if job["mode"] == "orient"]


def test_preview_the_orientation_then_slice_it(stack: Stack, watched: Any, models_dir: Path) -> None:
    page = watched.page
    sign_in(page, stack.url, stack.token())
    page.get_by_label("Model file").set_input_files(str(models_dir / "pi_3mm.stl"))
    expect(page.locator("#orient-note")).to_contain_text("Shown as in the file")
    as_in_file = canvas_pixels(page, ".orient-canvas")

    # By keyboard: the button takes the focus and Enter starts the orient job.
    page.get_by_role("button", name="Preview orientation").focus()
    page.keyboard.press("Enter")
    chosen = page.locator("#orient-chosen")
    expect(chosen).to_contain_text("turned about X, then Y, then Z by", timeout=SLICE_TIMEOUT_MS)
    expect(page.locator("#orient-note")).to_contain_text("Shown as the preset turns it")
    (job,) = orient_jobs(stack)
    done = stack.wait_finished(job["id"])
    assert done["status"] == "succeeded"
    report = done["report"]
    (entry,) = report["orientation"]
    shown_turn = ", ".join(f"{round(a, 1) + 0.0:.1f}°" for a in report["rotate_deg"])
    expect(chosen).to_contain_text(f"({shown_turn})")
    expect(chosen).to_contain_text(f"the best of {entry['candidates']} directions tried")
    scores = page.locator("#orient-result table.orient-scores")
    volume = scores.locator('tr[data-objective="support_volume_mm3"]')
    expect(volume).to_contain_text("Support volume")
    expect(volume.locator("td").nth(0)).to_have_text(f"{entry['chosen']['support_volume_mm3']:,.0f} mm³")
    expect(volume.locator("td").nth(1)).to_have_text(f"{entry['input']['support_volume_mm3']:,.0f} mm³")
    expect(scores.locator('tr[data-objective="support_contact_mm2"] td').nth(0)).to_contain_text("mm²")
    expect(scores.locator('tr[data-objective="build_height_mm"] td').nth(0)).to_have_text(
        f"{entry['chosen']['build_height_mm']:.1f} mm"
    )
    expect(scores.locator('tr[data-objective="build_time_s"]')).to_contain_text("min")
    turned = canvas_pixels(page, ".orient-canvas")
    assert changed_share(as_in_file, turned) > 0.01, "the canvas shows the part as the preset turns it"
    assert unlabelled_controls(page) == []
    shoot(page, "upload-orientation-preview")

    # Another preset drops the preview: the file's own orientation again, no scores.
    page.get_by_label("Build direction").select_option("fastest")
    expect(page.locator("#orient-result")).to_be_empty()
    expect(page.locator("#orient-note")).to_contain_text("Shown as in the file")
    page.get_by_label("Build direction").select_option("min-support")
    page.get_by_role("button", name="Preview orientation").click()
    expect(chosen).to_contain_text(f"({shown_turn})", timeout=SLICE_TIMEOUT_MS)
    assert len(orient_jobs(stack)) == 2

    page.get_by_role("button", name="Slice").click()
    page.wait_for_url("**/#/jobs/*")
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SLICE_TIMEOUT_MS)
    sliced = stack.job(page.url.rsplit("/", 1)[1])
    assert sliced["mode"] == "planar"
    assert sliced["settings"] == {"orient.mode": "none", "orient.rotate_deg": report["rotate_deg"]}
    placed = sliced["report"]["parts"][0]
    assert placed["size_mm"] == pytest.approx(report["parts"][0]["size_mm"], abs=1e-6)
    assert placed["offset_mm"] == pytest.approx(report["parts"][0]["offset_mm"], abs=1e-6)
    assert sliced["report"]["orientation"][0]["mode"] == "rotate"

    # The Jobs list holds the sliced job, not the two previews (nor does the printer queue's job list).
    page.get_by_role("link", name="Jobs", exact=True).click()
    expect(page.locator(f'#jobs-table tr[data-job="{sliced["id"]}"]')).to_be_visible()
    previews = [j["id"] for j in orient_jobs(stack)]
    assert len(previews) == 2
    for preview in previews:
        expect(page.locator(f'#jobs-table tr[data-job="{preview}"]')).to_have_count(0)
    page.get_by_role("link", name="Farm", exact=True).click()
    choices = page.locator("#send-job option")
    expect(choices.first).to_be_attached()
    assert job["id"] not in choices.evaluate_all("options => options.map((o) => o.value)")

    # The orient job's own page: the choice and its scores, no G-code to send to the printer queue.
    page.goto(f"{stack.url}/#/jobs/{job['id']}")
    expect(page.locator("#job-status")).to_have_text("succeeded")
    expect(page.locator("#report-summary")).to_contain_text("An orientation preview")
    expect(page.locator("#report-summary")).to_contain_text(f"({shown_turn})")
    expect(page.locator("#report-summary table.orient-scores")).to_contain_text("Support volume")
    expect(page.get_by_role("button", name="Download Report (JSON)")).to_be_visible()
    expect(page.get_by_role("button", name="Send to the printer queue")).to_have_count(0)


def test_a_bad_file_preview_says_what_is_wrong(stack: Stack, watched: Any, tmp_path: Path) -> None:
    page = watched.page
    watched.console.allow(r"Failed to load resource: the server responded with a status of 4\d\d .*?/v1/jobs")
    sign_in(page, stack.url, stack.token())

    drop_file(page, ".drop-zone", "notes.stl", b"these are my notes, not a mesh\n" * 10)
    page.get_by_role("button", name="Preview orientation").click()
    refused = page.locator("#orient-problem .problem")
    expect(refused).to_contain_text("The orientation preview was refused")
    expect(refused).to_contain_text("notes.stl")
    expect(page.locator("#file-error")).to_contain_text("notes.stl")

    flat = tmp_path / "flat.stl"
    triangle = struct.pack("<12fH", 0, 0, 0, 0, 0, 0, 10, 0, 0, 0, 10, 0, 0)
    flat.write_bytes(b"flat".ljust(80, b" ") + struct.pack("<I", 1) + triangle)
    page.get_by_label("Model file").set_input_files(str(flat))
    expect(page.locator("#orient-problem")).to_be_empty()
    page.get_by_role("button", name="Preview orientation").click()
    failed = page.locator("#orient-problem-box")
    title = "The orientation could not be previewed: the job failed in stage ingest"
    expect(failed).to_contain_text(title, timeout=SLICE_TIMEOUT_MS)
    (job,) = [j for j in orient_jobs(stack) if j["source_name"] == "flat.stl"]
    reason = stack.wait_finished(job["id"])["error"]["reason"]
    expect(failed).to_contain_text(reason)
    expect(page.locator("#file-error")).to_have_text(reason)
    expect(page.locator("#orient-result")).to_be_empty()
    shoot(page, "upload-orientation-preview-failed")
