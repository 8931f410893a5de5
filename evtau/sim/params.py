"""Configuration of the simulator: scene, lighting, event camera and vehicle."""

from __future__ import annotations

from dataclasses import dataclass

from evtau._configbase import Section, param

__all__ = ["SimConfig"]


@dataclass(frozen=True)
class SimConfig(Section):
    """Simulated flight (placeholder fields; the simulator defines the rest)."""

    seed: int = param(0, "Seed of every random process of the simulation", ge=0)
