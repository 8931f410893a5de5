"""The RPG Event Camera Dataset's text layout (Mueggler et al., IJRR 2017).

A sequence is a folder of text files, one record per line, whitespace-separated, time in seconds:

- ``events.txt``: ``t x y p`` (p 0/1; −1/+1 is accepted too). Required.
- ``calib.txt``: ``fx fy cx cy k1 k2 p1 p2 k3`` on one line.
- ``images.txt``: ``t path`` of the APS frames, paths relative to the folder.
- ``imu.txt``: ``t ax ay az gx gy gz`` (m/s², rad/s).
- ``groundtruth.txt``: ``t px py pz qx qy qz qw`` (m, unit quaternion).

``events.txt`` is streamed in blocks of bytes and parsed with numpy (no Python loop per line):
memory is bounded by ``chunk_events`` whatever the file's size. Leading ``#`` lines and blank
lines are skipped; a line with other than four numbers is rejected with its line number and byte.
The dataset's sensor is a DAVIS240C (240 × 180); pass ``sensor_size`` for other cameras.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Sequence

import numpy as np

from evtau.events.errors import EventFileError
from evtau.events.source import IMU_DTYPE, Calibration, Chunk, EventSource, Frame

__all__ = ["GROUNDTRUTH_DTYPE", "RPG_SENSOR_SIZE", "RpgSource", "parse_event_lines"]

#: DAVIS240C, (width, height).
RPG_SENSOR_SIZE = (240, 180)

#: Ground-truth poses: ``t`` µs, position ``p`` m (3,), orientation ``q`` (qx, qy, qz, qw).
GROUNDTRUTH_DTYPE = np.dtype([("t", "<i8"), ("p", "<f8", (3,)), ("q", "<f8", (4,))])

_MAX_LINE = 1 << 16  # a line longer than this is not an event record


def _first_bad_line(block: bytes, ncols: int) -> tuple[int, str]:
    """Slow path, only on error: index of the first unparsable line and why."""
    for i, line in enumerate(block.split(b"\n")):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != ncols:
            return i, f"expected {ncols} columns, got {len(fields)}"
        for f in fields:
            try:
                float(f)
            except ValueError:
                return i, f"{f.decode('utf-8', 'replace')!r} is not a number"
    return 0, "unparsable numbers in this block"


def _numbers(block: bytes) -> np.ndarray | None:
    """All whitespace-separated numbers in ``block``, or None if one does not parse."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy < 2.3 only warns on a token that is not a number
        try:
            return np.fromstring(block, dtype=np.float64, sep=" ")  # noqa: NPY201 - text mode is not deprecated
        except (ValueError, DeprecationWarning):
            return None


def parse_event_lines(block: bytes, ncols: int = 4) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Parse complete lines of whitespace-separated numbers with numpy.

    Args:
        block: bytes ending in ``\\n``.
    Returns:
        ``values`` shape (M, ncols) float64 for the M non-blank lines, ``line_of`` shape (M,) the
        0-based line index (within the block) of each row, and an error ``"line_index:reason"`` or
        None. On error, ``values`` holds the rows before the bad line.
    """
    b = np.frombuffer(block, np.uint8)
    sep = (b == 32) | (b == 10) | (b == 9) | (b == 13)
    starts = ~sep
    starts[1:] &= sep[:-1]
    ends = np.flatnonzero(b == 10)
    line_start = np.concatenate(([0], ends[:-1] + 1))
    per_line = (
        np.add.reduceat(starts, line_start, dtype=np.int32) if len(ends) else np.zeros(0, np.int32)
    )
    del sep, starts
    nonblank = np.flatnonzero(per_line)
    wrong = per_line[nonblank] != ncols
    values = _numbers(block)
    if (
        values is None
        or wrong.any()
        or len(values) != ncols * len(nonblank)
        or b.min(initial=255) == 0
    ):
        i, reason = _first_bad_line(block, ncols)
        good = int(np.searchsorted(nonblank, i))
        cut = int(ends[i - 1]) + 1 if i > 0 else 0
        before = _numbers(block[:cut]) if good else None
        if before is None or len(before) != good * ncols:
            before, good = np.empty(0), 0
        return before.reshape(-1, ncols), nonblank[:good], f"{i}:{reason}"
    return values.reshape(-1, ncols), nonblank, None


def _load_table(path: str, ncols: int, min_cols: int | None = None) -> np.ndarray:
    """A small text table (calib, imu, images, groundtruth) as float64 (M, ncols)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise EventFileError(path, "", f"cannot read: {exc.strerror or exc}") from exc
    lines = data.split(b"\n")
    skip = 0
    while skip < len(lines) and (lines[skip].strip().startswith(b"#") or not lines[skip].strip()):
        skip += 1
    body = b"\n".join(lines[skip:]) + b"\n"
    if min_cols is not None:  # variable width (calib.txt): take the first line's numbers
        first = body.split(b"\n", 1)[0]
        values, _, err = parse_event_lines(first + b"\n", len(first.split()) or 1)
        if err or values.shape[1] < min_cols:
            raise EventFileError(
                path,
                f"line {skip + 1}",
                f"expected at least {min_cols} numbers, got {first[:80]!r}",
            )
        return values
    values, _, err = parse_event_lines(body, ncols)
    if err:
        i, reason = err.split(":", 1)
        raise EventFileError(path, f"line {skip + int(i) + 1}", reason)
    return values


class _ImageFrames(Sequence):
    """Frames listed in images.txt, each image read from disk when indexed."""

    def __init__(self, list_path: str) -> None:
        self._list = list_path
        folder = os.path.dirname(list_path)
        self.t_us, self.paths, self._lines = [], [], []
        try:
            with open(list_path, encoding="utf-8", errors="replace") as f:
                for n, line in enumerate(f, 1):
                    fields = line.split()
                    if not fields or fields[0].startswith("#"):
                        continue
                    if len(fields) != 2:
                        raise EventFileError(
                            list_path, f"line {n}", f"expected 't path', got {line.strip()[:80]!r}"
                        )
                    try:
                        t = float(fields[0])
                    except ValueError:
                        raise EventFileError(
                            list_path, f"line {n}", f"{fields[0]!r} is not a time"
                        ) from None
                    if not np.isfinite(t):
                        raise EventFileError(list_path, f"line {n}", f"{fields[0]!r} is not a time")
                    self.t_us.append(round(t * 1e6))
                    self.paths.append(os.path.join(folder, fields[1]))
                    self._lines.append(n)
        except OSError as exc:
            raise EventFileError(list_path, "", f"cannot read: {exc.strerror or exc}") from exc

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        import cv2

        image = cv2.imread(self.paths[i], cv2.IMREAD_UNCHANGED)
        if image is None:
            raise EventFileError(
                self._list, f"line {self._lines[i]}", f"cannot read image {self.paths[i]}"
            )
        return Frame(self.t_us[i], image)


class RpgSource(EventSource):
    """An RPG-layout sequence: a folder with ``events.txt``, or an events text file itself.

    Args:
        path: the folder or the events file; siblings calib/images/imu/groundtruth.txt are used.
        sensor_size: (width, height), default the dataset's DAVIS240C 240 × 180.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size: tuple[int, int] = RPG_SENSOR_SIZE, **kwargs) -> None:
        path = os.fspath(path)
        folder = path if os.path.isdir(path) else os.path.dirname(path)
        events = os.path.join(path, "events.txt") if os.path.isdir(path) else path
        super().__init__(events, **kwargs)
        self.folder = folder
        self.sensor_size = (int(sensor_size[0]), int(sensor_size[1]))
        self._block_bytes = int(min(max(self.chunk_events * 24, 4096), 64 << 20))
        try:
            self._size = os.path.getsize(events)
        except OSError as exc:
            raise EventFileError(events, "", f"cannot open: {exc.strerror or exc}") from exc
        self._data_start, self._header_lines = self._skip_header()
        if self._data_start >= self._size:
            raise EventFileError(events, "", "the file holds no events")
        self._t_range: tuple[int, int] | None = None

        def sibling(name: str) -> str | None:
            p = os.path.join(folder, name)
            return (
                p if os.path.isfile(p) and os.path.abspath(p) != os.path.abspath(events) else None
            )

        self.calibration = None
        if calib := sibling("calib.txt"):
            c = _load_table(calib, 0, min_cols=4)[0]
            self.calibration = Calibration(*map(float, c[:4]), distortion=tuple(map(float, c[4:])))
        self._imu_path = sibling("imu.txt")
        self._images_path = sibling("images.txt")
        self._gt_path = sibling("groundtruth.txt")
        self._imu = self._frames = self._gt = None

    # -- metadata, loaded on first use ----------------------------------------------------
    @property
    def imu(self) -> np.ndarray | None:
        if self._imu is None and self._imu_path:
            v = _load_table(self._imu_path, 7)
            imu = np.empty(len(v), IMU_DTYPE)
            imu["t"] = np.rint(v[:, 0] * 1e6)
            imu["acc"], imu["gyro"] = v[:, 1:4], v[:, 4:7]
            self._imu = imu
        return self._imu

    @property
    def frames(self) -> Sequence[Frame] | None:
        if self._frames is None and self._images_path:
            self._frames = _ImageFrames(self._images_path)
        return self._frames

    @property
    def groundtruth(self) -> np.ndarray | None:
        """Poses from groundtruth.txt in :data:`GROUNDTRUTH_DTYPE`, or None."""
        if self._gt is None and self._gt_path:
            v = _load_table(self._gt_path, 8)
            gt = np.empty(len(v), GROUNDTRUTH_DTYPE)
            gt["t"] = np.rint(v[:, 0] * 1e6)
            gt["p"], gt["q"] = v[:, 1:4], v[:, 4:8]
            self._gt = gt
        return self._gt

    # -- text access ----------------------------------------------------------------------
    def _open(self):
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise EventFileError(self.path, "", f"cannot open: {exc.strerror or exc}") from exc

    def _skip_header(self) -> tuple[int, int]:
        """Byte offset and count of the leading comment/blank lines."""
        offset = lines = 0
        with self._open() as f:
            while True:
                line = f.readline(_MAX_LINE)
                if not line or (line.strip() and not line.lstrip().startswith(b"#")):
                    return offset, lines
                offset += len(line)
                lines += 1

    def _first_t_after(self, f, offset: int) -> tuple[int, int] | None:
        """(t µs, line start) of the first complete line starting at or after ``offset``."""
        f.seek(offset)
        if offset > self._data_start:
            f.readline(_MAX_LINE)  # finish the line we landed in
        while True:
            start = f.tell()
            line = f.readline(_MAX_LINE)
            if not line:
                return None
            if line.strip():
                values, _, err = parse_event_lines(line.rstrip(b"\n") + b"\n")
                if err:
                    raise EventFileError(self.path, f"byte {start}", err.split(":", 1)[1])
                return self._t_us(values[:, 0], lambda k, s=start: f"byte {s}")[0], start

    def _t_us(self, t_s: np.ndarray, where) -> np.ndarray:
        bad = ~np.isfinite(t_s) | (np.abs(t_s) > 9e12)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise EventFileError(self.path, where(k), f"timestamp {t_s[k]!r} s is not a time")
        return np.rint(t_s * 1e6).astype(np.int64)

    @property
    def t_range_us(self) -> tuple[int, int]:
        if self._t_range is None:
            with self._open() as f:
                first = self._first_t_after(f, self._data_start)
                tail = max(self._data_start, self._size - 4096)
                f.seek(tail)
                lines = [
                    ln
                    for ln in f.read().split(b"\n")[(1 if tail > self._data_start else 0) :]
                    if ln.strip()
                ]
            if first is None or not lines:
                raise EventFileError(self.path, "", "the file holds no events")
            values, _, err = parse_event_lines(lines[-1] + b"\n")
            if err:
                raise EventFileError(self.path, "last line", err.split(":", 1)[1])
            last = self._t_us(values[:, 0], lambda k: "last line")[0]
            self._t_range = (int(first[0]), int(last))
        return self._t_range

    def _offset_of_time(self, t_us: int) -> int:
        """Byte offset of a line start at or before the first event with t >= t_us (bisection)."""
        lo, hi = self._data_start, self._size
        with self._open() as f:
            while hi - lo > 4096:
                mid = (lo + hi) // 2
                hit = self._first_t_after(f, mid)
                if hit is None or hit[0] >= t_us:
                    hi = mid
                else:
                    lo = mid
            if lo == self._data_start:
                return lo
            f.seek(lo)
            f.readline(_MAX_LINE)
            return f.tell()

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        offset, line0 = self._data_start, self._header_lines  # line0: 0-based line at offset
        if start_t_us is not None:
            offset, line0 = self._offset_of_time(start_t_us - self.reorder_window_us), None
        with self._open() as f:
            f.seek(offset)
            rest = b""
            while True:
                data = f.read(self._block_bytes)
                buf = rest + data
                if not data:
                    if not buf.strip():
                        return
                    block, rest = buf + b"\n", b""
                else:
                    cut = buf.rfind(b"\n")
                    if cut < 0:
                        if len(buf) > max(self._block_bytes, _MAX_LINE):
                            raise EventFileError(
                                self.path,
                                self._where(line0, offset, 0, 0),
                                "a line runs on for more than the block size (not text?)",
                            )
                        rest = buf
                        continue
                    block, rest = buf[: cut + 1], buf[cut + 1 :]
                values, line_of, err = parse_event_lines(block)
                ends = np.flatnonzero(np.frombuffer(block, np.uint8) == 10)
                line_start = np.concatenate(([0], ends[:-1] + 1))

                def where(k, line_of=line_of, line_start=line_start, line0=line0, offset=offset):
                    li = int(line_of[k])
                    return self._where(line0, offset, li, int(line_start[li]))

                if len(values):
                    yield Chunk(
                        self._t_us(values[:, 0], where),
                        values[:, 1],
                        values[:, 2],
                        values[:, 3],
                        where,
                    )
                if err:
                    li, reason = err.split(":", 1)
                    li = int(li)
                    raise EventFileError(
                        self.path, self._where(line0, offset, li, int(line_start[li])), reason
                    )
                if line0 is not None:
                    line0 += len(ends)
                offset += len(block)

    @staticmethod
    def _where(line0: int | None, offset: int, line: int, byte: int) -> str:
        if line0 is None:  # after a seek the line count is unknown
            return f"byte {offset + byte}"
        return f"line {line0 + line + 1} (byte {offset + byte})"
