"""The dashboard against a daemon with tokens: it asks for one, and says why one fails."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, expect

from icocal.api.tokens import generate_token, hash_token
from tests.dashboard.conftest import WatchedPage, watch
from tests.e2e.harness import LiveDaemon, live_daemon

TOKENS = {scope: generate_token() for scope in ("operator", "reader", "admin")}


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    entries = [
        {"name": f"{scope}-token", "sha256": hash_token(token), "scopes": [scope]}
        for scope, token in TOKENS.items()
    ]
    with live_daemon(2, auth={"tokens": entries}) as d:
        yield d


@pytest.fixture
def page(browser: Browser, daemon: LiveDaemon) -> Iterator[WatchedPage]:
    w = watch(browser, daemon.url)
    w.page.goto(daemon.url + "/")
    yield w
    w.page.context.close()


def sign_in(w: WatchedPage, token: str) -> None:
    w.page.get_by_label("Token").fill(token)
    w.page.get_by_role("button", name="Use this token").click()


def test_the_page_asks_for_a_token_before_it_asks_for_anything_else(page: WatchedPage) -> None:
    expect(page.page.get_by_role("heading", name="Sign in")).to_be_visible()
    page.screenshot("sign-in")
    api_calls = [u for u in page.requests if "/v1/" in u]
    assert api_calls == [page.base_url + "/v1/info"]
    assert page.errors == []


def test_a_wrong_token_gets_a_sentence_not_a_blank_page(page: WatchedPage) -> None:
    sign_in(page, generate_token())
    problem = page.page.get_by_test_id("auth-problem")
    expect(problem).to_have_text(
        "The daemon did not accept this token. Check it and enter it again."
    )
    expect(page.page.get_by_label("Token")).to_be_visible()  # asked again
    page.screenshot("sign-in-refused")
    stored = page.page.evaluate("window.localStorage.getItem('icocal.token')")
    assert stored is None  # a refused token is not kept
    # The browser logs the refused requests (401) itself; nothing else may go wrong.
    assert [e for e in page.errors if "401" not in e] == []


def test_a_reader_sees_the_bench_but_is_told_it_cannot_start_sessions(page: WatchedPage) -> None:
    sign_in(page, TOKENS["reader"])
    expect(page.page.locator("table.devices tbody tr")).to_have_count(2)
    expect(page.page.get_by_text("Starting a session needs a token with the operator scope."))
    expect(page.page.get_by_role("button", name="Start session")).to_have_count(0)
    # Kept in the browser: a reload needs no new sign-in.
    page.page.reload()
    expect(page.page.locator("table.devices tbody tr")).to_have_count(2)
    assert page.page.evaluate("window.localStorage.getItem('icocal.token')") == TOKENS["reader"]
    assert all(TOKENS["reader"] not in u for u in page.requests)  # never in a URL


def test_an_operator_only_token_hears_which_scope_the_bench_needs(page: WatchedPage) -> None:
    sign_in(page, TOKENS["operator"])
    expect(page.page.get_by_role("alert")).to_contain_text("it needs the reader scope")


def test_an_admin_may_start_sessions(page: WatchedPage) -> None:
    sign_in(page, TOKENS["admin"])
    expect(page.page.get_by_role("button", name="Start session")).to_be_visible()
    assert [e for e in page.errors if "403" not in e and "404" not in e] == []
