"""Configuration of the line tracker (paper Section III) and of its per-line EKF."""

from __future__ import annotations

from dataclasses import dataclass

from evtau._configbase import ConfigError, Section, param

__all__ = ["EkfConfig", "TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig(Section):
    """Event-by-event (Algorithm 1) and event-frame line trackers."""

    n_prototypes: int = param(6, "Prototype events per line, N_P", ge=2, le=64)
    buffer_size: int = param(20, "Buffer B_l of events per line, |B_l|", ge=2, le=1024)
    gamma_e: float = param(
        0.6, "Share of events sent to the event-by-event tracker, γe", ge=0.0, le=1.0
    )
    gamma_i: float = param(
        0.4, "Share of events sent to the event-frame tracker, γi", ge=0.0, le=1.0
    )
    frame_events: int = param(2000, "Event frame = the last N events (a count window)", ge=10)
    seed: int = param(0, "Seed of the random event split", ge=0)

    def check(self) -> None:
        if self.gamma_e + self.gamma_i > 1.0 + 1e-12:
            raise ConfigError(
                f"gamma_e + gamma_i = {self.gamma_e + self.gamma_i:g} is out of range; "
                "allowed at most 1 (the two streams are disjoint)"
            )
        if self.buffer_size < self.n_prototypes:
            raise ConfigError(
                f"buffer_size = {self.buffer_size} is out of range; allowed ≥ n_prototypes "
                f"({self.n_prototypes})"
            )


@dataclass(frozen=True)
class EkfConfig(Section):
    """One EKF per line over (θ, ρ)."""

    observation_reliability: float = param(
        2.0, "How much more reliable observations are than predictions (variance ratio)", gt=0.0
    )
