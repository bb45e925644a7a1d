"""A real headless Chromium (Debian's package) driven by Playwright, for the dashboard tests.

Playwright cannot download its own browsers here, so it runs /usr/bin/chromium
(scripts/bootstrap.sh installs it). Every page records console errors, uncaught
exceptions and the URL of every request it makes, so a test can assert there were
none of the first two and that all requests stayed on the daemon's host.

Screenshots: set DASHBOARD_SCREENSHOTS=docs/dashboard to write the PNGs that
docs/dashboard.md shows (read here, before the ICOCAL_* isolation runs).
"""

from __future__ import annotations

import io
import multiprocessing
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from PIL import Image
from playwright.sync_api import Browser, ConsoleMessage, Page, Playwright, sync_playwright

from tests.support.env import isolate_icocal_environment

CHROMIUM = os.environ.get("DASHBOARD_CHROMIUM", "/usr/bin/chromium")
SCREENSHOTS = os.environ.get("DASHBOARD_SCREENSHOTS", "")
DESKTOP = {"width": 1280, "height": 800}
PHONE = {"width": 390, "height": 844}


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    isolate_icocal_environment(monkeypatch)


@pytest.fixture(scope="module", autouse=True)
def _no_process_outlives_its_daemon() -> Iterator[None]:
    yield
    left = [(p.name, p.pid) for p in multiprocessing.active_children()]
    assert not left, f"worker processes left running after the daemon stopped: {left}"


@pytest.fixture(scope="package")
def playwright() -> Iterator[Playwright]:
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="package")
def browser(playwright: Playwright) -> Iterator[Browser]:
    if shutil.which(CHROMIUM) is None:
        message = f"no Chromium at {CHROMIUM}: scripts/bootstrap.sh installs Debian's chromium"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
    browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
    yield browser
    browser.close()


@dataclass
class WatchedPage:
    """A page and what it did: console errors, uncaught exceptions, requested URLs."""

    page: Page
    base_url: str
    errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)

    def foreign_requests(self) -> list[str]:
        ok = (self.base_url + "/", "data:", "blob:")
        return [u for u in self.requests if not u.startswith(ok) and u != self.base_url]

    def screenshot(self, name: str, *, top_of: str | None = None) -> None:
        """The viewport as docs/dashboard.md shows it, optionally scrolled to an element.

        Saved with a 64-colour palette: the page's flat colours survive, the file is
        a third of Chromium's size, and the repository stays small.
        """
        if not SCREENSHOTS:
            return
        if top_of is not None:
            self.page.locator(top_of).evaluate("e => e.scrollIntoView({block: 'start'})")
        out = Path(SCREENSHOTS)
        out.mkdir(parents=True, exist_ok=True)
        image = Image.open(io.BytesIO(self.page.screenshot()))
        image.convert("RGB").quantize(colors=64).save(out / f"{name}.png", optimize=True)


def watch(browser: Browser, base_url: str, viewport: dict[str, int] = DESKTOP) -> WatchedPage:
    context = browser.new_context(viewport=viewport)  # type: ignore[arg-type]
    page = context.new_page()
    watched = WatchedPage(page, base_url)

    def on_console(message: ConsoleMessage) -> None:
        if message.type == "error":
            watched.errors.append(f"console: {message.text}")

    page.on("console", on_console)
    page.on("pageerror", lambda exc: watched.errors.append(f"uncaught: {exc}"))
    page.on("request", lambda request: watched.requests.append(request.url))
    page.set_default_timeout(30_000)
    return watched
