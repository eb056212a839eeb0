"""A real headless Chromium: the participant page (code entry, scene canvas, practice UI, the
questionnaire) and the experimenter dashboard; screenshots go to docs/screenshots/."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from webkit import decode_frame, placeholder_round_factory, small_study

from app.web import WebApp, serve

CHROMIUM = Path("/usr/bin/chromium")
FULL = {"width": 1280, "height": 720}
SMALL = {"width": 480, "height": 270}
SHOTS = Path(__file__).resolve().parents[1] / "docs" / "screenshots"
ARGS = [
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="Debian chromium is not installed at /usr/bin/chromium (apt-get install chromium)",
    ),
]


@pytest.fixture
def app(tmp_path: Path) -> Iterator[WebApp]:
    web = serve(
        small_study(practice_s=600.0),
        sessions="thread",
        port=0,
        experimenter_port=0,
        data_root=tmp_path / "studies",
        make_round=placeholder_round_factory(0.3),
        token="browser-test-token",
        track_dir=None,
        block=False,
        verbose=False,
    )
    yield web
    web.stop()


def _field(page, label: str):  # type: ignore[no-untyped-def]
    """The input next to a viser label (viser's <label for> does not point at mantine's input id)."""
    row = page.locator("div.mantine-Flex-root", has=page.locator(f"label:text-is('{label}')"))
    return row.locator("input").first


def _shoot(page, name: str) -> None:  # type: ignore[no-untyped-def]
    """Notifications closed, full size, a moment to render, a screenshot, then small again.

    Between screenshots the page runs at 480x270: SwiftShader renders every frame on the CPU, and
    input events wait for frames."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        button.click(force=True)
    page.set_viewport_size(FULL)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(SHOTS / name))
    page.set_viewport_size(SMALL)


def _t(label: str, t0: list[float]) -> None:
    print(f"{label}: {time.perf_counter() - t0[0]:.1f} s")


def test_participant_page_and_dashboard_in_chromium(app: WebApp) -> None:
    from playwright.sync_api import sync_playwright

    P01 = app.manager.create_participant("P01")[1]
    SHOTS.mkdir(parents=True, exist_ok=True)
    frames: list[bytes] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        ctx = browser.new_context(viewport=SMALL)  # one profile: one localStorage
        t0 = [time.perf_counter()]
        try:
            page = ctx.new_page()
            page.on(
                "websocket",
                lambda ws: ws.on(
                    "framereceived", lambda f: frames.append(f) if isinstance(f, bytes) else None
                ),
            )
            page.goto(app.participant_url)
            page.get_by_text("Please enter the participant code").wait_for(timeout=15000)
            _field(page, "Participant code").fill(P01)
            page.wait_for_timeout(300)
            page.get_by_role("button", name="Start", exact=True).click(force=True)  # reaches Python
            page.get_by_text("time left").first.wait_for(timeout=15000)  # the practice's counter
            assert page.get_by_text("Grasps:").count() >= 1
            assert page.locator("canvas").count() >= 1
            page.wait_for_timeout(3000)  # the first WebGL frame takes 4-5 s on SwiftShader
            _shoot(page, "participant.png")
            _t("participant screenshot", t0)

            page.close()  # the session pauses; the browser keeps the code in localStorage

            dash = ctx.new_page()
            dash.goto(app.experimenter_url)
            dash.get_by_text("Enter the token").wait_for(timeout=15000)
            assert dash.get_by_role("button", name="Skip practice").count() == 0  # nothing before the token
            _field(dash, "Token").fill(app.token)
            dash.wait_for_timeout(300)
            dash.get_by_role("button", name="Log in").click(force=True)
            dash.get_by_role("button", name="Skip practice").wait_for(timeout=15000)
            dash.locator("td", has_text="P01").first.wait_for(timeout=5000)  # the sessions table
            dash.wait_for_timeout(2000)
            _shoot(dash, "dashboard.png")
            _t("dashboard screenshot", t0)
            dash.get_by_role("button", name="Skip practice").click(force=True)
            dash.close()

            # a reload: the same browser comes back without typing the code, and does a round
            page = ctx.new_page()
            page.goto(app.participant_url)
            page.get_by_role("button", name="Start round").wait_for(timeout=15000)
            assert page.get_by_text("Please enter the participant code").count() == 0
            page.get_by_role("button", name="Start round").click(force=True)
            page.get_by_text("The robot contributed").wait_for(timeout=15000)
            _shoot(page, "questionnaire.png")
            _t("questionnaire screenshot", t0)
            # the mouse hand's grab key, pressed by habit, rates nothing (the first rating button has
            # the focus); Enter asks for the missing ratings; digits rate the statements in order
            page.keyboard.press("Space")
            page.wait_for_timeout(500)
            page.keyboard.press("Enter")
            page.get_by_text("Please rate every statement (missing: 1, 2, 3)").wait_for(timeout=15000)
            assert re.findall(r"Your rating: (\S+)", page.inner_text("body")) == ["\u2014"] * 3
            for key in ("Digit7", "Digit5", "Digit3"):
                page.keyboard.press(key)
                page.wait_for_timeout(400)
            page.get_by_text("Your rating: 3").wait_for(timeout=15000)
            assert re.findall(r"Your rating: (\S+)", page.inner_text("body"))[:3] == ["7", "5", "3"]
        finally:
            browser.close()
    assert (SHOTS / "participant.png").stat().st_size > 20_000
    assert (SHOTS / "dashboard.png").stat().st_size > 20_000
    # what the browser received never names the behaviour
    assert frames
    for f in frames:
        _, inner, _ = decode_frame(f)
        assert b"rigid" not in inner.lower() and b"compliant" not in inner.lower()
    assert os.path.getsize(SHOTS / "questionnaire.png") > 20_000
