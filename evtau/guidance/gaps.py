"""Gaps between tracked and goal lines (paper Section IV).

Each line defines two gaps, one in θ (circular difference) and one in ρ (Euclidean difference),
taken in the representation of the tracked line that is closest to its goal line, so that the
(θ, ρ) ≡ (θ + π, −ρ) identity never produces a jump of π. Stacking order: line i contributes
entries 2i (θ) and 2i + 1 (ρ). Sign: a gap is ``tracked − goal``.
"""

from __future__ import annotations

import numpy as np

from evtau.geometry.lines import as_lines, closest_representation

__all__ = ["gap_vector", "features_near_goal"]


def features_near_goal(tracked: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Tracked lines (N, 2) re-expressed in the representation closest to their goal lines (N, 2)."""
    tracked = as_lines(tracked, "tracked")
    goal = as_lines(goal, "goal")
    if tracked.shape != goal.shape:
        raise ValueError(f"tracked and goal lines differ in shape: {tracked.shape} vs {goal.shape}")
    return closest_representation(tracked, goal)


def gap_vector(tracked: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Gaps (2N,) = [θ₁ − θ₁*, ρ₁ − ρ₁*, …] with θ differences in [−π/2, π/2)."""
    s = features_near_goal(tracked, goal)
    return (s - np.atleast_2d(goal)).reshape(-1)
