"""End-to-end, two programs: ``groundstation onboard`` (the loop, simulated vehicle, real tracker)
and ``groundstation --remote`` (the dashboard) as separate processes over Zenoh on loopback, the
operator in a real browser (Debian chromium driven by Playwright).

The test watches the vehicle as a second ground would (a RemoteRuntime without the token).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from groundstation.bench import ARGS, CHROMIUM

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
if not Path(CHROMIUM).exists():
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

from waiting import free_port, wait_for  # noqa: E402

from groundstation.link.remote import RemoteRuntime  # noqa: E402
from groundstation.link.session import open_session  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "artifacts" / "screenshots"


class Program:
    """A ``groundstation`` process whose output is kept (and searched) as it comes."""

    def __init__(self, *args: str):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "groundstation.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=ROOT,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def said(self, pattern: str):
        for line in list(self.lines):
            if m := re.search(pattern, line):
                return m
        return None

    def output(self) -> str:
        return "\n".join(self.lines[-30:])

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.fixture
def two_programs(tmp_path):
    token = tmp_path / "token"
    token.write_text("e2e-operator-token\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    onboard = Program(
        "onboard",
        "--listen",
        endpoint,
        "--name",
        "e2e",
        "--token-file",
        str(token),
        "--set",
        "guidance.Tg_s=4.0",
        "--set",
        "guidance.line_hold_s=0",
    )
    ground = Program(
        "--remote",
        endpoint,
        "--vehicle",
        "e2e",
        "--port",
        str(free_port()),
        "--token-file",
        str(token),
    )
    session = open_session(connect=[endpoint])
    try:
        url = wait_for(
            lambda: ground.said(r"evtau ground station: (http://\S+)"),
            timeout=120,
            what="the dashboard's URL",
            explain=lambda: ground.output() + "\n--- onboard:\n" + onboard.output(),
        ).group(1)
        watcher = RemoteRuntime(session, "e2e", info_timeout_s=60)
        watcher.start()
        yield onboard, ground, url, watcher
        watcher.stop()
    finally:
        session.close()
        ground.stop()
        onboard.stop()


def test_onboard_and_the_remote_dashboard_fly_from_the_browser_and_the_loss_shows_at_once(
    two_programs,
):
    onboard, ground, url, watcher = two_programs

    def snap():
        return watcher.latest.get()[1]

    def why():
        s = snap()
        return f"{s.maneuver_state}: {s.maneuver_reason}" if s else "no snapshot"

    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        page.get_by_role("button", name="Launch").wait_for(timeout=30000)
        # the pattern is tracked onboard from the start: the goal, then Launch
        wait_for(lambda: snap() and snap().lines.healthy.sum() >= 3, what="lines", explain=why)
        page.get_by_role("button", name="Set goal").first.click()
        wait_for(lambda: snap() and snap().goal_pose is not None, what="the goal", explain=why)
        for _ in range(3):  # a check can fail between ready and the press: press again
            wait_for(
                lambda: not page.get_by_role("button", name="Launch").is_disabled(),
                timeout=60,
                what="Launch enabled",
                explain=why,
            )
            page.get_by_role("button", name="Launch").first.click()
            try:
                wait_for(
                    lambda: snap().maneuver_state in ("running", "settling", "done"),
                    timeout=10,
                    what="running",
                )
                break
            except AssertionError:
                continue
        wait_for(
            lambda: snap().maneuver_state in ("done", "aborted"),
            timeout=120,
            what="the maneuver to end",
            explain=why,
        )
        s = snap()
        assert s.maneuver_state == "done", s.maneuver_reason
        # the gaps were plotted live on the ground, from the launch to past Tg
        assert s.gap_history[0].t < 0.1 and s.gap_history[-1].t > 4.0
        page.get_by_text("Gap error at Tg").wait_for(timeout=10000)
        page.get_by_text("DONE").first.wait_for(timeout=10000)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "remote_done.png"))
        assert "wrong or missing operator token" not in onboard.output()  # the ground had it
        # the onboard process dies: the dashboard says so within a second
        killed = time.monotonic()
        onboard.proc.kill()
        page.get_by_text("ONBOARD LINK LOST").first.wait_for(timeout=5000)
        shown_s = time.monotonic() - killed
        page.screenshot(path=str(SHOTS / "remote_onboard_lost.png"))
        assert shown_s < 1.0, f"the loss took {shown_s:.2f} s to show"
        assert not errors, errors
        browser.close()
