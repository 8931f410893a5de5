"""An oracle "tracker" for the simulator: the analytic lines instead of tracked ones.

``groundstation maneuver --headless --oracle`` flies guidance on perfect lines, which separates the
guidance and vehicle errors from the tracker's (the paper's Fig. 6 mixes all three).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from evtau.tracking.tracker import TrackerOutput

__all__ = ["OracleTracker"]


class OracleTracker:
    """Duck-types :class:`evtau.tracking.tracker.LineTracker` from the simulator's ground truth."""

    def __init__(self, world) -> None:
        """``world``: a source with ``ground_truth()`` (SimWorld, SimCameraSource)."""
        self.world = world
        self._tracked_us = 0

    def process(self, events: np.ndarray) -> TrackerOutput:
        truth = self.world.ground_truth()
        lines = truth.hough_px[truth.tracked]
        n = len(lines)
        values = {}
        for f in dataclasses.fields(TrackerOutput):
            values[f.name] = 0
        values.update(
            lines_px=lines,
            covariances=np.zeros((n, 2, 2)),
            tracked=truth.visible[truth.tracked].copy(),
            support_rate_hz=np.full(n, np.inf),
            age_us=np.zeros(n, dtype=np.int64),
            t_us=int(events["t"][-1]) if len(events) else -1,
            n_estimates=1 if len(events) else 0,
        )
        if "stale" in values:
            values["stale"] = np.zeros(n, dtype=bool)
        return TrackerOutput(**values)

    def health(self):
        return ()
