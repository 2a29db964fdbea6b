"""Compliance map phi (docs/model.md section 2) and its inverse."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from mrm_cosim.params import ArmParams
from mrm_cosim.plant.compliance import dphi, phi, phi_inv, phi_inv_np, spring_energy

A = ArmParams()
ARGS = (A.gamma, A.k_f0, A.c_f, A.k_w0, A.c_w)


def test_round_trip_over_50_nm_beyond_tau_l():
    taus = np.concatenate([np.linspace(-50, 50, 2001), [1e-9, -1e-6, A.tau_L, -A.tau_L,
                                                         A.tau_L * (1 + 1e-9)]])
    for tau in taus:
        back = phi_inv(phi(tau, *ARGS), *ARGS)
        assert abs(back - tau) <= 1e-12 * max(abs(tau), 1e-3), tau


def test_inverse_round_trip_torsion_side():
    d = np.linspace(-0.03, 0.03, 601)
    back = np.array([phi(t, *ARGS) for t in phi_inv_np(d, *ARGS)])
    np.testing.assert_allclose(back, d, rtol=1e-12, atol=1e-18)


def test_phi_is_odd_increasing_c1():
    t = np.linspace(-50, 50, 10001)
    v = np.array([phi(x, *ARGS) for x in t])
    assert np.all(np.diff(v) > 0)
    vn = np.array([phi(-x, *ARGS) for x in t])
    np.testing.assert_array_equal(vn, -v)
    # continuous slope across tau_L
    lo, hi = dphi(A.tau_L * (1 - 1e-9), *ARGS), dphi(A.tau_L * (1 + 1e-9), *ARGS)
    assert abs(lo - hi) < 1e-7 * lo


def test_paper_flexspline_law_below_tau_l():
    # phi_f = atan(c_f tau)/(c_f k_f0): stiffness k_f0 (1 + (c_f tau)^2), eq. (8)-(12)
    for tau in (0.5, 3.0, 11.0):
        k_link = 1.0 / dphi(tau, *ARGS)
        kf = A.k_f0 * (1 + (A.c_f * tau) ** 2)
        kw = A.k_w0 * A.gamma**2 * math.exp(A.c_w * tau / A.gamma)
        assert k_link == pytest.approx(1.0 / (1.0 / kf + 1.0 / kw), rel=1e-12)


def test_spring_energy_is_integral_of_inverse():
    for tau in (-30.0, -2.0, 0.3, 5.0, 20.0):
        d = phi(tau, *ARGS)
        u_num, _ = quad(lambda s: phi_inv(s, *ARGS), 0.0, d, epsabs=1e-14, epsrel=1e-12)
        assert spring_energy(tau, *ARGS) == pytest.approx(u_num, rel=1e-9)


def test_stiffness_effect_scales_inverse():
    d = 1e-3
    tau = phi_inv(d, *ARGS, 1.2, 1e-6)
    assert phi(tau, *ARGS) / 1.2 + 1e-6 * tau**3 == pytest.approx(d, rel=1e-12)
