"""An event frame's candidate is refitted to the pixels of its edges, not left on its Hough bins.

The Hough peak of an edge sits on its bins (0.5°, 1 px), and the centroid of its 3 × 3 votes
does not interpolate between them well: a stroke tilted between θ bins came out 0.2–0.75° off
(issue 19 item 7: hovering, lone edges a bin off walked their line). Each edge is fitted (total
least squares) to the frame pixels within one ρ bin of its peak; a fit whose pixels scatter
across it more than an edge's do (clutter in its band) is not taken.
"""

import math

import numpy as np
import pytest
from conftest import frame_candidate

from evtau.tracking.frame_tracker import CAND_DIRECT, CAND_EDGE

CX, CY = 172.5, 129.5


def _edge_pixels(theta, rho, along=(-80.0, 80.0), pol=1.0):
    """The distinct sensor pixels of an edge (θ, ρ) (centred), as an event frame holds them."""
    a = np.arange(*along, 1.0)
    x = rho * math.cos(theta) - a * math.sin(theta) + CX
    y = rho * math.sin(theta) + a * math.cos(theta) + CY
    uv = np.unique(np.stack([np.rint(x), np.rint(y)], 1), axis=0)
    return uv[:, 0] - CX, uv[:, 1] - CY, np.full(len(uv), pol)


def _frame(*edges):
    x, y, p = (np.concatenate(v) for v in zip(*edges, strict=True))
    return frame_candidate(x, y, p)


STROKES = [(1.3, 1.7, 3.3), (-0.8, -0.6, 2.6), (2.2, 2.9, 4.1), (0.35, 0.2, 3.0)]
"""Tilt from the tracked line y = 0.5 (deg), centre ρ and half width (px): between the bins."""


@pytest.mark.parametrize(("tilt", "centre", "hw"), STROKES)
def test_a_stroke_between_the_bins_is_observed_at_its_edges_fit(tilt, centre, hw):
    th = math.pi / 2 + math.radians(tilt)
    c = _frame(_edge_pixels(th, centre - hw, pol=1.0), _edge_pixels(th, centre + hw, pol=-1.0))
    assert c[2] > 0 and c[5] == CAND_DIRECT
    # from the peaks alone: 0.195°, 0.744°, 0.041°, 0.088° off (2026-12-24)
    assert abs(math.degrees(c[0] - th)) < 0.12
    assert abs(c[1] - centre) < 0.05 and abs(c[4] - hw) < 0.05


@pytest.mark.parametrize(("tilt", "rho"), [(-0.8, -2.3), (0.6, 2.8), (-1.3, 2.8), (1.3, 3.4)])
def test_a_lone_edge_between_the_bins_is_observed_at_its_fit(tilt, rho):
    th = math.pi / 2 + math.radians(tilt)
    c = _frame(_edge_pixels(th, rho))
    # a lone edge of unknown width: its line is taken 0.5 px (the half width assumed of a
    # stroke not yet measured) on the tracked line's (ρ = 0.5) side of it
    assert c[2] > 0 and c[5] == CAND_EDGE
    # from the peak alone: 1.19°, 0.38°, 0.30°, 0.20° off (2026-12-24)
    assert abs(math.degrees(c[0] - th)) < 0.12
    assert abs(c[1] - (rho - math.copysign(0.5, rho - 0.5))) < 0.08


@pytest.mark.parametrize(("tilt", "centre", "hw"), STROKES)
def test_clutter_in_an_edges_band_does_not_pull_the_fit(tilt, centre, hw):
    """A ball's edge crossing near the end of the ON edge, 1–2 px beyond it: the fit takes the
    clean pixels or, where the clutter widens the band, keeps the peak (0.75° off at most here)."""
    th = math.pi / 2 + math.radians(tilt)
    a = np.repeat(np.arange(60.0, 70.0), 2)
    d = centre - hw - 1.0 + np.tile([0.0, -1.0], 10)
    ball = (
        np.rint(d * math.cos(th) - a * math.sin(th) + CX) - CX,
        np.rint(d * math.sin(th) + a * math.cos(th) + CY) - CY,
        np.ones(len(a)),
    )
    c = _frame(
        _edge_pixels(th, centre - hw, pol=1.0), _edge_pixels(th, centre + hw, pol=-1.0), ball
    )
    assert c[2] > 0
    assert abs(math.degrees(c[0] - th)) < 0.8 and abs(c[1] - centre) < 0.1
