"""The outer velocity loop makes a sluggish plant follow the reference closer."""

import numpy as np

from evtau.guidance.compensation import VelocityCompensator


def fly(comp, gain=0.68, tau=0.3, T=3.0, dt=1e-3):
    v = np.zeros(3)
    ref = np.array([0.0, 0.0, 0.5])
    for i in range(int(T / dt)):
        u = comp.update(i * dt, ref, v)
        v = v + dt * (gain * u - v) / tau  # steady state follows only 68 % of the command
    return v


def test_passthrough_when_off():
    c = VelocityCompensator()
    np.testing.assert_allclose(c.update(0.0, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0]), [1.0, 2.0, 3.0])


def test_p_loop_reduces_steady_state_error():
    plain = fly(VelocityCompensator())
    p = fly(VelocityCompensator(kp=2.0))
    assert abs(0.5 - plain[2]) > 0.15  # 0.34 m/s for 0.5 commanded
    assert abs(0.5 - p[2]) < 0.5 * abs(0.5 - plain[2])


def test_integral_removes_it_and_is_clamped():
    pi = fly(VelocityCompensator(kp=1.0, ki=3.0), T=8.0)
    assert abs(0.5 - pi[2]) < 0.01
    c = VelocityCompensator(kp=0.0, ki=100.0, integral_limit_m_s=0.2)
    for i in range(100):
        out = c.update(i * 0.01, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert out[0] <= 1.2 + 1e-12
