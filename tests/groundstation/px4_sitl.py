"""PX4 v1.15.4 SITL (SIH quadrotor) from ../shared/px4-sitl, for the tests that fly PX4 itself.

One PX4 runs per machine (it holds /tmp/px4_lock-0): the session fixture in conftest.py starts it
once, in a run directory of the test session, and stops it at the end, also when a test fails.
Where the folder is absent the PX4 tests are skipped, saying where it was looked for
(``PX4_SITL_DIR`` points elsewhere).
"""

from __future__ import annotations

import os
import shutil
import subprocess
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
