"""Fuzz one reader in a process of its own: ``python fuzz_cases.py SEEDS_DIR OUT_DIR N``.

Hypothesis draws N cases: a seed file from SEEDS_DIR (valid files written by our writers and by
dv-processing's, and valid-looking ones with NaN or infinite times, disorder, duplicates, wrong
sensor sizes, huge pixels) and a byte-level mutation of it (bit flips, truncation, an inserted,
deleted or moved range, a 4- or 8-byte word overwritten with a huge count). Each case is written to
OUT_DIR and read in full (packets, time range, IMU, frames) with ``open_source``.

One line per case goes to stdout, flushed before and after the read, so the parent
(test_fuzz_readers.py) can kill a case that hangs in C code, which no in-process timeout can
stop, and name its file::

    start <i> <file> <bytes>
    end <i> <read|error|crash> <cpu_s> <peak_bytes> <message>

``error`` is an EventFileError naming the file; ``crash`` is any other exception (a bug: the
message carries the traceback's last lines). Peak memory is what tracemalloc sees (numpy's arrays
included) during the read.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
import traceback
import tracemalloc

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evtau.events import EventFileError, open_source

HUGE = [2**31 - 1, 2**32 - 1, 2**63 - 1, 2**40, 0x7FFF, 0xFFFF]


def time_bound_s(size: int) -> float:
    """The CPU time a read of ``size`` bytes may take: 1 s per MB plus 1 s."""
    return size / 1e6 + 1.0


def memory_bound(size: int) -> int:
    """Peak traced memory a read of ``size`` bytes may use: a fixed multiple plus 64 MiB (the
    decoders' buffers, an AEDAT4 packet decompressed)."""
    return 64 * size + (64 << 20)


def mutate(data: bytes, draw) -> bytes:
    kind = draw(st.sampled_from(["none", "flip", "truncate", "insert", "delete", "move", "huge"]))
    b = bytearray(data)
    n = len(b)
    if kind == "none" or n == 0:
        return bytes(b)
    if kind == "truncate":
        return bytes(b[: draw(st.integers(0, n - 1))])
    if kind == "flip":
        for _ in range(draw(st.integers(1, 16))):
            b[draw(st.integers(0, n - 1))] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if kind == "insert":
        i = draw(st.integers(0, n))
        junk = draw(st.binary(min_size=1, max_size=64) | st.just(bytes(b[: min(n, 64)])))
        return bytes(b[:i] + junk + b[i:])
    if kind == "huge":  # a length, count or offset field set to a huge value
        width = draw(st.sampled_from([2, 4, 8]))
        i = draw(st.integers(0, max(0, n - width))) & ~(width - 1)
        v = draw(st.sampled_from(HUGE)) & ((1 << (8 * width)) - 1)
        b[i : i + width] = v.to_bytes(width, "little")
        return bytes(b[:n])
    i, j = sorted(draw(st.lists(st.integers(0, n), min_size=2, max_size=2)))
    if kind == "delete":
        return bytes(b[:i] + b[j:])
    return bytes(b[:i] + b[j:] + b[i:j])  # move a block


def read_everything(path: str) -> str:
    # RPG text has no sensor size of its own (the dataset's default is smaller than the seeds')
    size = (346, 260) if path.endswith(".txt") else None
    with open_source(path, sensor_size=size) as s:
        n = 0
        for pk in s:
            n += len(pk)
            w, h = s.sensor_size
            assert len(pk) == 0 or (pk["x"].max() < w and pk["y"].max() < h), "pixel outside"
            assert (pk["p"] <= 1).all(), "polarity"
        _ = s.t_range_us
        _ = s.imu
        _ = s.frames
    return f"{n} events"


def main(seeds_dir: str, out_dir: str, examples: int) -> None:
    seeds = sorted(os.listdir(seeds_dir))
    blobs = {name: open(os.path.join(seeds_dir, name), "rb").read() for name in seeds}
    counter = iter(range(10**9))
    for name in seeds:  # the readers' imports and first-call setup, not counted in a case's time
        try:
            read_everything(os.path.join(seeds_dir, name))
        except EventFileError:
            pass

    @settings(
        max_examples=examples,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
        derandomize=True,
    )
    @given(st.data())
    def case(data):
        seed = data.draw(st.sampled_from(seeds))
        mutated = mutate(blobs[seed], data.draw)
        i = next(counter)
        folder = os.path.join(out_dir, f"case{i % 2}")  # the previous case's is kept on a hang
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        # RPG text is found by its name; the others by extension and magic bytes
        name = "events.txt" if seed.endswith(".txt") else f"m{os.path.splitext(seed)[1]}"
        path = os.path.join(folder, name)
        with open(path, "wb") as f:
            f.write(mutated)
        print(f"start {i} {path} {len(mutated)} {seed}", flush=True)
        tracemalloc.start()
        c0 = time.thread_time()
        try:
            outcome, msg = "read", read_everything(path)
        except EventFileError as exc:
            outcome, msg = "error", str(exc)
            if path not in msg:
                outcome, msg = "crash", f"the error does not name the file: {msg}"
        except Exception as exc:  # noqa: BLE001 - what the harness exists to find
            tb = traceback.format_exception(exc)
            outcome, msg = "crash", " | ".join(x.strip() for x in tb[-3:])
        cpu = time.thread_time() - c0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        msg = msg.replace("\n", " ")[:400]
        if (
            outcome == "crash"
            or peak > memory_bound(len(mutated))
            or cpu > time_bound_s(len(mutated))
        ):
            kept = os.path.join(out_dir, "kept", f"{i}_{name}")  # to reproduce it
            os.makedirs(os.path.dirname(kept), exist_ok=True)
            shutil.copy(path, kept)
            msg = f"[{kept}] {msg}"
        print(f"end {i} {outcome} {cpu:.4f} {peak} {msg}", flush=True)

    case()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
