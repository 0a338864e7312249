"""The pre-flight check's math, on plain arrays: the sampled loops against their characteristic
polynomials written by hand, the Routh–Hurwitz condition of eq 23 and the contact stiffness."""

import math

import numpy as np
import pytest

from drake_prioctl.check import contact
from drake_prioctl.check.continuous import force_cubic, second_order
from drake_prioctl.check.sampled import (
    Sampling,
    boundary,
    damping_ratio,
    force_loop,
    observer_pole,
    second_order_loop,
    spectrum,
)

H = 1e-3


def _live(z: np.ndarray) -> np.ndarray:
    """The poles that are not memory overwritten each tick (|z| > 1e-9), sorted."""
    z = z[np.abs(z) > 1e-9]
    return np.sort_complex(np.round(z, 10))


def _roots(coefficients) -> np.ndarray:
    return np.sort_complex(np.round(np.roots(coefficients), 10))


@pytest.mark.parametrize("kp, kd", [(900.0, 60.0), (4e4, 300.0), (3e6, 10.0)])
def test_undelayed_loop_is_the_semi_implicit_euler_recurrence(kp, kd):
    """With the plant's own state and no delay, x(n+1) − 2x(n) + x(n−1) = −h²kp x(n) −
    h kd (x(n) − x(n−1)): the loop's poles are the roots of z² + (h²kp + h kd − 2) z +
    (1 − h kd)."""
    z = np.linalg.eigvals(second_order_loop(kp, kd, Sampling(h=H)))
    expected = _roots([1.0, H * H * kp + H * kd - 2.0, 1.0 - H * kd])
    np.testing.assert_allclose(_live(z), expected, atol=1e-8)


def test_undelayed_boundaries_are_jurys():
    """Jury's conditions on that polynomial: stable iff kp > 0, 0 < kd < 2/h and
    kp < (4 − 2 h kd)/h², which `boundary` finds to 1e-7."""
    for kd in (20.0, 60.0, 600.0):
        found = boundary(
            lambda g, kd=kd: spectrum(second_order_loop(g, kd, Sampling(h=H))).radius, 900.0
        )
        assert found == pytest.approx((4.0 - 2.0 * H * kd) / H**2, rel=1e-7)
    found = boundary(lambda g: spectrum(second_order_loop(1.0, g, Sampling(h=H))).radius, 60.0)
    assert found == pytest.approx((4.0 - H * H) / (2.0 * H), rel=1e-7)


def test_one_tick_of_delay():
    """With the command applied one tick late the recurrence gains a step:
    z³ − 2z² + (1 + h²kp + h kd) z − h kd; at kd = 60 it is stable up to kp ≈ 5.64e4 (the
    figure DRAKE_NOTES measured on a decoupled loop)."""
    kp, kd = 2e4, 60.0
    z = np.linalg.eigvals(second_order_loop(kp, kd, Sampling(h=H, delay=1)))
    expected = _roots([1.0, -2.0, 1.0 + H * H * kp + H * kd, -H * kd])
    np.testing.assert_allclose(_live(z), expected, atol=1e-8)
    radius = lambda g: spectrum(second_order_loop(g, kd, Sampling(h=H, delay=1))).radius  # noqa: E731
    assert boundary(radius, 900.0) == pytest.approx(5.64e4, rel=2e-3)


def test_the_observer_is_its_own_mode_when_the_velocity_is_the_plants():
    """Read from the plant's own state, the residual sees nothing of the loop: the compensated
    loop's poles are the uncompensated one's plus the observer's own, (2 − Kh)/(2 + Kh) for the
    trapezoid and 1 − Kh for the momentum balance (eq 22 discretised)."""
    kp, kd, K = 900.0, 60.0, 150.0
    bare = _live(np.linalg.eigvals(second_order_loop(kp, kd, Sampling(h=H))))
    for trapezoidal in (True, False):
        s = Sampling(h=H, observer_gain=K, trapezoidal=trapezoidal)
        z = _live(np.linalg.eigvals(second_order_loop(kp, kd, s)))
        pole = observer_pole(K, H, trapezoidal)
        np.testing.assert_allclose(z, np.sort_complex(np.r_[bare, pole]), atol=1e-8)
    assert observer_pole(3000.0, H, True) < 0 < observer_pole(1500.0, H, True)
    assert abs(observer_pole(2100.0, H, False)) > 1 > abs(observer_pole(1900.0, H, False))


def test_a_differentiated_velocity_couples_the_observer():
    """With a filtered velocity estimate the residual sees the filter's lag as a push, and the
    compensation feeds it back: at 50 Hz the stable kp at kd = 60 falls from 4.0e6 without the
    compensation to 4.2e4 with it (the simulation agrees: docs/check.md)."""
    a = math.exp(-2.0 * math.pi * 50.0 * H)
    for compensate, expected in ((False, 3.98e6), (True, 4.22e4)):
        s = Sampling(
            h=H, measured=True, velocity_pole=a, observer_gain=150.0, compensate=compensate
        )
        found = boundary(lambda g, s=s: spectrum(second_order_loop(g, 60.0, s)).radius, 900.0)
        assert found == pytest.approx(expected, rel=5e-3)


def test_held_force_loop_is_a_per_tick_gain():
    """Held, the contact force of the step is the push: F(n+1) = F(n) + Λ (K_fp e(n) + K_fi
    I(n)), with I(n) holding the step's own error. Its poles are the roots of
    z² − (2 − g − g_i) z + (1 − g), g = Λ K_fp, g_i = h Λ K_fi, stable while g < 2 − g_i/2."""
    mass, kp, ki = 15.8, 0.1, 2.0
    g, gi = mass * kp, H * mass * ki
    z = np.linalg.eigvals(force_loop(kp, ki, 40.0, Sampling(h=H), mass=mass, stiffness=None))
    np.testing.assert_allclose(_live(z), _roots([1.0, g + gi - 2.0, 1.0 - g]), atol=1e-8)

    def radius(k):
        return spectrum(force_loop(k, ki, 40.0, Sampling(h=H), mass=mass, stiffness=None)).radius

    assert boundary(radius, kp) == pytest.approx((2.0 - gi / 2.0) / mass, rel=1e-7)


def test_compliant_force_loop_tends_to_eq_23_in_continuous_time():
    """On a compliant contact sampled fast, the loop's poles are e^{sh} of the roots of
    s³ + K_fd s² + k_e K_fp s + k_e K_fi (eq 23 with eq 40)."""
    kp, ki, kd, k_e, mass, h = 0.1, 2.0, 40.0, 5000.0, 12.8, 1e-5
    z = np.linalg.eigvals(force_loop(kp, ki, kd, Sampling(h=h), mass=mass, stiffness=k_e))
    s = np.log(z[np.abs(z) > 0.5].astype(complex)) / h
    expected = np.roots([1.0, kd, k_e * kp, k_e * ki])
    for root in expected:
        assert np.min(np.abs(s - root)) < 0.01 * abs(root)


def test_routh_hurwitz_of_eq_23():
    """The issue's example: K_fd K_fp > K_fi whatever the stiffness; Case I's approach gains
    (15, 0.1, 2.0) give 1.5 < 2, its contact gains (40) give 4.0 > 2; contact damping only
    helps. The condition agrees with the roots."""
    for k_e in (1e3, 5e3, 1e6):
        approach, contact_ = force_cubic(0.1, 2.0, 15.0, k_e), force_cubic(0.1, 2.0, 40.0, k_e)
        assert not approach.hurwitz and contact_.hurwitz
        assert approach.lhs / k_e == pytest.approx(1.5) and contact_.lhs / k_e == pytest.approx(4.0)
        assert approach.modes.hurwitz is False and contact_.modes.hurwitz is True
    assert force_cubic(0.1, 2.0, 15.0, 5e3, damping=200.0).hurwitz  # c_e K_fp adds to K_fd
    assert force_cubic(0.1, 0.0, 15.0, 5e3).hurwitz  # no integral: s² + K_fd s + k_e K_fp


def test_second_order_modes():
    """ω_n and ζ of ë + kd ė + kp e, and of a matrix pair."""
    m = second_order(900.0, 60.0)
    assert m.hurwitz and m.omega_max == pytest.approx(30.0) and m.damping == pytest.approx(1.0)
    m = second_order(np.diag([4.0, 100.0]), np.diag([0.4, 2.0]))
    assert m.omega_min == pytest.approx(2.0) and m.omega_max == pytest.approx(10.0)
    assert m.damping == pytest.approx(0.1)


def test_damping_ratio_of_a_discrete_pole():
    """A pole e^{sh} with s = ω(−ζ ± i√(1 − ζ²)) has the damping ratio ζ, at any h."""
    for zeta in (0.05, 0.3, 0.9):
        s = 50.0 * complex(-zeta, math.sqrt(1 - zeta * zeta))
        assert damping_ratio(np.exp(s * H), H) == pytest.approx(zeta, rel=1e-9)
    sp = spectrum(np.array([[1.2]]))
    assert not sp.stable and sp.margin == pytest.approx(-0.2)
    assert not spectrum(np.full((2, 2), np.inf)).stable


def test_sphere_on_a_slab():
    """The rigid sphere in a slab's linear pressure field E d/H carries (E/H) V(δ), and its
    stiffness is (E/H) times its cross-section at the surface; for small δ, 2 √(π E R F / H)."""
    E, H_slab, R = 5e5, 0.01, 0.01
    d = contact.sphere_depth(5.0, E, H_slab, R)
    assert (E / H_slab) * math.pi * d * d * (R - d / 3) == pytest.approx(5.0, rel=1e-9)
    k = contact.sphere_stiffness(5.0, E, H_slab, R)
    eps = 1e-7
    carried = lambda x: (E / H_slab) * math.pi * x * x * (R - x / 3)  # noqa: E731
    assert k == pytest.approx((carried(d + eps) - carried(d - eps)) / (2 * eps), rel=1e-5)
    small = contact.sphere_stiffness(0.01, E, H_slab, R)
    assert small == pytest.approx(2 * math.sqrt(math.pi * E * R * 0.01 / H_slab), rel=5e-3)
