"""Every reader, fuzzed: a damaged file is read or refused with a one-line EventFileError, in time
proportional to its size and memory bounded by it, never a hang or a traceback (issue 22).

Each format's cases run in a child process (fuzz_cases.py) watched from here: a case that does not
end is killed and its file named, which no timeout inside the process could do for a hang in C
code (dv-processing's AEDAT4 decoder hung so on 5 changed bytes). ``EVTAU_FUZZ_EXAMPLES`` sets the
cases per format: 1000 by default (a few seconds each; ROS bags 300); for a long run, e.g.::

    EVTAU_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest tests/evtau/events/test_fuzz_readers.py
"""

from __future__ import annotations

import collections
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import SENSOR, random_events, write_rpg
from fuzz_cases import memory_bound, time_bound_s

from evtau.events import write_events

EXAMPLES = int(os.environ.get("EVTAU_FUZZ_EXAMPLES", "1000"))
SLOW_EXAMPLES = {"bag": 300}
"""Default cases where one takes far longer: a ROS bag case ~65 ms (rosbags parses in Python),
1000 of them 65-120 s of CI; ``EVTAU_FUZZ_EXAMPLES`` sets every format's."""


def examples(fmt: str) -> int:
    if "EVTAU_FUZZ_EXAMPLES" in os.environ:
        return EXAMPLES
    return SLOW_EXAMPLES.get(fmt, EXAMPLES)


CHILD = Path(__file__).with_name("fuzz_cases.py")


# ---------------------------------------------------------------- seeds
def _pathological(n=300):
    """Valid-looking events with what a broken recorder writes: (name, t, x, y, p) columns."""
    ev = random_events(n, seed=5)
    t, x, y, p = (ev[k].copy() for k in "txyp")
    rng = np.random.default_rng(9)
    out = {"good": (t, x, y, p)}
    out["unsorted"] = (rng.permutation(t), x, y, p)
    out["duplicates"] = (np.repeat(t[: n // 10], 10), x, y, p)
    back = t.copy()
    back[n // 2 :] -= 10**6  # a jump back by a second
    out["backwards"] = (back, x, y, p)
    big = x.astype(np.int64)
    big[7] = 2**31 - 1
    out["huge_pixel"] = (t, big, y, p)
    tf = t.astype(np.float64)
    tf[11], tf[12] = np.nan, np.inf
    out["nan_inf_time"] = (tf, x, y, p)
    return out


def _seed_columns(folder: Path, ext: str) -> None:
    for name, (t, x, y, p) in _pathological().items():
        path = folder / f"{name}{ext}"
        if ext == ".npz":
            np.savez(path, t=t, x=x, y=y, p=p, sensor_size=np.array(SENSOR))
        elif ext == ".h5":
            with h5py.File(path, "w") as f:
                for k, v in zip("txyp", (t, x, y, p), strict=True):
                    f[k] = v
                f.attrs["width"], f.attrs["height"] = SENSOR
        elif ext == ".txt":
            with open(path, "w") as f:
                for row in zip(t, x, y, p, strict=True):
                    f.write(f"{row[0] / 1e6:.6f} {row[1]} {row[2]} {row[3]}\n")
    # sensor sizes that do not fit the events: too small, zero, absurd
    ev = random_events(300, seed=6)
    for name, size in (("small_sensor", (10, 10)), ("zero_sensor", (0, 0))):
        if ext == ".npz":
            np.savez(folder / f"{name}.npz", **{k: ev[k] for k in "txyp"}, sensor_size=size)
        elif ext == ".h5":
            with h5py.File(folder / f"{name}.h5", "w") as f:
                for k in "txyp":
                    f[k] = ev[k]
                f.attrs["width"], f.attrs["height"] = size


def _seed_aedat4(folder: Path) -> None:
    dv = pytest.importorskip("dv_processing", reason="AEDAT4 seeds come from dv-processing")
    ev = random_events(3000, seed=4)
    for comp in ("LZ4", "ZSTD", "NONE"):
        cfg = dv.io.MonoCameraWriter.DAVISConfig("DAVIS346_fuzz", SENSOR)
        cfg.compression = getattr(dv.CompressionType, comp)
        w = dv.io.MonoCameraWriter(str(folder / f"davis_{comp.lower()}.aedat4"), cfg)
        for part in np.array_split(ev, 4):  # a few packets of each stream, as a camera writes
            store = dv.EventStore()
            for e in part:
                store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
            w.writeEvents(store)
            t = int(part["t"][0])
            w.writeImu(dv.IMU(t, 25.0, 0.0, 0.0, 1.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0))
            img = np.random.default_rng(t % 1000).integers(0, 255, (SENSOR[1], SENSOR[0]))
            w.writeFrame(dv.Frame(t, img.astype(np.uint8)))
        del w


def _seed_bag(folder: Path) -> None:
    pytest.importorskip("rosbags", reason="ROS bags need rosbags")
    from evtau.events.rosbag import write_bag
    from evtau.events.source import IMU_DTYPE, Frame

    ev = random_events(300, seed=7)
    imu = np.zeros(3, IMU_DTYPE)
    imu["t"] = ev["t"][:3]
    frame = Frame(int(ev["t"][5]), np.full((SENSOR[1] // 4, SENSOR[0] // 4), 3, np.uint8))
    write_bag(folder / "good.bag", np.array_split(ev, 3), SENSOR, imu=imu, frames=[frame])


def seeds(fmt: str, folder: Path) -> Path:
    folder.mkdir(parents=True)
    if fmt in ("npz", "h5", "txt"):
        _seed_columns(folder, "." + fmt)
    if fmt == "npz":
        write_events(folder / "writer.npz", random_events(300, seed=1), SENSOR)
        write_events(folder / "writer_c.npz", random_events(300, seed=2), SENSOR, compress=True)
    elif fmt == "h5":
        write_events(folder / "writer.h5", random_events(300, seed=1), SENSOR)
    elif fmt == "npy":
        write_events(folder / "writer.npy", random_events(300, seed=1), SENSOR)
    elif fmt == "txt":
        write_rpg(folder / "rpg", random_events(300, seed=1), extras=False)
        shutil.move(folder / "rpg" / "events.txt", folder / "writer.txt")
        shutil.rmtree(folder / "rpg")
    elif fmt == "aedat4":
        _seed_aedat4(folder)
    elif fmt == "bag":
        _seed_bag(folder)
    return folder


# ---------------------------------------------------------------- the harness
def run_cases(seed_dir: Path, out_dir: Path, examples: int) -> list[dict]:
    """Run the child; returns one dict per case. A case that does not end within its bound
    (on the wall clock, ten times the CPU bound: a loaded machine is slow, a hang is endless)
    kills the child and fails, naming the kept file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, str(CHILD), str(seed_dir), str(out_dir), str(examples)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: collections.deque[str] = collections.deque()
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    cases: list[dict] = []
    current: dict | None = None
    last = time.monotonic()
    try:
        while True:
            while lines:
                parts = lines.popleft().rstrip("\n").split(" ", 5)
                last = time.monotonic()
                if parts[0] == "start":
                    current = {"i": int(parts[1]), "file": parts[2], "size": int(parts[3])}
                    current["seed"] = parts[4]
                elif parts[0] == "end" and current is not None:
                    current.update(
                        outcome=parts[2],
                        cpu_s=float(parts[3]),
                        peak=int(parts[4]),
                        msg=parts[5] if len(parts) > 5 else "",
                    )
                    cases.append(current)
                    current = None
            if proc.poll() is not None and not reader.is_alive() and not lines:
                break
            limit = 10 * time_bound_s(current["size"]) + 20 if current else 120
            if time.monotonic() - last > limit:
                kept = shutil.copy(
                    current["file"], out_dir / ("hang_" + Path(current["file"]).name)
                )
                pytest.fail(
                    f"case {current['i']} (seed {current['seed']}, {current['size']} bytes) did "
                    f"not end in {limit:.0f} s: {kept}"
                )
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    if proc.returncode != 0 or current is not None:
        at = f"in case {current['i']} ({current['file']})" if current else ""
        pytest.fail(
            f"the fuzz process died {at}: rc {proc.returncode}: {proc.stderr.read()[-2000:]}"
        )
    return cases


FORMATS = ["npz", "h5", "npy", "txt", "aedat4", "bag"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_damaged_file_is_read_or_refused_in_bounded_time_and_memory(tmp_path, fmt):
    seed_dir = seeds(fmt, tmp_path / "seeds")
    n = examples(fmt)
    cases = run_cases(seed_dir, tmp_path / "cases", n)
    assert len(cases) == n
    crashes = [c for c in cases if c["outcome"] == "crash"]
    assert not crashes, "\n".join(f"{c['seed']}: {c['msg']}" for c in crashes[:5])
    slow = [c for c in cases if c["cpu_s"] > time_bound_s(c["size"])]
    assert not slow, [(c["seed"], c["size"], c["cpu_s"]) for c in slow[:5]]
    fat = [c for c in cases if c["peak"] > memory_bound(c["size"])]
    assert not fat, [(c["seed"], c["size"], c["peak"], c["msg"][:100]) for c in fat[:5]]
    # teeth: the mutations did damage files, and undamaged ones were read
    outcomes = collections.Counter(c["outcome"] for c in cases)
    assert outcomes["error"] >= n // 10 and outcomes["read"] >= 1, outcomes
    # every refusal is one line naming the file
    assert all("\n" not in c["msg"] and "Traceback" not in c["msg"] for c in cases)
