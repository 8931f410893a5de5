"""End-to-end: the dashboard in a real browser (Debian chromium driven by Playwright).

The station runs in this process (simulated vehicle, paced to the wall clock); the browser talks
to it over viser's websocket like any operator's. Screenshots of the main states go to
``artifacts/screenshots/``.
"""

from __future__ import annotations

import http.server
import math
import os
import re
import socket
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from groundstation.bench import ARGS, CHROMIUM  # as bench ui does

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
PlaywrightTimeoutError = playwright.TimeoutError
if not Path(CHROMIUM).exists():
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

from evtau.config import load_config  # noqa: E402
from evtau.geometry.lines import closest_representation, point_line_distance  # noqa: E402
from evtau.guidance.tau import shortest_tg  # noqa: E402
from groundstation.app import make_dashboard  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "artifacts" / "screenshots"
# EVTAU_DOCS_SHOTS=1 also writes them to docs/screenshots/, the README's pictures of each state
DOCS_SHOTS = ROOT / "docs" / "screenshots" if os.environ.get("EVTAU_DOCS_SHOTS") else None
# WebGL on software rendering prints performance warnings; they are not errors of ours
BENIGN = ("GPU stall", "WebGL", "THREE.", "KHR_parallel", "favicon", "DevTools")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout=20.0, what="condition", explain=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = pred()
        if value is not None and value is not False:
            return value
        time.sleep(0.05)
    extra = f" ({explain()})" if explain else ""
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}{extra}")


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as p:
        # at normal priority, as an operator's browser on the station's own computer runs: at the
        # lowest (bench ui's low_priority_chromium, which measures what a browser costs the loop)
        # it starved whenever the station's loop could not keep real time on a slow machine —
        # the panel took 35 s instead of 6 s to appear and every test timed out
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def start_station(host="127.0.0.1", token=None):
    # Tg = 4 s: a maneuver the default (PX4-SITL-like) vehicle can fly without saturating
    cfg = load_config(overrides=["guidance.Tg_s=4.0"])
    dash = make_dashboard(cfg, host=host, port=free_port(), token=token)
    dash.runtime.start()
    dash.start()
    return dash


@pytest.fixture(scope="module")
def station():
    dash = start_station()
    yield dash
    dash.stop()
    dash.runtime.stop()


class Page:
    """One browser tab on the dashboard, with its console errors collected."""

    def __init__(self, browser, dash, url=None):
        self.dash = dash
        self.page = browser.new_page(viewport={"width": 1400, "height": 900})
        self.errors: list[str] = []
        self.page.on(
            "console",
            lambda m: (
                self.errors.append(m.text)
                if m.type == "error" and not any(b in m.text for b in BENIGN)
                else None
            ),
        )
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        # this tab's client is the one newer than every client so far (a closed tab's
        # disconnect can arrive after this, so counting clients could miss the new one)
        newest = max((c.client.client_id for c in list(dash._clients.values())), default=-1)

        def connected():
            mine = [c for c in list(dash._clients.values()) if c.client.client_id > newest]
            return max(mine, key=lambda c: c.client.client_id) if mine else None

        self.page.goto(url or dash.url)
        self.client = wait_for(connected, what="the browser to connect")
        self.page.get_by_role("button", name="Launch").wait_for(timeout=20000)

    def field(self, label):
        """The input of a labelled text field (viser's label ``for`` does not point at it)."""
        return self.page.locator("label", has_text=label).locator(
            "xpath=ancestor::div[.//input][1]//input"
        )

    def dismiss_webgl_warning(self):
        """Close viser's "Software WebGL rendering detected" toast (this browser has no GPU), as
        the operator would: it covers the top left of every screenshot."""
        note = self.page.locator(".mantine-Notification-root", has_text="Software WebGL")
        try:
            while note.count():
                note.first.locator("button").first.click(timeout=2000)
                note.first.wait_for(state="detached", timeout=5000)
        except PlaywrightTimeoutError:
            pass  # (it went by itself meanwhile, or will not go: the picture shows it then)

    def shot(self, name, locator=None):
        self.dismiss_webgl_warning()
        for folder in (SHOTS, DOCS_SHOTS):
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)
                (locator or self.page).screenshot(path=str(folder / f"{name}.png"))

    def click(self, name, timeout_ms=30000):
        self.page.get_by_role("button", name=name).first.click(timeout=timeout_ms)

    def close(self):
        self.page.close()


@pytest.fixture
def page(browser, station):
    p = Page(browser, station)
    yield p
    p.close()


def state(dash):
    _, snap = dash.runtime.latest.get()
    return snap.maneuver_state if snap else None


def why(dash):
    _, snap = dash.runtime.latest.get()
    return f"state {snap.maneuver_state}: {snap.maneuver_reason}; log {dash._log[-4:]}"


def reset(dash):
    dash.runtime.abort("test reset").result(5)
    dash.runtime.maneuver.reset()


def test_page_loads_without_console_errors_and_the_event_image_updates(page, station):
    n0, t0 = station.frames_sent, time.monotonic()
    time.sleep(1.5)
    sent = station.frames_sent - n0
    rate = sent / (time.monotonic() - t0)
    # ~30 fps on an idle machine; the full suite on 2 loaded cores can halve it
    assert sent >= 10, f"the event view should refresh at ~30 fps, sent {sent} in 1.5 s"
    # the status line's "display N fps" is measured from the frames sent, not the set rate:
    # it agrees with the count
    fps = station.delivered_fps(since=t0)
    assert abs(fps - rate) <= 0.35 * rate and fps <= 31, (fps, rate)
    # the event view fills the middle of the viewport: its pixels change as events arrive
    clip = {"x": 350, "y": 220, "width": 600, "height": 420}
    first = page.page.screenshot(clip=clip)
    changed = False
    # a browser on a loaded machine can skip seconds of repaints (a fresh-clone CI saw none for
    # 8 s while the station sent its frames): 20 s before it counts as frozen
    for _ in range(50):
        time.sleep(0.4)
        if page.page.screenshot(clip=clip) != first:
            changed = True
            break
    assert changed, "the rendered event image did not change in the browser"
    page.shot("01_loaded")
    assert page.errors == []


def test_preflight_and_link_read_in_words_and_colour_without_an_emoji_font(page, station):
    """Debian's chromium has no emoji font: ✅ ❌ 🟢 drew as empty boxes (issue 19). Each check
    and the link now say PASS / FAIL / LINK in green or red."""

    def words():
        return page.page.evaluate(
            """() => [...document.querySelectorAll('b[style]')]
                .filter(b => ['PASS', 'FAIL', 'LINK', 'NO LINK', 'STALE'].includes(b.textContent))
                .map(b => [b.textContent, getComputedStyle(b).color])"""
        )

    wait_for(lambda: len(words()) >= 3 or None, what="the preflight words")
    seen = words()
    colour = {"PASS": "rgb(43, 138, 62)", "LINK": "rgb(43, 138, 62)", "FAIL": "rgb(201, 42, 42)"}
    assert any(w == "LINK" for w, _ in seen) and any(w in ("PASS", "FAIL") for w, _ in seen)
    for w, c in seen:
        assert c == colour.get(w, c), (w, c)
    panel = page.page.get_by_text("Preflight").first.locator("xpath=ancestor::div[1]")
    text = panel.inner_text()
    assert not any(ch in text for ch in "✅❌🟢🟡🔴"), text
    panel.scroll_into_view_if_needed()
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.shot("01_preflight_words", panel)


def test_track_picked_lines_with_too_few_picks_says_why_next_to_the_control(page, station):
    """Issue 19: it raised a traceback in the server log and showed the operator nothing."""
    page.client.picked_px.clear()
    page.click("Track picked lines")
    note = page.page.get_by_text("refused: pick at least 3 lines, got 0")
    note.first.wait_for(timeout=10000)
    assert note.count() >= 1
    assert any("pick at least 3 lines" in m for m in station._log), station._log[-3:]
    assert page.errors == []


def project(client, X):
    """World point → CSS pixel of the browser's viewport (three.js perspective, vertical fov)."""
    cam = client.camera
    pos, look, up = (
        np.asarray(v, dtype=float) for v in (cam.position, cam.look_at, cam.up_direction)
    )
    f = look - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(X) - pos
    x, y, z = d @ r, d @ u, d @ f
    t = np.tan(cam.fov / 2)
    ndc = np.array([x / (z * t * cam.aspect), y / (z * t)])
    return (ndc[0] + 1) / 2 * 1400, (1 - ndc[1]) / 2 * 900


def test_clicking_a_line_picks_the_line_under_the_click(page, station):
    rt = station.runtime
    cam = rt.camera
    wait_for(lambda: c if len(c := rt.detect_candidates()) >= 3 else None, what="detected lines")

    def dist(lines, uv):
        """|distance| of pixel(s) uv (2,) or (2, K) from lines, per line (and pixel)."""
        c = np.moveaxis(np.asarray(uv, dtype=float), 0, -1) - [cam.cx, cam.cy]
        return np.abs(point_line_distance(c[..., None, :], np.atleast_2d(lines))).T

    def aim():
        """The middle of the pattern stroke (the simulator's analytic segment) that the newest
        events show best: a hovering camera's gusts move some lines only along themselves, and a
        line that fires no events is not on the operator's screen either."""
        truth = rt.source.sim.ground_truth()
        ev = rt.latest.get()[1].recent_events[-3000:]  # what the operator's screen shows

        def support(i):
            a, b = truth.endpoints_px[i]
            m = np.clip((a + b) / 2.0, [5, 5], [cam.width - 6, cam.height - 6])
            on = dist(truth.hough_px[i], np.array([ev["x"], ev["y"]], dtype=float))[0] < 4
            return int((on & (np.hypot(ev["x"] - m[0], ev["y"] - m[1]) < 30)).sum()), m

        i = max(np.flatnonzero(truth.tracked & truth.visible), key=lambda j: support(j)[0])
        return i, support(i)[1]

    page.page.get_by_label("Pick lines on the image").check()
    wait_for(lambda: page.client.handles["pick"].value or None, what="pick mode on the server")
    page.client.picked_px.clear()
    # the vehicle drifts with the gusts (~10 px/s in the image) while the click travels: if the
    # stroke has left the click by the time it arrives, aim again (as an operator would; a
    # loaded machine's software-rendered browser takes long enough for it twice in a row)
    for _ in range(6):
        i, target = aim()
        station.last_pick = {}
        sx, sy = project(page.client.client, station.screen.world_from_pixel(target))
        page.page.mouse.click(sx, sy)
        pick = wait_for(lambda: station.last_pick.get("done") and station.last_pick, what="click")
        # the pixel mapping: the server saw the click where the test aimed, within 2 px
        assert np.linalg.norm(pick["uv"] - target) < 2.0, (pick["uv"], target)
        t_pick = float(pick["events"]["t"][-1]) * 1e-6
        stroke = rt.source.sim.ground_truth(t_pick).hough_px[i]
        if dist(stroke, pick["uv"])[0] < 2.0:
            break
        page.client.picked_px.clear()
    else:
        pytest.fail("the stroke kept moving away from the click")
    # and picked the line under it (the line fitted to the events around the click, or the
    # nearest detected line, snapped onto the events along it): that stroke
    got = pick["line"]
    assert got is not None, "no line picked on a stroke the events show"
    assert dist(got, pick["uv"])[0] < 3.0, (got, stroke, pick["uv"])
    c = closest_representation(got, stroke)
    assert abs(c[0] - stroke[0]) < np.radians(3) and abs(c[1] - stroke[1]) < 3.0, (got, stroke)
    page.shot("02_picked")
    page.page.get_by_label("Pick lines on the image").uncheck()
    page.client.picked_px.clear()


def test_picked_lines_once_tracked_are_no_longer_drawn_as_picks(page, station):
    """Issue 19: the picks stayed drawn over the tracked lines, and after the flight."""
    reset(station)
    truth = station.runtime.source.sim.ground_truth()
    page.client.picked_px[:] = [np.array(h) for h in truth.hough_px[truth.tracked & truth.visible]]
    assert len(page.client.picked_px) >= 3
    page.page.get_by_text(f"picked: {len(page.client.picked_px)}").wait_for(timeout=10000)
    page.click("Track picked lines")
    wait_for(lambda: not page.client.picked_px or None, what="the picks cleared once tracked")
    assert station.runtime.tracker is not None
    page.page.get_by_text("picked: 0 lines").wait_for(timeout=10000)


def test_each_browser_picks_on_its_own(browser, page, station):
    """Issue 19: the pick list was one for every browser while the pick checkbox was each one's:
    a second operator's *Track picked lines* took the first one's half-made picks."""
    other = Page(browser, station)
    try:
        truth = station.runtime.source.sim.ground_truth()
        page.client.picked_px[:] = [
            np.array(h) for h in truth.hough_px[truth.tracked & truth.visible]
        ]
        n = len(page.client.picked_px)
        assert n >= 3
        page.page.get_by_text(f"picked: {n} lines").wait_for(timeout=10000)
        # drawn on this browser's view only
        wait_for(lambda: page.client.picks_node is not None or None, what="the picks drawn")
        other.page.get_by_text("picked: 0 lines").wait_for(timeout=10000)
        assert other.client.picks_node is None and other.client.picked_px == []
        other.click("Track picked lines")
        other.page.get_by_text("refused: pick at least 3 lines, got 0").wait_for(timeout=10000)
        assert len(page.client.picked_px) == n  # the first operator's picks are untouched
        page.click("Clear picked")
        wait_for(lambda: page.client.picks_node is None or None, what="the picks no longer drawn")
    finally:
        other.close()
        page.client.picked_px.clear()


def test_invalid_tg_is_refused_with_its_reason(page, station):
    before = station.runtime.guidance.Tg_s
    field = page.field("Tg [s]")
    field.fill("-1")
    field.press("Enter")
    msg = page.page.get_by_text("refused — Tg [s]")
    msg.wait_for(timeout=5000)
    assert "out of range" in msg.inner_text() and "(0.0" in msg.inner_text()
    assert page.page.get_by_role("button", name="Apply parameters").is_disabled()
    page.shot("03_invalid_tg")
    assert station.runtime.guidance.Tg_s == before
    field.fill("abc")
    field.press("Enter")
    page.page.get_by_text("is not a number").wait_for(timeout=5000)
    field.fill(f"{before:g}")
    field.press("Enter")
    wait_for(
        lambda: not page.page.get_by_role("button", name="Apply parameters").is_disabled(),
        what="valid again",
    )


def set_goal_and_wait_ready(page, station):
    reset(station)
    rt = station.runtime
    if rt.vehicle.state().height_above_ground_m < 2.3:  # a previous test flew down: climb back
        rt.vehicle_action("takeoff", 2.5).result(5)
        # a few seconds of sim time, which a slow machine runs at a fraction of real time; by
        # the height, not the mode: a flight that ended without a line hold is in Hold already
        wait_for(
            lambda: (
                rt.vehicle.state().height_above_ground_m > 2.3
                and rt.vehicle.state().flight_mode == "HOLD"
            ),
            timeout=60,
            what="climb",
        )
    rt.goal = None
    page.click("Track pattern lines")
    wait_for(
        lambda: rt.tracker is not None and rt.goal is None and rt.output is not None or None,
        what="tracking",
    )
    page.click("Set goal")
    wait_for(lambda: rt.goal, what="the goal")
    try:
        wait_for(lambda: state(station) == "ready", timeout=20, what="ready")
    except AssertionError:
        _, snap = station.runtime.latest.get()
        raise AssertionError(f"preflight did not pass: {snap.maneuver_reason}") from None
    wait_for(
        lambda: not page.page.get_by_role("button", name="Launch").is_disabled(),
        what="Launch enabled",
    )


def launch(page, station, attempts=3):
    """Press Launch until the maneuver runs. The loop re-checks the preflight when the press
    arrives; a check can fail in between (a line the hover leaves silent), and the launch is then
    refused with the failing checks named — an operator presses again once they pass."""
    for _ in range(attempts):
        wait_for(
            lambda: not page.page.get_by_role("button", name="Launch").is_disabled(),
            what="Launch enabled",
            explain=lambda: why(station),
        )

        # the press is answered either way: the maneuver leaves "ready" (it may even be done
        # by the time a slow machine looks), or the launch is refused with a logged reason
        def answered(refusals=station.refusals["launch"]):
            if state(station) not in ("idle", "ready"):
                return "started"
            return "refused" if station.refusals["launch"] > refusals else None

        try:
            # the button can be disabled again between the check and the press (a failing
            # preflight check): then wait for it once more, saying why
            page.click("Launch", timeout_ms=5000)
        except PlaywrightTimeoutError:
            # on a slow machine a press can land after Playwright stopped waiting for it
            try:
                wait_for(lambda: answered() == "started", timeout=3, what="a late press")
            except AssertionError:
                continue
        outcome = wait_for(
            answered,
            timeout=60,
            what="the launch accepted or refused",
            explain=lambda: why(station),
        )
        if outcome == "started":
            assert state(station) in ("running", "done"), why(station)
            return
    raise AssertionError(f"the maneuver did not start: {why(station)}")


def lines_in_view(rt) -> np.ndarray:
    """The share of each tracked line's stroke inside the image, 4 px in: the vehicle holds its
    estimate's position, which drifts, and at 1 m a side of the pad lies 20 px inside."""
    gt = rt.source.ground_truth()
    uv = gt.endpoints_px[gt.tracked]
    s = np.linspace(0.0, 1.0, 41)[None, :, None]
    pts = uv[:, :1] + s * (uv[:, 1:] - uv[:, :1])
    cam, m = rt.camera, 4.0
    inside = (
        (pts[..., 0] >= m)
        & (pts[..., 0] <= cam.width - 1 - m)
        & (pts[..., 1] >= m)
        & (pts[..., 1] <= cam.height - 1 - m)
    )
    return inside.mean(axis=1)


def fly_until_done(page, station, shots=False):
    """Launch and wait for the maneuver to end; the final snapshot. A flight aborted because
    the tracker lost its lines (a safe end: the vehicle holds) is flown once more and said in
    a warning, with how much of each line was in view: measured 2026-12-24, 84 of 84 lockstep
    flights and 21 of 21 paced ones (a second core busy) were done, and one CI run aborted
    one. Any other end fails at once."""
    for attempt in (1, 2):
        set_goal_and_wait_ready(page, station)
        if shots:
            page.shot("04_ready")
        launch(page, station)
        if shots:
            time.sleep(1.2)
            page.shot("05_running")
        # Tg + settling = 6 s of sim time; a slow machine runs it at a fraction of real time
        wait_for(
            lambda: state(station) in ("done", "aborted"), timeout=120, what="the maneuver to end"
        )
        _, snap = station.runtime.latest.get()
        lost = snap.maneuver_state == "aborted" and "tracker lost" in snap.maneuver_reason
        if not lost or attempt == 2:
            break
        warnings.warn(
            f"flight aborted, flown again: {snap.maneuver_reason}; lines in view "
            f"{np.round(lines_in_view(station.runtime), 2)}",
            stacklevel=2,
        )
    assert snap.maneuver_state == "done", (
        f"{why(station)}; in view {np.round(lines_in_view(station.runtime), 2)}"
    )
    return snap


def test_launch_flies_to_done_while_the_gap_plots_fill(page, station):
    snap = fly_until_done(page, station, shots=True)
    assert len(snap.gap_history) > 100 and snap.gap_history[-1].t > station.runtime.guidance.Tg_s
    page.page.get_by_text("Gap error at Tg").wait_for(timeout=5000)
    page.shot("06_done")
    plot = page.page.locator(".uplot").first
    plot.scroll_into_view_if_needed()
    page.shot("06_gap_plot", plot)
    # the main gap closed by far most of its initial value
    g0 = np.abs(snap.gap_history[0].gaps[snap.main_gap])
    assert np.abs(snap.gap_history[-1].gaps[snap.main_gap]) < 0.2 * g0


def test_after_a_flight_track_pattern_lines_tracks_again_and_a_second_flight_is_done(page, station):
    """Issue 19's flow: first flight → done at 1 m → *Track pattern lines* → every line in view
    tracked within 1 s (of the simulated world's time) → a second flight done."""
    fly_until_done(page, station)
    rt = station.runtime
    assert rt.vehicle.state().height_above_ground_m < 1.2, rt.vehicle.state()
    old = rt.tracker
    page.click("Track pattern lines")
    wait_for(lambda: rt.tracker is not old or None, what="the new tracker")
    t0 = rt.source.now()

    def all_tracked():
        out = rt.output
        if out is None or rt.tracker is old:
            return None
        return bool(np.all(out.tracked | (lines_in_view(rt) < 0.5))) or None  # every line in view

    wait_for(
        all_tracked,
        timeout=30,
        what="the lines in view tracked again",
        explain=lambda: (
            f"tracked {rt.output.tracked if rt.output else None}, in view "
            f"{np.round(lines_in_view(rt), 2)}; {why(station)}"
        ),
    )
    assert rt.source.now() - t0 <= 1.0, f"tracked after {rt.source.now() - t0:.2f} s"
    fly_until_done(page, station)  # climbs back to 2.5 m, tracks, sets the goal, flies


def test_a_tg_the_vehicle_cannot_fly_keeps_launch_disabled_and_names_one_it_can(page, station):
    set_goal_and_wait_ready(page, station)
    before = station.runtime.guidance.Tg_s
    field = page.field("Tg [s]")
    # a Tg the speed bound allows (10 % above its shortest, so the hover's drift cannot tip it
    # over) and the vehicle model misses: it reaches the goal from 2.5 m in 2.2-2.4 s, by where
    # the hover has drifted; a fixed 1 s was refused by the speed bound instead once the pattern,
    # found in the events, put the goal 1.6 m away (the arrival check then never ran)
    rt = station.runtime
    d = float(np.linalg.norm(rt.goal.position_ned_m - rt.vehicle.state().position_ned_m))
    tg = math.ceil(11 * shortest_tg(d, rt.config.limits.max_speed_m_s, rt.guidance.k)) / 10
    assert tg < 1.8, (d, tg)
    try:
        field.fill(f"{tg:.1f}")
        field.press("Enter")
        page.click("Apply parameters")
        wait_for(lambda: station.runtime.guidance.Tg_s == tg, what=f"Tg = {tg:.1f} s applied")
        wait_for(
            lambda: "arrival" in why(station) and state(station) == "idle",
            what="the arrival check to fail",
            explain=lambda: why(station),
        )
        # the operator reads it, with a Tg the vehicle can fly: longer than the refused one
        # (2.2-2.4 s locally, by where the hover has drifted to; a CI run found no 2.x there)
        said = re.compile(r"the shortest Tg it reaches within is (\d+\.\d) s")
        hint = page.page.get_by_text(said)
        hint.first.wait_for(timeout=10000)
        assert float(said.search(hint.first.inner_text()).group(1)) > tg
        assert page.page.get_by_role("button", name="Launch").is_disabled()
        page.shot("07_arrival_refused")
    finally:
        field.fill(f"{before:g}")
        field.press("Enter")
        page.click("Apply parameters")
        wait_for(lambda: station.runtime.guidance.Tg_s == before, what="Tg restored")
    wait_for(lambda: state(station) == "ready", timeout=20, what="ready again")


def test_abort_stops_the_vehicle(page, station):
    set_goal_and_wait_ready(page, station)
    launch(page, station)
    vehicle = station.runtime.vehicle

    def speed():  # the truth: the estimate PX4 holds goes on reading its bias
        return float(np.linalg.norm(vehicle.true_state().velocity_ned_m_s))

    # well into the descent, in sim time (a slow machine runs the simulation below real time)
    # (Tg = 4 s: the 1.5 m descent peaks at about 0.6 m/s)
    wait_for(lambda: speed() > 0.4, timeout=30, what="the descent to be under way")
    moving = speed()
    page.click("Abort (space)")
    wait_for(lambda: state(station) == "aborted", timeout=5, what="aborted")
    assert np.all(station.runtime.command == 0.0)
    t_abort = vehicle.true_state().t_s
    # in Hold the vehicle holds its estimate's position, so it truly drifts with the estimate's
    # bias and the gusts (0.07–0.22 m/s 1.5–2.5 s after an abort at 0.25 m/s, 8 seeds): stopped
    # means slower than it flew and no faster than that drift
    held = []

    def hold_second_sampled():
        s = vehicle.true_state()
        if s.t_s - t_abort >= 1.5:
            held.append(float(np.linalg.norm(s.velocity_ned_m_s)))
        return s.t_s - t_abort >= 2.5

    wait_for(hold_second_sampled, timeout=30, what="2.5 s after the abort")
    assert held, "no state sampled 1.5-2.5 s after the abort"
    v = float(np.mean(held))
    assert v < 0.75 * moving and v < 0.3, (moving, v)
    assert station.runtime.vehicle.state().flight_mode == "HOLD"
    page.shot("08_aborted")


def test_recording_from_the_dashboard_writes_a_replayable_file(page, station, tmp_path):
    from groundstation.recorder import read_recording

    path = tmp_path / "session.h5"
    page.page.get_by_text("Recording", exact=True).click()  # the folder starts collapsed
    field = page.field("File (.h5)")
    field.fill(str(path))
    field.press("Enter")
    wait_for(lambda: field.input_value() == str(path) or None, what="the path in the field")
    time.sleep(0.3)  # the field's value reaches the server
    page.click("Start recording")
    wait_for(lambda: station.runtime.recorder, what="the recording to start")
    # the status line says so (its text refreshes a few times a second; slower under load)
    page.page.get_by_text("recording session.h5").first.wait_for(timeout=30000)
    # a second of the loop's (sim) time: on a loaded machine the paced loop runs behind the
    # wall clock (0.82 s of steps in one wall second, seen in CI)
    t_start = station.runtime.vehicle.state().t_s
    wait_for(
        lambda: station.runtime.vehicle.state().t_s - t_start >= 1.0 or None,
        timeout=30,
        what="1 s of sim time while recording",
    )
    page.click("Stop recording")
    wait_for(lambda: station.runtime.recorder is None or None, what="the recording to stop")
    wait_for(
        lambda: (
            any("recording stopped" in m for m in station.runtime.latest.get()[1].messages) or None
        ),
        what="the file to be closed",
    )
    rec = read_recording(path)
    # every loop step between start and stop (one per packet), for at least the second we waited
    t = rec.steps["t"]
    span = t[-1] - t[0]
    assert span >= 0.9 and len(t) == pytest.approx(span / station.runtime.packet_s + 1, rel=0.01), (
        len(t),
        span,
    )
    assert len(rec.events) > 1000 and np.all(np.diff(rec.events["t"]) >= 0)
    # the tracked lines of the tracker's outputs, each at a loop step
    assert len(rec.lines) >= 4 * 20 and np.isin(rec.lines["t"], rec.steps["t"]).all()


_OPEN_WS = """([url, proto]) => new Promise(resolve => {
    const ws = new WebSocket(url, [proto]);
    ws.onopen = () => { resolve("open"); ws.close(); };
    ws.onerror = () => resolve("refused");
    setTimeout(() => resolve("no answer"), 10000);
})"""


def test_a_foreign_page_in_the_operators_browser_cannot_reach_the_dashboard(browser, station):
    """Cross-site WebSocket hijacking (issue 19): a page of another web app on this computer
    (another port on loopback: the browser's local-network checks let it reach loopback, as they
    let a page on the LAN reach the LAN; a public site they block), open in the same browser, opens the dashboard's
    WebSocket through the front door (refused: its Origin) and viser's own port around it
    (refused by the browser: a bad port). The dashboard's own page opens it."""
    import viser

    proto = f"viser-v{viser.__version__}"
    door = station.url.replace("http://", "ws://")
    inner = f"ws://127.0.0.1:{station.server.get_port()}"

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the handler's name
            body = b"<p>another web app</p>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    other = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=other.serve_forever, daemon=True).start()
    origin = f"http://127.0.0.1:{other.server_address[1]}"
    foreign = browser.new_page()
    console = []
    foreign.on("console", lambda m: console.append(m.text))
    try:
        foreign.goto(origin + "/")
        n = len(station.door.refused)
        assert foreign.evaluate(_OPEN_WS, [door, proto]) == "refused"
        assert any(f"'{origin}'" in r for r in station.door.refused[n:]), (
            station.door.refused,
            console,
        )
        assert foreign.evaluate(_OPEN_WS, [inner, proto]) == "refused"
        assert any("ERR_UNSAFE_PORT" in m for m in console), console
    finally:
        foreign.close()
        other.shutdown()
    own = browser.new_page()
    try:
        own.goto(station.url)
        assert own.evaluate(_OPEN_WS, [door, proto]) == "open"
    finally:
        own.close()


def test_viewer_without_the_token_cannot_command(browser):
    dash = start_station(host="0.0.0.0", token="s3cret-token")
    try:
        viewer = Page(browser, dash)
        assert dash.require_token and not viewer.client.operator
        assert viewer.page.get_by_role("button", name="Launch").is_disabled()
        # even a forged click on the server side is refused: the server checks the client
        assert not dash._guard(viewer.client)
        viewer.page.get_by_role("button", name="Take off").click(force=True)
        time.sleep(0.5)
        assert dash.runtime.vehicle.state().flight_mode == "HOLD"
        viewer.field("Operator token").fill("wrong")
        viewer.field("Operator token").press("Enter")
        time.sleep(0.3)
        assert not viewer.client.operator
        viewer.field("Operator token").fill("s3cret-token")
        viewer.field("Operator token").press("Enter")
        wait_for(lambda: viewer.client.operator, what="operator rights with the token")
        alt = viewer.field("Takeoff altitude [m]")
        alt.fill("3.5")
        alt.press("Enter")
        time.sleep(0.3)
        viewer.page.get_by_role("button", name="Take off").click()
        wait_for(
            lambda: dash.runtime.vehicle.state().flight_mode == "TAKEOFF", timeout=5, what="takeoff"
        )
        viewer.close()
    finally:
        dash.stop()
        dash.runtime.stop()


@pytest.mark.skipif(
    not os.environ.get("EVTAU_README_SHOT"), reason="set EVTAU_README_SHOT=1 to refresh"
)
def test_readme_screenshot(page, station):
    set_goal_and_wait_ready(page, station)
    page.click("Launch")
    time.sleep(2.5)
    out = ROOT / "static" / "img" / "dashboard.png"
    page.dismiss_webgl_warning()
    page.page.screenshot(path=str(out))
