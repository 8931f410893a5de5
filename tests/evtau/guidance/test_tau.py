"""Eq. (1)–(2): intrinsic-tau shape, derivatives, coupling, peak speed."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evtau.guidance.tau import CoupledGaps, TauProfile, peak_speed, shortest_tg

KS = [0.1, 0.25, 0.4, 0.5]


@pytest.mark.parametrize("k", KS)
@pytest.mark.parametrize("Tg", [2.0, 7.5])
def test_derivatives_match_finite_differences(k, Tg):
    prof = TauProfile(Tg, k)
    t = np.linspace(0.05, Tg - 0.05, 37)
    h = 1e-5
    fd1 = (prof.r(t + h) - prof.r(t - h)) / (2 * h)
    fd2 = (prof.dr(t + h) - prof.dr(t - h)) / (2 * h)
    np.testing.assert_allclose(prof.dr(t), fd1, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(prof.ddr(t), fd2, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("k", KS)
def test_closed_at_tg_and_after(k):
    prof = TauProfile(3.0, k)
    for t in (3.0, 3.5, 100.0):
        assert prof.r(t) == 0.0 and prof.dr(t) == 0.0 and prof.ddr(t) == 0.0
    assert prof.r(0.0) == 1.0 and prof.dr(0.0) == 0.0
    # approaching Tg from below, velocity goes to 0
    assert abs(prof.dr(3.0 - 1e-9)) < 1e-6


@pytest.mark.parametrize("k", [0.1, 0.25, 0.4])
def test_acceleration_vanishes_at_tg_for_k_below_half(k):
    prof = TauProfile(2.0, k)
    near = [abs(float(prof.ddr(2.0 - eps))) for eps in (1e-4, 1e-7, 1e-12)]
    assert near[0] > near[1] > near[2] and near[2] < 1e-4  # χ''(t) → 0 as t → Tg


def test_acceleration_does_not_vanish_at_tg_for_k_half():
    """k = 0.5 (the paper's choice) ends at rest but with χ'' = 8 χ(0)/Tg², not 0."""
    Tg = 2.0
    prof = TauProfile(Tg, 0.5)
    assert prof.ddr(Tg - 1e-9) == pytest.approx(8.0 / Tg**2, rel=1e-6)


@given(st.floats(0.01, 0.5), st.floats(0.5, 20.0))
def test_peak_rate_is_the_maximum(k, Tg):
    prof = TauProfile(Tg, k)
    t = np.linspace(0.0, Tg, 20001)
    assert np.max(np.abs(prof.dr(t))) <= prof.peak_rate() * (1 + 1e-9)
    assert np.max(np.abs(prof.dr(t))) >= prof.peak_rate() * (1 - 1e-4)


def test_peak_speed_formula_k_half():
    d, Tg = 1.5, 2.0
    assert peak_speed(d, Tg) == pytest.approx(8 * d / (3 * np.sqrt(3) * Tg))
    assert TauProfile(Tg).t_peak() == pytest.approx(Tg / np.sqrt(3))
    assert shortest_tg(d, peak_speed(d, Tg)) == pytest.approx(Tg)


@pytest.mark.parametrize("kappa", [0.5, 1.0, 2.0])
def test_coupled_gaps_have_tau_kappa_times_main(kappa):
    prof = TauProfile(4.0, 0.5)
    g0 = np.array([-0.3, 0.12, -0.05, 0.2])
    cg = CoupledGaps(g0, prof, kappa)
    assert cg.main == 0  # the largest at t = 0
    for t in (0.3, 1.1, 2.5, 3.7):
        ref, rate = cg.reference(t)
        tau = ref / rate
        np.testing.assert_allclose(tau[1:], kappa * tau[0], rtol=1e-9)
        # rates are the time derivatives of the references
        h = 1e-6
        fd = (cg.reference(t + h)[0] - cg.reference(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(rate, fd, rtol=1e-5, atol=1e-9)
    ref, rate = cg.reference(4.0)
    assert np.all(ref == 0.0) and np.all(rate == 0.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"Tg": 0.0}, "Tg"),
        ({"Tg": -1.0}, "Tg"),
        ({"Tg": 2.0, "k": 0.6}, "k"),
        ({"Tg": 2.0, "k": 0.0}, "k"),
    ],
)
def test_invalid_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TauProfile(**kwargs)


def test_invalid_kappa():
    with pytest.raises(ValueError, match="kappa"):
        CoupledGaps(np.array([1.0]), TauProfile(2.0), kappa=0.0)


@pytest.mark.parametrize("k", KS)
def test_closure_rate_is_the_inverse_tau(k):
    prof = TauProfile(4.0, k)
    t = np.linspace(0.0, 3.95, 41)
    np.testing.assert_allclose(prof.closure_rate(t), -prof.dr(t) / prof.r(t), rtol=1e-9, atol=1e-12)
    assert prof.closure_rate(0.0) == 0.0
    assert prof.closure_rate(4.0) == np.inf and prof.closure_rate(9.0) == np.inf
