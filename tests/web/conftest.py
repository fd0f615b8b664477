"""Browser fixtures: Debian's Chromium driven by Playwright (no browser download), one page per test
whose console errors fail the test, and a screenshot of every page at the end of its test."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Page, Playwright, sync_playwright
from webkit import CHROMIUM, CHROMIUM_ARGS, ConsoleWatch, shoot

os.environ.setdefault("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")


@pytest.fixture(scope="session")
def playwright() -> Iterator[Playwright]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (make test does it as root)")
    with sync_playwright() as driver:
        yield driver


@pytest.fixture(scope="session")
def browser(playwright: Playwright) -> Iterator[Browser]:
    browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=list(CHROMIUM_ARGS))
    yield browser
    browser.close()


class WatchedPage:
    """A page and its console watch."""

    def __init__(self, page: Page) -> None:
        self.page = page
        self.console = ConsoleWatch(page)


@pytest.fixture
def watched(browser: Browser, request: pytest.FixtureRequest) -> Iterator[WatchedPage]:
    """A fresh page (its own context: nothing in sessionStorage); fails the test on a console error."""
    context = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    page = context.new_page()
    page.set_default_timeout(30_000)
    watched = WatchedPage(page)
    yield watched
    path = shoot(page, request.node.name)
    print(f"screenshot: {path}")
    context.close()
    unexpected = watched.console.unexpected()
    assert not unexpected, "console errors:\n" + "\n".join(unexpected)
