"""PX4 v1.15.4 SITL (SIH quadrotor) from ../shared/px4-sitl, for the tests that fly PX4 itself.

One PX4 runs per machine (it holds /tmp/px4_lock-0): the session fixture in conftest.py starts it
once, in a run directory of the test session, and stops it at the end, also when a test fails.
Where the folder is absent the PX4 tests are skipped, saying where it was looked for
(``PX4_SITL_DIR`` points elsewhere).
"""

from __future__ import annotations

import os
import select
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

SITL_DIR = Path(
    os.environ.get("PX4_SITL_DIR", Path(__file__).resolve().parents[3] / "shared" / "px4-sitl")
)
URL = "udpin://0.0.0.0:14540"
"""Where PX4 SITL sends its MAVLink (the MAVSDK address)."""


LOGGED_TOPICS = {
    "offboard_control_mode": 0,  # one per setpoint PX4's MAVLink receiver takes
    "trajectory_setpoint": 0,
    "vehicle_status": 0,
    "vehicle_local_position": 100,
    "vehicle_attitude": 100,
}
"""What PX4's logger records, and how often (ms, 0: every update). Its default profile logs
offboard_control_mode at 10 Hz and trajectory_setpoint at 5 Hz: a gap in our 50 Hz stream would not
show."""


def start(run_dir: Path) -> None:
    """Start PX4 in ``run_dir`` and wait for "Ready for takeoff" (about 37 s); RuntimeError with
    the end of its log if it does not come up.

    The folder is copied (4 MB) into ``run_dir/sitl`` with ``etc/logging/logger_topics.txt``
    added, which PX4's logger reads at boot (../shared/px4-sitl is read-only); PX4 runs in
    ``run_dir/run``."""
    sitl = run_dir / "sitl"
    shutil.copytree(SITL_DIR, sitl)
    for d in (sitl, *sitl.rglob("*")):
        if d.is_dir():
            d.chmod(0o755)
    topics = sitl / "etc" / "logging" / "logger_topics.txt"
    topics.parent.mkdir(parents=True, exist_ok=True)
    topics.write_text("".join(f"{name} {ms}\n" for name, ms in LOGGED_TOPICS.items()))
    r = subprocess.run(
        [
            "bash",
            str(sitl / "start.sh"),
            "--wait",
            "--timeout",
            "150",
            "--dir",
            str(run_dir / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=200,
    )
    if r.returncode != 0:
        raise RuntimeError(f"PX4 SITL did not start ({SITL_DIR}): {r.stdout}{r.stderr}")


def stop(run_dir: Path) -> None:
    subprocess.run(
        ["bash", str(run_dir / "sitl" / "stop.sh"), "--dir", str(run_dir / "run")],
        capture_output=True,
        timeout=60,
    )


def logs_our_topics(run_dir: Path) -> bool:
    """Whether PX4's logger took :data:`LOGGED_TOPICS` (it said so in px4.log)."""
    log = run_dir / "run" / "px4.log"
    return "topics from logger_topics.txt" in log.read_text(errors="replace")


class LinkCutter:
    """A UDP relay between PX4 SITL and a station that can drop the link both ways.

    PX4 sends its MAVLink to 127.0.0.1:14540; the relay takes that port and forwards to the
    station at ``udpin://127.0.0.1:<station_port>``, and the station's replies back to PX4's
    port. ``cut(seconds)`` drops every datagram for that long, as a radio out of range does."""

    def __init__(self, station_port: int, px4_port: int = 14540) -> None:
        self.station = ("127.0.0.1", station_port)
        self._px4_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._px4_side.bind(("0.0.0.0", px4_port))
        self._station_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._station_side.bind(("127.0.0.1", 0))
        self._px4_addr = None
        self._cut_until = 0.0
        self._stop = threading.Event()
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="link-cutter", daemon=True)
        self._thread.start()

    def cut(self, seconds: float) -> None:
        self._cut_until = time.monotonic() + seconds

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._px4_side.close()
        self._station_side.close()

    def _run(self) -> None:
        socks = [self._px4_side, self._station_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if time.monotonic() < self._cut_until:
                    self.dropped += 1
                    continue
                if s is self._px4_side:
                    self._px4_addr = addr
                    self._station_side.sendto(data, self.station)
                elif self._px4_addr is not None:
                    self._px4_side.sendto(data, self._px4_addr)
