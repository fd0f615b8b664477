"""The farm page in Chromium with the virtual printer as ``pentaslice up --with-printer`` runs it
(``pentaslice-sim`` on a pty and ``pentaslice-agent`` for it): a job sent to the queue from the
page prints with its progress rising, live; pause, resume and cancel reach the printer; the bed is
then confirmed clear and the printer is idle again."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from livekit import Process, wait_until
from playwright.sync_api import Page, expect
from webkit import ADMIN_TOKEN, MODELS, Stack, running_stack, shoot, sign_in

from pentaslice_sim.testing import spawn_sim
from pentaslice_worker.virtual_printer import VIRTUAL_PRINTER, agent_command, ensure_printer

# Simulated time runs 30x faster: pi_3mm's ~20 min print lasts ~40 s, long enough to act on it.
SIM_FLAGS = ("--axes", "5", "--time-scale", "0.03", "--heat-rate", "100")
LIVE_TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def farm(redis_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    home = tmp_path_factory.mktemp("web-farm")
    with running_stack(redis_url, home, PENTASLICE_FARM_TICK_S="0.2", PENTASLICE_LEASE_S="20") as stack:
        yield stack


def percent_shown(page: Page) -> float:
    text = page.locator("#printers .printer .progress-line").first.text_content() or ""
    found = re.match(r"([\d.]+) %", text)
    return float(found.group(1)) if found else -1.0


def test_farm_page_shows_the_virtual_printer_printing(farm: Stack, watched: Any, tmp_path: Path) -> None:
    if not (MODELS / "pi_3mm.stl").exists():
        pytest.skip(f"shared test models not found at {MODELS}")
    # Sliced for the virtual printer's profile, so the queue matches it there (kinematics, nozzle).
    job = farm.wait_finished(farm.upload(MODELS / "pi_3mm.stl", printer="five-axis-ac")["id"])
    assert job["status"] == "succeeded", job["error"]
    printer_id, key = ensure_printer(farm.url, ADMIN_TOKEN, tmp_path / "virtual_printer.json")

    with spawn_sim(*SIM_FLAGS) as sim:
        argv = agent_command(farm.url, printer_id, sim.port, tmp_path / "agent")
        agent = Process(argv, {**os.environ, "PENTASLICE_AGENT_KEY": key}, tmp_path / "agent.log")
        try:
            run_farm_page(farm, watched.page, job)
        except BaseException:
            print(f"agent log:\n{agent.log()[-3000:]}")
            raise
        finally:
            agent.stop()


def run_farm_page(farm: Stack, page: Page, job: dict[str, Any]) -> None:
    sign_in(page, farm.url, farm.token())
    page.get_by_role("link", name="Farm").click()
    card = page.locator("#printers .printer").filter(has_text=VIRTUAL_PRINTER)
    expect(card).to_contain_text("Marlin", timeout=LIVE_TIMEOUT_MS)  # the agent registered its firmware
    expect(card.locator(".badge")).to_have_text("idle")
    expect(card).to_contain_text("xyzac-trt")
    expect(page.locator("#farm-live")).to_contain_text("Live")

    page.get_by_label("Job", exact=True).select_option(job["id"])
    page.get_by_role("button", name="Send to the queue").click()
    expect(page.locator("#send-result")).to_contain_text("Sent: print")

    expect(card.locator(".badge")).to_have_text("printing", timeout=LIVE_TIMEOUT_MS)
    expect(card.locator(".current-print")).to_have_text("pi_3mm.stl")
    first = wait_until(lambda: (p := percent_shown(page)) > 0 and p, 30, "progress on the printer card", 0.1)
    higher = wait_until(lambda: (p := percent_shown(page)) > first and p, 30, "the progress to rise", 0.1)
    assert higher > first
    expect(card.locator(".temperatures")).to_contain_text("°C")
    row = page.locator("#queue tr").filter(has_text="pi_3mm.stl")
    expect(row).to_have_attribute("data-state", "printing")
    shoot(page, "farm-printing")

    row.get_by_role("button", name="Pause pi_3mm.stl").click()
    expect(row).to_have_attribute("data-state", "paused", timeout=LIVE_TIMEOUT_MS)
    expect(card.locator(".badge")).to_have_text("paused")
    row.get_by_role("button", name="Resume pi_3mm.stl").click()
    expect(row).to_have_attribute("data-state", "printing", timeout=LIVE_TIMEOUT_MS)
    resumed = percent_shown(page)
    wait_until(lambda: percent_shown(page) > resumed, 30, "the resumed print to go on", 0.1)

    row.get_by_role("button", name="Cancel pi_3mm.stl").click()
    expect(row).to_have_attribute("data-state", "canceled", timeout=LIVE_TIMEOUT_MS)
    expect(card.locator(".badge")).to_have_text("needs bed clear", timeout=LIVE_TIMEOUT_MS)
    card.get_by_role("button", name="Bed is clear").click()
    expect(card.locator(".badge")).to_have_text("idle", timeout=LIVE_TIMEOUT_MS)
    shoot(page, "farm-after-cancel")
