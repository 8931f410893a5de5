import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from evtau.tracking.ekf import canonical_state, ekf_predict, ekf_update, innovation


def test_innovation_is_circular_and_flips_rho():
    # z just past π is the same line as (z − π, −ρ): the innovation is small
    dt, dr = innovation(0.01, 50.0, math.pi - 0.01, -50.5)
    assert abs(dt - (-0.02)) < 1e-12
    assert abs(dr - 0.5) < 1e-12
    dt, dr = innovation(1.0, 10.0, 1.0 + 2 * math.pi + 0.1, 10.2)
    assert abs(dt - 0.1) < 1e-9 and abs(dr - 0.2) < 1e-9


def test_update_moves_two_thirds_towards_observation_when_twice_as_reliable():
    x = np.array([1.0, 10.0])
    P = np.zeros((2, 2))
    Qacc = np.zeros(2)
    for _ in range(100):  # predictions accumulate Q into P and Qacc
        ekf_predict(x, P, Qacc, 0.0, 0.0, 1e-6, 1e-2)
    ekf_update(x, P, Qacc, 1.0, 13.0, 2.0, 1e-12, 1e-12)
    # R = Qacc / 2, P = Qacc → gain 2/3
    assert abs(x[1] - 12.0) < 1e-9
    assert np.all(Qacc == 0.0)


def test_canonical_state_transforms_covariance():
    x = np.array([[math.pi + 0.2, 5.0], [-0.3, 2.0]])
    P = np.array([[[1.0, 0.3], [0.3, 2.0]], [[1.0, -0.1], [-0.1, 3.0]]])
    xc, Pc = canonical_state(x, P)
    assert np.allclose(xc, [[0.2, -5.0], [math.pi - 0.3, -2.0]])
    assert np.allclose(Pc[:, 0, 1], [-0.3, 0.1]) and np.allclose(Pc[:, 0, 0], P[:, 0, 0])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.booleans(),
            st.floats(-4.0, 4.0),
            st.floats(-300.0, 300.0),
            st.floats(1e-8, 1e-2),
            st.floats(1e-4, 10.0),
        ),
        min_size=1,
        max_size=60,
    ),
    st.floats(0.1, 10.0),
)
def test_covariance_stays_symmetric_positive_definite(steps, reliability):
    x = np.array([0.5, 20.0])
    P = np.diag([1e-4, 4.0])
    Qacc = np.zeros(2)
    for is_update, zt, zr, qt, qr in steps:
        if is_update:
            ekf_update(x, P, Qacc, zt, zr, reliability, 1e-8, 1e-4)
        else:
            ekf_predict(x, P, Qacc, 0.001, 0.1, qt, qr)
        assert np.allclose(P, P.T, rtol=0, atol=1e-15 * max(1.0, abs(P).max()))
        assert np.all(np.linalg.eigvalsh(P) > 0.0)
        assert np.all(np.isfinite(x))
