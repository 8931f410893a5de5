"""The line tracker of the paper (Section III): split, event-by-event, event-frame, EKF per line.

Usage::

    tracker = LineTracker(TrackerConfig(), camera, initial_lines_px)  # (N, 2) [θ, ρ] centred px
    out = tracker.process(events)     # one packet (EVENT_DTYPE), time-ordered
    out.lines_px, out.covariances, out.health

Lines are in the tracker's Hough space: pixels centred on the principal point (u − cx, v − cy),
ρ = x cos θ + y sin θ, canonical θ ∈ [0, π) on output. The pixels are undistorted: with a lens
that has distortion (``camera.distortion``), every event's sensor pixel goes through the camera's
undistortion table (:mod:`evtau.geometry.undistort`) before Algorithm 1 and the event frames see
it, so that a straight edge is a straight line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from evtau.geometry.lines import as_lines
from evtau.geometry.undistort import kernel_table
from evtau.tracking.ekf import canonical_state
from evtau.tracking.event_tracker import EventTrackerState
from evtau.tracking.frame_tracker import FrameTrackerState
from evtau.tracking.health import LineHealth
from evtau.tracking.layout import kernel_params
from evtau.tracking.packet import (
    C_FRAMES,
    C_MULTI,
    C_NONE,
    C_PRED,
    C_REACQ,
    C_SPUR,
    C_UPD,
    F_AGE_US,
    F_BUD_RH,
    F_BUD_T,
    F_BUD_TH,
    F_GOOD_RH,
    F_GOOD_TH,
    F_PHI,
    F_RESID2,
    F_RHO0,
    F_SCALE,
    F_SEG,
    F_SUPPORT,
    F_THETA0,
    F_TRACKED_US,
    F_TX,
    F_TY,
    H_ACCEPTED,
    H_LAST_T,
    H_LAST_UPDATE_T,
    H_LOST_COUNT,
    H_LOST_WHY,
    H_PAIRS,
    H_UPDATES,
    N_COUNTERS,
    N_FHEALTH,
    N_HEALTH,
    carried_segment,
    check_packet,
    process_packet,
)
from evtau.tracking.params import EkfConfig, TrackerConfig
from evtau.tracking.records import Lines
from evtau.tracking.split import EventSplitter

__all__ = ["LineTracker", "TrackerOutput", "check_events"]

# packet.LOST_* → LineHealth.lost_reason
_LOST_REASONS = (
    "",
    "contradicted by event frames",
    "silent while the scene moves",
    "covariance",
    "implausibly fast motion",
    "turned away from the other lines of its pattern",
)


@dataclass(frozen=True)
class TrackerOutput:
    """The fused estimate after one packet."""

    lines_px: np.ndarray
    """Fused lines, shape (N, 2) [θ, ρ], canonical, centred pixels."""
    covariances: np.ndarray
    """EKF covariances, shape (N, 2, 2), in the canonical representation."""
    tracked: np.ndarray
    """Boolean mask (N,) of lines currently tracked (not lost); details: LineTracker.health()."""
    stale: np.ndarray
    """Boolean mask (N,): no accepted event for ``tracker.loss.stale_age_ms``. A still camera makes
    no events, so a stale line is not lost (its last estimate stands), but its estimate is old:
    a consumer that needs fresh lines (a launch check) should require ``tracked & ~stale``."""
    support_rate_hz: np.ndarray
    """Events accepted per second of stream time, per line (N,)."""
    age_us: np.ndarray
    """Stream time since each line's newest accepted event (N,) int64."""
    t_us: int
    """Timestamp of the estimate: the newest event processed (−1 before any event)."""
    n_estimates: int
    """Fused estimates produced in this packet: EKF predictions + updates."""
    n_predictions: int
    n_updates: int
    n_discarded_several: int
    """Events consistent with several lines (intersections), discarded."""
    n_discarded_none: int
    """Events consistent with no line, discarded."""
    n_spurious: int
    """Events consistent with one line but far from its prototypes, discarded."""
    n_frames: int
    n_reacquired: int


def check_events_type(events: np.ndarray) -> None:
    """Raise TypeError/ValueError if ``events`` is not a 1-d numpy array of EVENT_DTYPE."""
    if not isinstance(events, np.ndarray) or (
        events.dtype is not EVENT_DTYPE and events.dtype != EVENT_DTYPE
    ):
        got = events.dtype if isinstance(events, np.ndarray) else type(events).__name__
        raise TypeError(f"events: expected a numpy array of EVENT_DTYPE {EVENT_DTYPE}, got {got}")
    if events.ndim != 1:
        raise ValueError(f"events: expected shape (N,), got {events.shape}")


def check_events(events: np.ndarray, camera: Camera, t_min: int | None = None) -> None:
    """Raise ValueError/TypeError if ``events`` is not a valid, time-ordered packet for ``camera``.

    ``t_min``: the previous packet's last timestamp (time must not run backwards across packets).
    """
    check_events_type(events)
    if len(events) == 0:
        return
    _check_columns(events_columns(events)[:3], camera, t_min)


def events_columns(events: np.ndarray) -> tuple[np.ndarray, ...]:
    """The packet's t, x, y, p as C-contiguous writable arrays: the one layout the kernels are
    compiled for. numba compiles a function again for each new layout and for read-only arrays:
    a one-event packet read from a read-only buffer (np.frombuffer, the simulated camera's chunks)
    is a contiguous read-only view that would compile the whole tracker mid-flight (a 14 s stall
    of the loop on PX4 SITL, 2026-12-25; about a minute on a fresh install)."""
    out = []
    for name in ("t", "x", "y", "p"):
        a = np.ascontiguousarray(events[name])
        out.append(a if a.flags.writeable else a.copy())
    return tuple(out)


def _check_columns(columns, camera: Camera, t_min: int | None) -> None:
    t, x, y = columns
    code, i = check_packet(
        t, x, y, -(2**62) if t_min is None else t_min, camera.width, camera.height
    )
    if code == 1:
        raise ValueError(
            f"events: timestamps must not run backwards; packet starts at t={int(t[0])} µs, "
            f"before the previous packet's last event t={t_min} µs"
        )
    if code == 2:
        raise ValueError(
            f"events: timestamps must be non-decreasing; t[{i}]={int(t[i])} µs < "
            f"t[{i - 1}]={int(t[i - 1])} µs"
        )
    if code == 3:
        bad = int(np.count_nonzero((x >= camera.width) | (y >= camera.height)))
        raise ValueError(
            f"events: pixel ({int(x[i])}, {int(y[i])}) at index {i} is outside the "
            f"{camera.width}×{camera.height} sensor ({bad} such events)"
        )


class LineTracker:
    """Tracks N lines through the event stream (paper Section III).

    ``initial_lines_px``: shape (N, 2) [θ, ρ] in centred pixels (the operator's pick or a
    pattern's projection). ``process`` takes time-ordered packets of EVENT_DTYPE.

    ``segments_px`` (optional, (N, 2, 2) image pixels (u, v), a row of NaN for a line without
    one): the segment of each line at the start, when the lines are the strokes of a known
    pattern (its projection). The rigid pattern carries the segments as it moves, and only the
    pixels along a line's segment vote in its event-frame Hough (see ``tracker.frames.segment_margin_px``).
    """

    def __init__(
        self,
        config: TrackerConfig,
        camera: Camera,
        initial_lines_px: np.ndarray,
        ekf: EkfConfig | None = None,
        *,
        segments_px: np.ndarray | None = None,
        half_width_px: np.ndarray | float | None = None,
    ) -> None:
        if not isinstance(config, TrackerConfig):
            raise TypeError(f"config: expected TrackerConfig, got {type(config).__name__}")
        self.config = config
        self.ekf_config = ekf if ekf is not None else EkfConfig()
        self.camera = camera
        self._undistort = kernel_table(camera)
        self._prm = self._params()
        lines = self._check_lines(initial_lines_px)
        self._init_state(lines, self._check_segments(segments_px, lines))
        self._seed_half_width(half_width_px)

    @classmethod
    def from_config(
        cls,
        cfg,
        initial_lines_px: np.ndarray,
        *,
        segments_px: np.ndarray | None = None,
        half_width_px: np.ndarray | float | None = None,
    ) -> LineTracker:
        """From an :class:`evtau.config.Config` (its tracker, ekf and camera sections)."""
        return cls(
            cfg.tracker,
            Camera.from_config(cfg.camera),
            initial_lines_px,
            cfg.ekf,
            segments_px=segments_px,
            half_width_px=half_width_px,
        )

    def _seed_half_width(self, half_width_px: np.ndarray | float | None) -> None:
        """Start the running stroke half width (the frame step's pair gate) from a known value:
        a pattern's stroke width projected at each line's depth. Learned from the first paired
        edges otherwise, it starts at 0 and passes 1 px after two pairs, and from then on pairs
        much wider than it are not associated: a 7 px stroke (the landing pad at 1.5 m) was never
        tracked from a standing start (issue 19). NaN or ≤ 0 for a line: not known."""
        if half_width_px is None:
            return
        hw = np.broadcast_to(np.asarray(half_width_px, dtype=float), self._hw.shape)
        known = np.isfinite(hw) & (hw > 0)
        self._hw[known] = hw[known]
        self._hl[known, H_PAIRS] = 1

    # --- set-up --------------------------------------------------------------------------------
    @staticmethod
    def _check_lines(lines: np.ndarray) -> np.ndarray:
        a = np.asarray(lines, dtype=float)
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(
                f"initial_lines_px: expected shape (N, 2) of [theta, rho], got {a.shape}"
            )
        if a.shape[0] == 0:
            raise ValueError("initial_lines_px: expected at least one line, got 0")
        return as_lines(a, "initial_lines_px")

    def _check_segments(self, segments: np.ndarray | None, lines: np.ndarray) -> np.ndarray:
        """Segments (N, 2, 2) in image pixels → centred (N, 4); NaN rows: no segment."""
        n = lines.shape[0]
        out = np.full((n, 4), np.nan)
        if segments is None:
            return out
        a = np.asarray(segments, dtype=float)
        if a.shape != (n, 2, 2):
            raise ValueError(
                f"segments_px: expected shape ({n}, 2, 2) (one pair of (u, v) endpoints per "
                f"line), got {a.shape}"
            )
        cam, tol = self.camera, self.config.frames.segment_line_tolerance_px
        for k in range(n):
            row = a[k]
            if np.isnan(row).all():
                continue
            if not np.isfinite(row).all():
                raise ValueError(
                    f"segments_px[{k}]: expected finite endpoints or all NaN, got {row}"
                )
            xy = row - (cam.cx, cam.cy)
            th, rh = lines[k]
            d = np.abs(xy @ (math.cos(th), math.sin(th)) - rh)
            if d.max() > tol:
                raise ValueError(
                    f"segments_px[{k}]: an endpoint is {d.max():.1f} px from line {k} "
                    f"(θ {math.degrees(th):.1f}°, ρ {rh:.1f} px); allowed ≤ {tol:g} px "
                    "(tracker.frames.segment_line_tolerance_px)"
                )
            out[k] = xy.reshape(4)
        return out

    def _params(self) -> np.ndarray:
        """The kernel's parameter vector (its layout: evtau/tracking/layout.py)."""
        return kernel_params(self.config, self.ekf_config, self.camera.cx, self.camera.cy)

    def _init_state(self, lines: np.ndarray, segments: np.ndarray) -> None:
        c, cam = self.config, self.camera
        n = lines.shape[0]
        self._x = lines.copy()
        self._P = np.zeros((n, 2, 2))
        self._P[:, 0, 0] = math.radians(self.ekf_config.initial_std_theta_deg) ** 2
        self._P[:, 1, 1] = self.ekf_config.initial_std_rho_px**2
        self._Qacc = np.zeros((n, 2))
        self._cos = np.cos(self._x[:, 0])
        self._sin = np.sin(self._x[:, 0])
        self._lost = np.zeros(n, dtype=np.int8)
        self._hw = np.zeros(n)
        self._hl = np.zeros((n, N_HEALTH), dtype=np.int64)
        self._hl[:, H_LAST_T] = -1
        self._hl[:, H_LAST_UPDATE_T] = -1
        self._ev = EventTrackerState(
            n, c.algorithm1.n_prototypes, c.algorithm1.buffer_size, c.algorithm1.max_per_prototype
        )
        self._ev.line[:] = self._x
        fc, widen = c.frames, c.loss.reacquire_gate_factor
        ht = math.ceil(widen * fc.assoc_gate_theta_deg / fc.hough_theta_deg)
        hr = math.ceil((widen * fc.assoc_gate_rho_px + fc.stroke_max_width_px) / fc.hough_rho_px)
        self._fr = FrameTrackerState(
            n, c.frame_events, cam.width, cam.height, (2 * ht + 3, 2 * hr + 3)
        )
        self._splitter = EventSplitter(c.gamma_e, c.gamma_i, c.seed)
        self._counters = np.zeros(N_COUNTERS, dtype=np.int64)
        self._t_us = -1
        self._t_start = -1
        self._fh = np.zeros((n, N_FHEALTH))
        self._fh[:, F_GOOD_TH] = self._x[:, 0]
        self._fh[:, F_GOOD_RH] = self._x[:, 1]
        self._fh[:, F_THETA0] = self._x[:, 0]
        self._fh[:, F_RHO0] = self._x[:, 1]
        self._fh[:, F_SCALE] = 1.0  # the pattern at its start (the identity similarity)
        self._fh[:, F_PHI] = 0.0
        self._fh[:, F_TX] = 0.0
        self._fh[:, F_TY] = 0.0
        self._fh[:, F_SEG : F_SEG + 4] = segments
        self._fh[:, F_BUD_T] = -1.0  # no event yet
        self._fh[:, F_RESID2] = math.nan  # its usual scatter not seen yet (the widest gate)
        self._fh[:, F_BUD_TH] = self._x[:, 0]  # the rate-limited reference starts on the line
        self._fh[:, F_BUD_RH] = self._x[:, 1]
        self._tau_us = self.config.loss.support_window_ms * 1000.0

    def reset(self, lines_px: np.ndarray, *, segments_px: np.ndarray | None = None) -> None:
        """Restart tracking from the lines (N, 2) (the number of lines may change).

        The split's random stream and the stream clock carry on; everything else starts afresh.
        """
        lines = self._check_lines(lines_px)
        segments = self._check_segments(segments_px, lines)
        splitter, t = self._splitter, self._t_us
        self._init_state(lines, segments)
        self._splitter, self._t_us = splitter, t

    # --- processing ----------------------------------------------------------------------------
    def process(self, events: np.ndarray, *, check: bool = True) -> TrackerOutput:
        """Process one packet (EVENT_DTYPE, shape (M,), time-ordered) and return the estimate.

        With ``check`` (the default) a packet with decreasing timestamps (also across packets),
        pixels outside the sensor or the wrong dtype is refused with ValueError/TypeError before
        any state changes. An empty packet returns the current estimate with no new estimates.
        ``check=False`` skips the O(M) checks for trusted sources (pixels outside the sensor are
        then ignored by the event frame but are not otherwise rejected).
        """
        if check:
            check_events_type(events)
        n = len(events)
        if n == 0:
            self._counters[:] = 0
            return self._output()
        # contiguous writable columns: one compiled specialisation, streaming memory access
        t, x, y, p = events_columns(events)
        if check:
            _check_columns((t, x, y), self.camera, self._t_us if self._t_us >= 0 else None)
        self._counters[:] = 0
        if self._t_start < 0:
            self._t_start = int(t[0])
            self._hl[self._hl[:, H_LAST_T] < 0, H_LAST_T] = int(t[0])
        t_prev = self._t_us if self._t_us >= 0 else int(t[0])
        labels = self._splitter.labels(n)
        ev, fr = self._ev, self._fr
        t_last = process_packet(
            t,
            x,
            y,
            p,
            labels,
            self._undistort,
            self._prm,
            Lines(
                self._x,
                self._P,
                self._Qacc,
                self._cos,
                self._sin,
                self._lost,
                self._hl,
                self._hw,
                self._fh,
            ),
            ev.record(),
            fr.record(),
            self._counters,
            t_prev,
            self._tau_us,
        )
        if t_last >= 0:
            self._t_us = int(t_last)
        return self._output()

    def _output(self) -> TrackerOutput:
        c = self._counters
        lines, cov = canonical_state(self._x, self._P)
        return TrackerOutput(
            lines_px=lines,
            covariances=cov,
            tracked=self._lost == 0,
            stale=self._fh[:, F_AGE_US] > self.config.loss.stale_age_ms * 1000.0,
            support_rate_hz=self._fh[:, F_SUPPORT].copy(),
            age_us=self._fh[:, F_AGE_US].astype(np.int64),
            t_us=self._t_us,
            n_estimates=int(c[C_PRED] + c[C_UPD]),
            n_predictions=int(c[C_PRED]),
            n_updates=int(c[C_UPD]),
            n_discarded_several=int(c[C_MULTI]),
            n_discarded_none=int(c[C_NONE]),
            n_spurious=int(c[C_SPUR]),
            n_frames=int(c[C_FRAMES]),
            n_reacquired=int(c[C_REACQ]),
        )

    # --- state ---------------------------------------------------------------------------------
    @property
    def n_lines(self) -> int:
        return self._x.shape[0]

    @property
    def lines_px(self) -> np.ndarray:
        """Fused lines (N, 2), canonical [θ, ρ] in centred pixels."""
        return canonical_state(self._x, self._P)[0]

    @property
    def segments_px(self) -> np.ndarray:
        """The lines' segments given at the start, (N, 2, 2) image pixels; NaN rows: none."""
        seg = self._fh[:, F_SEG : F_SEG + 4].reshape(-1, 2, 2)
        return seg + (self.camera.cx, self.camera.cy)

    @property
    def current_segments_px(self) -> np.ndarray:
        """The segments where the pattern's similarity (fitted at the last event frame) carried
        them, (N, 2, 2) image pixels; NaN rows for lines without one, and while the similarity
        is not determined (fewer than three lines tracked). A new tracker's: its start ones."""
        seg = np.array([carried_segment(self._fh, k) for k in range(len(self._fh))])
        return seg.reshape(-1, 2, 2) + (self.camera.cx, self.camera.cy)

    @property
    def covariances(self) -> np.ndarray:
        """EKF covariances (N, 2, 2) of :attr:`lines_px`."""
        return canonical_state(self._x, self._P)[1]

    @property
    def event_lines_px(self) -> np.ndarray:
        """The event-by-event tracker's own lines (N, 2) (centroids of B_l), canonical."""
        return canonical_state(self._ev.line, self._P)[0]

    @property
    def event_state(self) -> EventTrackerState:
        """Algorithm 1's state (prototypes, buffers), for inspection; do not modify."""
        return self._ev

    def health(self) -> tuple[LineHealth, ...]:
        """Health of every line (see :class:`LineHealth`)."""
        t = self._t_us
        elapsed = max(t - self._t_start, 0) if self._t_start >= 0 else 0
        out = []
        for l in range(self.n_lines):
            last = int(self._hl[l, H_LAST_T])
            upd = int(self._hl[l, H_LAST_UPDATE_T])
            out.append(
                LineHealth(
                    index=l,
                    tracked=not bool(self._lost[l]),
                    stale=bool(self._fh[l, F_AGE_US] > self.config.loss.stale_age_ms * 1000.0),
                    lost_reason=_LOST_REASONS[int(self._hl[l, H_LOST_WHY])]
                    if self._lost[l]
                    else "",
                    half_width_px=float(self._hw[l]) if self._hl[l, H_PAIRS] > 0 else float("nan"),
                    support_rate_hz=float(self._fh[l, F_SUPPORT]),
                    age_us=max(t - last, 0) if last >= 0 and t >= 0 else 0,
                    frame_age_us=(t - upd) if upd >= 0 else -1,
                    std_theta_rad=float(math.sqrt(max(self._P[l, 0, 0], 0.0))),
                    std_rho_px=float(math.sqrt(max(self._P[l, 1, 1], 0.0))),
                    n_accepted=int(self._hl[l, H_ACCEPTED]),
                    n_updates=int(self._hl[l, H_UPDATES]),
                    tracked_us=int(self._fh[l, F_TRACKED_US]),
                    lost_count=int(self._hl[l, H_LOST_COUNT]),
                    lifetime=min(float(self._fh[l, F_TRACKED_US] / elapsed), 1.0)
                    if elapsed > 0
                    else 1.0,
                )
            )
        return tuple(out)
