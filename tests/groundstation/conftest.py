from __future__ import annotations

import px4_sitl
import pytest


@pytest.fixture(scope="session")
def px4(tmp_path_factory):
    """A running PX4 SITL for the session: its directory (run/px4.log, ULogs under run/log/)."""
    if not (px4_sitl.SITL_DIR / "start.sh").is_file():
        pytest.skip(f"PX4 SITL not found at {px4_sitl.SITL_DIR} (set PX4_SITL_DIR)")
    run_dir = tmp_path_factory.mktemp("px4-run")
    try:
        px4_sitl.start(run_dir)
        yield run_dir
    finally:
        px4_sitl.stop(run_dir)
