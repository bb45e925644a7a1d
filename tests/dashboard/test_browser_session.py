"""The dashboard in a real Chromium, on a daemon with a simulated bench of 3 devices.

One session is started from the page (serials entered the way a barcode scanner types
them), followed live while the virtual operator turns the fixture, its event stream
cut half way by a relay between browser and daemon, and read to the results. The
tests below check what the page showed against what the daemon recorded.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, expect

from tests.dashboard.conftest import PHONE, WatchedPage, watch
from tests.dashboard.proxy import Relay, relay_to
from tests.e2e.harness import HOLD_S, LiveDaemon, live_daemon, read_events

DEVICES = 5  # the fewest the batch view marks outliers for
DROP_AFTER_FACES = 5  # every device has this many when the relay cuts the stream

# Records every value the page shows in a faces counter, as the DOM changes (no polling).
RECORD_COUNTS = """() => {
  window.__faceCounts = [];
  const note = () => {
    const counts = [...document.querySelectorAll('[data-testid=faces-count]')]
      .map((e) => Number(e.textContent));
    if (counts.length) window.__faceCounts.push(counts);
  };
  new MutationObserver(note).observe(document.body, {subtree: true, childList: true,
    characterData: true});
}"""


@dataclass
class Observed:
    session_id: str
    serials: dict[str, str]
    face_counts: list[list[int]]
    page_order: dict[str, list[int]]
    server_events: list[Any]
    session: dict[str, Any]
    resumed_status: str
    stream_heads: list[Any]
    cut: int
    live_cells: list[int]
    watched: WatchedPage
    errors_before_drop: list[str]
    focus_after_enter: str | None


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(DEVICES) as d:
        yield d


@pytest.fixture(scope="module")
def relay(daemon: LiveDaemon) -> Iterator[Relay]:
    with relay_to(daemon.url) as r:
        yield r


@pytest.fixture(scope="module")
def run(browser: Browser, daemon: LiveDaemon, relay: Relay) -> Iterator[Observed]:
    w = watch(browser, relay.url)
    page = w.page
    page.goto(relay.url + "/")
    fields = page.locator("form.start input[data-device]")
    expect(fields).to_have_count(DEVICES)
    w.screenshot("bench")
    device_ids = [fields.nth(i).get_attribute("data-device") or "" for i in range(DEVICES)]
    serials = {dev: f"DASH-{i}" for i, dev in enumerate(device_ids)}
    # A scanner types the code and presses Enter: the next slot's field takes the focus.
    fields.nth(0).click()
    page.keyboard.type(serials[device_ids[0]])
    page.keyboard.press("Enter")
    focus_after_enter = page.evaluate("document.activeElement.dataset.device")
    for dev in device_ids[1:]:
        page.keyboard.type(serials[dev])
        page.keyboard.press("Enter")
    page.fill("input[name=hold]", str(HOLD_S))
    page.get_by_role("button", name="Start session").click()
    page.wait_for_selector(".device-card")
    session_id = page.url.rsplit("/", 1)[-1]
    page.evaluate(RECORD_COUNTS)

    page.wait_for_function(
        "n => { const c = [...document.querySelectorAll('[data-testid=faces-count]')];"
        " return c.length && c.every((e) => Number(e.textContent) >= n); }",
        arg=DROP_AFTER_FACES,
    )
    w.screenshot("session-live")
    live_cells = [int(n) for n in page.get_by_test_id("cells-filled").all_inner_texts()]
    errors_before_drop = list(w.errors)
    cut = relay.drop_all()
    status = page.get_by_test_id("stream-status")
    expect(status).to_contain_text("resumed", timeout=60_000)
    resumed_status = status.inner_text()
    page.wait_for_selector(".results", timeout=180_000)
    page.wait_for_selector(".batch")
    w.screenshot("results", top_of="#results-title")
    face_counts = page.evaluate("window.__faceCounts")
    page_order = {
        card.get_attribute("data-device") or "": [
            int(f) for f in card.get_by_test_id("face-order").inner_text().split()
        ]
        for card in page.locator(".device-card").all()
    }
    with daemon.client() as client:
        server_events = read_events(client, session_id)
        session = client.get(f"/v1/sessions/{session_id}").json()
    yield Observed(
        session_id,
        serials,
        face_counts,
        page_order,
        server_events,
        session,
        resumed_status,
        relay.event_stream_heads(),
        cut,
        live_cells,
        w,
        errors_before_drop,
        focus_after_enter,
    )
    w.page.context.close()


# What Chromium logs itself when the relay cuts the stream: expected, not the page's fault.
CUT_STREAM = "Failed to load resource: net::ERR_INCOMPLETE_CHUNKED_ENCODING"


def page_errors(run: Observed) -> list[str]:
    return [e for e in run.watched.errors if CUT_STREAM not in e]


def test_page_loads_without_errors_and_talks_only_to_the_daemon(run: Observed) -> None:
    assert run.errors_before_drop == []
    assert page_errors(run) == []
    assert run.watched.foreign_requests() == []
    assert any(u.endswith("/ui/vendor/preact/preact.module.js") for u in run.watched.requests)


def test_a_scanned_serial_moves_to_the_next_slot_instead_of_submitting(run: Observed) -> None:
    second = list(run.serials)[1]
    assert run.focus_after_enter == second


def test_the_session_started_from_the_page_runs_with_the_entered_serials(run: Observed) -> None:
    assert run.session["state"] == "completed", run.session["reason"]
    assert {d["device_id"]: d["serial"] for d in run.session["devices"]} == run.serials
    assert run.session["hold_s"] == HOLD_S


def test_faces_turn_captured_one_by_one_as_the_operator_turns_the_fixture(run: Observed) -> None:
    per_device = list(zip(*run.face_counts, strict=True))
    assert len(per_device) == DEVICES
    for counts in per_device:
        assert list(counts) == sorted(counts), "a face count went down"
        seen = set(counts)
        assert min(seen) == 0
        assert max(seen) == 20
        # Captures show as they happen, not all at the end: faces that land in one
        # poll render together, and so do those that came while the stream was cut.
        assert len(seen) >= 10, sorted(seen)


def test_a_dropped_stream_resumes_from_the_last_event_without_loss_or_repeat(
    run: Observed,
) -> None:
    assert run.cut >= 1
    heads = run.stream_heads
    assert len(heads) >= 2
    assert "last-event-id" not in heads[0].headers
    resumed_from = int(heads[1].headers["last-event-id"])
    assert resumed_from > 0
    assert f"after event {resumed_from}" in run.resumed_status
    # Every token travelled as a header, never in the URL.
    assert all("token" not in h.path for h in heads)
    server_order: dict[str, list[int]] = defaultdict(list)
    for event in run.server_events:
        if event.type == "face":
            server_order[event.data["device_id"]].append(event.data["face"])
    assert run.page_order == dict(server_order)
    for order in run.page_order.values():
        assert sorted(order) == list(range(1, 21))


def test_the_results_show_each_verdict_the_daemon_stored(run: Observed) -> None:
    page = run.watched.page
    for device in run.session["devices"]:
        unit = page.locator(f".unit-result[data-serial='{device['serial']}']")
        for result in device["results"]:
            verdict = unit.locator(f".sensor-result[data-sensor={result['sensor']}] .verdict")
            word = "accepted" if result["accepted"] else "rejected"
            expect(verdict).to_contain_text(word)
        # 20 faces, before and after the fit.
        expect(unit.locator("figure.bars rect.after")).to_have_count(20)
        expect(unit.locator("figure.bars rect.before")).to_have_count(20)
        # The magnetometer's residuals against direction: one bar per cell it reached.
        mag = next(r for r in device["results"] if r["sensor"] == "mag")
        cells = len(mag["quality"]["directions"])
        expect(unit.locator("figure.directions rect")).to_have_count(cells)
        # The gyroscope's K: the number of turns it came from, as the daemon counted them.
        gyro = next(r for r in device["results"] if r["sensor"] == "gyro")
        used = gyro["quality"]["transitions_used"]
        expect(unit.locator(".sensor-result[data-sensor=gyro]")).to_contain_text(
            f"K from {used} turns"
        )
        # The accelerometer's temperature range, always; why no coefficient, when none.
        temperature = next(r for r in device["results"] if r["sensor"] == "accel")["quality"][
            "temperature"
        ]
        line = unit.locator(".sensor-result[data-sensor=accel] .temperature")
        expect(line).to_contain_text(f"{temperature['min_c']:.1f}")
        if not temperature["observable"]:
            expect(line).to_contain_text(temperature["reason"])
    expect(page.locator(".batch-table tbody tr").first).to_be_visible()
    run.watched.screenshot("batch", top_of="#batch-title")


def test_the_batch_view_marks_units_beyond_median_plus_minus_k_mad(run: Observed) -> None:
    page = run.watched.page
    # The page's own function, run in the browser on numbers with a known answer:
    # median 1.0, MAD 0.01 (x 1.4826), so 1.5 lies 33 scaled MADs out and 1.01 inside.
    verdicts = page.evaluate(
        """async () => {
          const { spread } = await import('/ui/js/batch.js');
          const values = [1.0, 1.01, 0.99, 1.0, 1.5];
          const s = spread(values, 3);
          return values.map(s.outlier);
        }"""
    )
    assert verdicts == [False, False, False, False, True]
    # On the session's units: what is marked is what median +/- 3 MAD says.
    cells = page.locator(".batch-table td[data-outlier]")
    marked = page.locator(".batch-table td[data-outlier=yes]")
    assert cells.count() > 0
    text = page.get_by_test_id("outlier-count").inner_text()
    n = marked.count()
    assert text == ("No unit lies outside the band." if n == 0 else text)
    if n:
        assert text.startswith(f"{n} value")
        expect(marked.first).to_contain_text("\u25b2")


def test_the_coverage_map_shows_the_cells_the_daemon_counts(run: Observed) -> None:
    page = run.watched.page
    assert len(run.live_cells) == DEVICES
    assert any(n > 0 for n in run.live_cells), "no cell was covered a third of the way in"
    for device in run.session["devices"]:
        cells = device["mag_cells"]
        assert len(cells) == 192
        filled = cells.count("1")
        assert filled / len(cells) == pytest.approx(device["mag_coverage"])
        card = page.locator(f".device-card[data-device='{device['device_id']}']")
        expect(card.locator("canvas")).to_have_attribute("data-filled", str(filled))


def test_an_export_downloads_from_the_results(run: Observed) -> None:
    page = run.watched.page
    serial = next(iter(run.serials.values()))
    unit = page.locator(f".unit-result[data-serial='{serial}']")
    with page.expect_download() as info:
        unit.get_by_role("button", name="YAML").click()
    download = info.value
    assert download.suggested_filename == f"{serial}-calibration.yaml"
    text = Path(download.path()).read_text(encoding="utf-8")
    assert f"serial: {serial}" in text


def test_unit_history_lists_the_sessions_calibrations(run: Observed) -> None:
    page = run.watched.page
    serial = next(iter(run.serials.values()))
    page.get_by_role("link", name="Unit history").click()
    page.get_by_label("Serial").fill(serial)
    page.get_by_role("button", name="Search").click()
    rows = page.locator("table.history tbody tr")
    expect(rows).to_have_count(3)  # accel, gyro, mag
    expect(rows.first).to_contain_text(run.session_id)
    run.watched.screenshot("history")
    assert page_errors(run) == []


def test_the_session_view_fits_a_phone(browser: Browser, run: Observed, relay: Relay) -> None:
    w = watch(browser, relay.url, PHONE)
    w.page.goto(f"{relay.url}/#/session/{run.session_id}")
    w.page.wait_for_selector(".results")
    width = w.page.evaluate("document.documentElement.scrollWidth")
    assert width <= PHONE["width"], f"the page is {width} px wide on a {PHONE['width']} px phone"
    w.screenshot("phone-session")
    assert w.errors == []
    w.page.context.close()
