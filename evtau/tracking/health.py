"""Health of each tracked line: support, freshness, uncertainty, loss and lifetime."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LineHealth"]


@dataclass(frozen=True)
class LineHealth:
    """One line's health at the end of the latest packet.

    A line is *lost* on evidence that it is not where it is estimated: event frames showing
    structure near it but not the line (``tracker.loss.lost_missed_frames`` in a row: another
    structure, a short contour where a long line was, a lone edge of the wrong width), silence
    for ``tracker.loss.lost_age_ms`` while other lines accept events (the camera moves but this line
    does not show: occluded or out of view), or a ρ standard deviation above
    ``tracker.loss.lost_std_px``. Silence alone is not loss: an event camera that barely moves makes
    few events or none, and the last estimate stands; such a line is *stale* after
    ``tracker.loss.stale_age_ms``. A lost line returns to its last confirmed estimate and is
    re-acquired when an event frame shows the line within the widened association gate (a stroke
    only by a pair of its edges of its width), which restarts its EKF and its prototypes there.
    """

    index: int
    tracked: bool
    """False while the line is lost."""
    stale: bool
    """No accepted event for ``tracker.loss.stale_age_ms`` (the estimate stands but is old)."""
    lost_reason: str
    """Why the line is lost ('' while tracked)."""
    half_width_px: float
    """Half width of the line's stroke learnt from paired edges (NaN: not yet known)."""
    support_rate_hz: float
    """Events accepted by Algorithm 1 per second of stream time (exponential average)."""
    age_us: int
    """Stream time since the line's newest accepted event."""
    frame_age_us: int
    """Stream time since the line's latest event-frame update (−1: never)."""
    std_theta_rad: float
    std_rho_px: float
    n_accepted: int
    """Events accepted by Algorithm 1 since the line was (re)initialised."""
    n_updates: int
    """Event-frame observations fused since the line was (re)initialised."""
    tracked_us: int
    """Stream time during which the line was tracked (not lost), since initialisation."""
    lost_count: int
    """How many times the line was lost."""
    lifetime: float
    """Fraction of the stream time since initialisation during which the line was tracked."""
