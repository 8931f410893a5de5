"""Several vehicles in one dashboard (#20): two ``groundstation onboard`` processes (simulated
vehicles, real trackers) and one ``groundstation --remote … --remote …`` dashboard, the operator in
a real browser. The vehicle list shows both; commands go only to the selected one, whose name is
on Launch and Abort.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from groundstation.bench import ARGS, CHROMIUM

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
if not Path(CHROMIUM).exists():
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

from test_link_e2e import SHOTS, Program  # noqa: E402
from waiting import free_port, wait_for  # noqa: E402

from groundstation.link.remote import RemoteRuntime  # noqa: E402
from groundstation.link.session import open_session  # noqa: E402

NAMES = ("quad1", "quad2")


def tg_field(page):
    """The Tg input (viser's label ``for`` does not point at it, see test_dashboard_e2e)."""
    return page.locator("label", has_text="Tg [s]").locator(
        "xpath=ancestor::div[.//input][1]//input"
    )


@pytest.fixture
def fleet(tmp_path):
    token = tmp_path / "token"
    token.write_text("fleet-operator-token\n")
    endpoints = [f"tcp/127.0.0.1:{free_port()}" for _ in NAMES]
    onboards = [
        Program("onboard", "--listen", e, "--name", n, "--token-file", str(token))
        for e, n in zip(endpoints, NAMES, strict=True)
    ]
    ground = Program(
        *(a for e in endpoints for a in ("--remote", e)),
        *(a for n in NAMES for a in ("--vehicle", n)),
        "--port",
        str(free_port()),
        "--token-file",
        str(token),
    )
    session = open_session(connect=endpoints)
    watchers = {}
    try:
        url = wait_for(
            lambda: ground.said(r"evtau ground station: (http://\S+)"),
            timeout=180,
            what="the dashboard's URL",
            explain=lambda: ground.output() + "\n--- onboard:\n" + onboards[0].output(),
        ).group(1)
        for n in NAMES:
            watchers[n] = RemoteRuntime(session, n, info_timeout_s=60)
            watchers[n].start()
        yield url, watchers
    finally:
        for w in watchers.values():
            w.stop()
        session.close()
        ground.stop()
        for p in onboards:
            p.stop()


def test_two_vehicles_in_one_dashboard_commands_go_to_the_selected_one(fleet):
    url, watchers = fleet

    def tg(name):  # as the vehicle publishes it
        return watchers[name].guidance.Tg_s

    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        # the list: both vehicles, with their link and state; quad1 selected at the start
        page.get_by_text("commands go to quad1").wait_for(timeout=60000)
        for n in NAMES:
            page.get_by_role("cell", name=n).first.wait_for(timeout=30000)
        page.get_by_role("button", name="Launch quad1").wait_for(timeout=30000)
        page.get_by_role("button", name="Abort quad1").wait_for(timeout=30000)
        # select quad2: the controls are relabelled for it
        page.get_by_label("Command").click()
        page.get_by_role("option", name="quad2").click()
        page.get_by_text("commands go to quad2").wait_for(timeout=10000)
        page.get_by_role("button", name="Launch quad2").wait_for(timeout=10000)
        page.get_by_role("button", name="Abort quad2").wait_for(timeout=10000)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "fleet_quad2.png"))
        # a command reaches quad2 only: Tg 5 s applied there, quad1 keeps its own
        before = {n: tg(n) for n in NAMES}
        assert math.isclose(before["quad1"], before["quad2"]), before
        field = tg_field(page)
        field.fill("5")
        field.press("Enter")
        page.get_by_role("button", name="Apply parameters").click()
        wait_for(lambda: math.isclose(tg("quad2"), 5.0), timeout=20, what="Tg 5 s on quad2")
        assert math.isclose(tg("quad1"), before["quad1"]), tg("quad1")
        # and back: quad1 is commanded again, its Tg field shows its own value
        page.get_by_label("Command").click()
        page.get_by_role("option", name="quad1").click()
        page.get_by_role("button", name="Launch quad1").wait_for(timeout=10000)
        wait_for(
            lambda: math.isclose(float(tg_field(page).input_value()), before["quad1"]),
            timeout=10,
            what="quad1's own Tg in the field",
        )
        assert not errors, errors
        browser.close()
