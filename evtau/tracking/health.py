"""Health of each tracked line: support, freshness, uncertainty, loss and lifetime."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LineHealth"]


@dataclass(frozen=True)
class LineHealth:
    """One line's health at the end of the latest packet.

    A line is *lost* when its newest accepted event is older than ``tracker.lost_age_ms`` (stream
    time) or its ρ standard deviation exceeds ``tracker.lost_std_px``; it is re-acquired when an
    event frame shows a line within the widened association gate, which restarts its EKF and its
    prototypes there.
    """

    index: int
    tracked: bool
    """False while the line is lost."""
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
