"""The operator token in a real headless Chromium: without it a page watches, with it it flies.

The dashboard prints its URL with ``?token=...``; a page opened at the bare address, or with a
wrong token, sees the flight but its "Take control" is refused with one line in its panel.
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from playwright.sync_api import Browser, expect

from groundstation.analysis.dashboard_preview import PreviewRig
from groundstation.edges.dashboard.token import TOKEN_PARAM, new_token, token_matches

REFUSED = "take control: refused: this page was not opened with the operator token"


def _bare(url: str) -> str:
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}/"


def test_the_printed_url_carries_a_fresh_token() -> None:
    a, b = new_token(), new_token()
    assert a != b and len(a) >= 32
    assert token_matches(a, a)
    assert not token_matches(a[:-1], a)
    assert not token_matches("", a) and not token_matches(None, a)
    assert not token_matches("é" + a[1:], a)  # non-ASCII input is refused, not an error


def test_a_page_without_the_token_watches_but_cannot_take_control(
    rig: PreviewRig, browser: Browser
) -> None:
    rig.start_feeding()
    url = rig.url
    token = parse_qs(urlsplit(url).query)[TOKEN_PARAM]
    assert len(token) == 1 and len(token[0]) >= 32, url
    wrong = f"{_bare(url)}?{TOKEN_PARAM}={new_token()}"
    ctx = browser.new_context(viewport={"width": 1200, "height": 800})
    try:
        for address in (_bare(url), wrong):
            page = ctx.new_page()
            page.goto(address)
            page.get_by_text("You are client").wait_for(timeout=30_000)
            expect(page.get_by_text("Flight:")).to_be_visible(timeout=15_000)  # it watches
            page.get_by_role("button", name="Take control").click()
            expect(page.get_by_text(REFUSED)).to_be_visible(timeout=10_000)
            expect(page.get_by_text("Control: nobody")).to_be_visible()
            expect(page.get_by_role("button", name="Arm", exact=True)).to_be_disabled()
            assert rig.dashboard.operator_client_id == -1
            page.close()
        assert rig.dashboard.refusals == 2
        assert rig.flight.commands == []

        page = ctx.new_page()
        page.goto(url)
        page.get_by_text("You are client").wait_for(timeout=30_000)
        page.get_by_role("button", name="Take control").click()
        expect(page.get_by_text("Control: you")).to_be_visible(timeout=10_000)
        expect(page.get_by_role("button", name="Arm", exact=True)).to_be_enabled()
        assert rig.dashboard.operator_client_id >= 0
        expect(page.get_by_text(REFUSED)).to_have_count(0)
    finally:
        ctx.close()
