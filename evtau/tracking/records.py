"""The tracker's state as named records of arrays, as the numba kernels take it (packet.py).

Each record groups the arrays of one concern, so that a kernel takes a few records instead of
dozens of loose arrays. They are plain ``collections.namedtuple`` s, which numba types and reads
by field name. Reading an array field costs a reference count (an atomic increment and
decrement) at each read, so the per-event step (packet.process_packet's loop) reads its arrays
through locals taken out of the records once per packet, and the per-frame and per-packet steps
take the records. The arrays are owned and allocated by
:class:`~evtau.tracking.tracker.LineTracker`, :class:`~evtau.tracking.event_tracker.EventTrackerState`
and :class:`~evtau.tracking.frame_tracker.FrameTrackerState`, and updated in place.
"""

from __future__ import annotations

from collections import namedtuple

__all__ = [
    "Algorithm1",
    "EventLimits",
    "FitLimits",
    "Frames",
    "HoughParams",
    "Lines",
    "Peaks",
    "RateLimits",
    "Scratch",
    "Window",
]

Lines = namedtuple("Lines", "x P Qacc cos sin lost health hw fhealth")
"""Per line: the EKF state [θ, ρ] and covariance, the process noise since the last update, the
consistency gate's cos/sin of θ, lost flag, integer and float health (packet.py's H_* / F_*
columns) and the stroke half width (px)."""

Algorithm1 = namedtuple(
    "Algorithm1", "proto_u proto_v proto_t buf_u buf_v buf_t buf_p head count sums eline evalid"
)
"""Algorithm 1's prototypes P_l, buffers B_l (per prototype FIFOs), the Hough sums of B_l and
its last fitted line (event_tracker.py)."""

Frames = namedtuple(
    "Frames", "ring_u ring_v ring_t ring_p fcount image pix_x pix_y pix_p acc cand seg"
)
"""The event-frame ring, its counters, the frame's scratch image and pixels, the Hough window,
the per-line candidates and voting segments (frame_tracker.py)."""

Scratch = namedtuple("Scratch", "gates theta rho wknown riding resid2")
"""Per packet, per line: the consistency gate (px), the θ and ρ its cos/sin were taken at, the
stroke width knowledge (WIDTH_*), whether a lost line rides with its pattern and B_l's residual
gate (px², the line's own scatter's)."""

FitLimits = namedtuple("FitLimits", "cx cy min_spread2 min_fit max_resid2 max_step max_step_rh")
"""The event step's limits on B_l's Hough centroid (packet._centroid_step), read from the
parameter vector once per packet: a record of numbers costs nothing to read, as one of arrays
does."""

RateLimits = namedtuple("RateLimits", "rate_th rate_rh slack_th slack_rh scale excess_max aging")
"""The event step's rate limit on the fused line (packet._rate_limit), once per packet."""

EventLimits = namedtuple("EventLimits", "fit rate assoc buffer_size aging ekf")
"""All the event step (packet.process_packet's loop) reads of the parameters, once per packet:
FitLimits, RateLimits, Algorithm 1's association (margin, near, spacing, reach; px), |B_l|, the
aging (µs) and the EKF's (q_θ, q_ρ, r_min θ, r_min ρ)."""

HoughParams = namedtuple(
    "HoughParams",
    "gate_theta gate_rho widen d_theta d_rho scale min_votes seg_min_votes pair_max unknown_hw "
    "pol_min",
)
"""The event frame's Hough window and association (frame_tracker.frame_candidates): the gates
(rad, px) and their widening for a lost line, the bins (rad, px), the θ weight of the Hough
distance, the votes of a cluster (whole line, segment), the widest stroke (px), the half width
assumed of a stroke not yet measured (px) and the polarity purity of a stroke's edge."""

Window = namedtuple("Window", "th rh c s ht hr nt nr g_t g_r sin_g seg_lo seg_hi seg_on")
"""One line's Hough window (frame_tracker._window): the line, cos/sin of θ, half and full sizes
in bins (θ, ρ), the gates, the reach of the θ columns, and the voting segment (seg_on False:
the whole line)."""

Peaks = namedtuple("Peaks", "theta rho votes polarity")
"""The window's peaks (frame_tracker._peaks): θ, ρ, votes, and mean polarity (NaN until needed)."""
