"""Triggered mode from the page: "face N is down" captures that face; Cancel ends the session."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, expect

from tests.dashboard.conftest import watch
from tests.e2e.harness import HOLD_S, LiveDaemon, live_daemon, wait_until

# As tests/e2e/test_triggered_e2e.py: slow enough that the daemon's samples trail the
# simulated fixture by less than a turn, so a face declared on sight is the face down.
SPEED = 8.0


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(1, speed=SPEED) as d:
        yield d


def test_an_operator_declares_the_face_down_and_cancels(
    browser: Browser, daemon: LiveDaemon
) -> None:
    w = watch(browser, daemon.url)
    page = w.page
    page.on("dialog", lambda dialog: dialog.accept())  # "Cancel this session?"
    page.goto(daemon.url + "/")
    page.locator("form.start input[data-device]").first.fill("TRIG-0")
    page.get_by_label("Mode").select_option("triggered")
    page.fill("input[name=hold]", str(HOLD_S))
    page.get_by_role("button", name="Start session").click()
    expect(page.get_by_test_id("session-state")).to_have_text("collecting")

    with daemon.client() as client:
        face = wait_until(
            lambda: client.get("/v1/simulation/fixture").json()["face"], 30, "the fixture resting"
        )
    page.get_by_label("Face down").fill(str(face))
    page.get_by_role("button", name=f"Face {face} is down").click()
    expect(page.get_by_role("status")).to_contain_text(f"Face {face} declared")
    expect(page.get_by_role("status")).to_contain_text("pending")
    captured = page.locator(f"g.face[data-face='{face}']")
    expect(captured).to_have_attribute("data-state", "captured", timeout=30_000)
    expect(page.get_by_test_id("faces-count")).to_have_text("1")
    w.screenshot("session-triggered")

    page.get_by_role("button", name="Cancel session").click()
    expect(page.get_by_test_id("session-state")).to_have_text("cancelled", timeout=30_000)
    with daemon.client() as client:
        sessions = client.get("/v1/sessions").json()
    assert [s["state"] for s in sessions] == ["cancelled"]
    assert w.errors == []
    assert w.foreign_requests() == []
    w.page.context.close()
