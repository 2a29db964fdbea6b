"""Harmonic-drive compliance (docs/model.md section 2, paper eqs. (8)-(13)).

The link-side torsion produced by a transmitted torque ``tau``::

    phi(tau)   = phi_f(tau) + phi_w(tau / gamma) / gamma
    phi_f(tau) = atan(c_f tau) / (c_f k_f0)                                  |tau| <= tau_L
               = sgn(tau) [atan(3) / (c_f k_f0) + (|tau| - tau_L) / (10 k_f0)]   beyond
    phi_w(tw)  = sgn(tw) (1 - exp(-c_w |tw|)) / (c_w k_w0),        tau_L = 3 / c_f

``phi`` is odd, strictly increasing, C1 and onto, so ``phi_inv`` is defined on the whole line.
The scalar kernels are compiled with numba (they run inside the plant's right-hand side); the
``*_np`` wrappers take arrays.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrm_cosim.plant._jit import FAST, HOT

_ATAN3 = math.atan(3.0)


@nb.njit(**HOT)
def phi_f(tau: float, k_f0: float, c_f: float) -> float:
    """Flexspline torsion (link side) for a flexspline torque, docs/model.md section 2."""
    a = abs(tau)
    tau_l = 3.0 / c_f
    if a <= tau_l:
        return math.atan(c_f * tau) / (c_f * k_f0)
    v = _ATAN3 / (c_f * k_f0) + (a - tau_l) / (10.0 * k_f0)
    return v if tau > 0 else -v


@nb.njit(**HOT)
def dphi_f(tau: float, k_f0: float, c_f: float) -> float:
    a = abs(tau)
    if a <= 3.0 / c_f:
        return 1.0 / (k_f0 * (1.0 + (c_f * tau) ** 2))
    return 1.0 / (10.0 * k_f0)


@nb.njit(**HOT)
def phi_w(tw: float, k_w0: float, c_w: float) -> float:
    """Wave-generator torsion (motor side) for a wave-generator torque, docs/model.md section 2."""
    v = -math.expm1(-c_w * abs(tw)) / (c_w * k_w0)
    return v if tw >= 0 else -v


@nb.njit(**HOT)
def phi(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float) -> float:
    """Total link-side torsion ``phi_f(tau) + phi_w(tau/gamma)/gamma``."""
    return phi_f(tau, k_f0, c_f) + phi_w(tau / gamma, k_w0, c_w) / gamma


@nb.njit(**HOT)
def dphi(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float) -> float:
    """Compliance ``d phi / d tau`` (rad/Nm, link side)."""
    return dphi_f(tau, k_f0, c_f) + math.exp(-c_w * abs(tau / gamma)) / (k_w0 * gamma * gamma)


@nb.njit(**HOT)
def phi_eff(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
            scale: float, c3: float) -> float:
    """``phi`` with the ``stiffness`` effect: ``phi(tau) / scale + c3 tau^3``."""
    return phi(tau, gamma, k_f0, c_f, k_w0, c_w) / scale + c3 * tau * tau * tau


@nb.njit(**HOT)
def dphi_eff(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
             scale: float, c3: float) -> float:
    return dphi(tau, gamma, k_f0, c_f, k_w0, c_w) / scale + 3.0 * c3 * tau * tau


@nb.njit(**HOT, inline="always")
def _consts(gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float, scale: float,
            c3: float) -> tuple[float, float, float, float, float, float, float, float, float]:
    """``(c_f, tau_L, 1/(c_f k_f0 s), 1/(k_f0 s), c_w/gamma, 1/(c_w k_w0 gamma s),
    1/(k_w0 gamma^2 s), c3, tau_L/(10 k_f0 s) - atan(3)/(c_f k_f0 s))`` with ``s = scale``.

    Computed once per inversion so that the Newton loop multiplies instead of divides: the
    divisions were on its critical path (each ~13 cycles of latency).
    """
    inv_s = 1.0 / scale
    a_f = inv_s / (c_f * k_f0)
    b_f = inv_s / k_f0
    tau_l = 3.0 / c_f
    return (c_f, tau_l, a_f, b_f, c_w / gamma, inv_s / (c_w * k_w0 * gamma),
            inv_s / (k_w0 * gamma * gamma), c3, _ATAN3 * a_f - 0.1 * b_f * tau_l)


@nb.njit(**HOT, inline="always")
def _phi_d2(tau: float, k: tuple) -> tuple[float, float, float]:
    """``phi_eff``, ``phi_eff'`` and ``phi_eff''`` at ``tau >= 0`` for the constants ``k`` of
    :func:`_consts` (one ``atan`` and one ``expm1``; the Newton loop of :func:`phi_inv_d`
    spends most of the plant's right-hand side here)."""
    c_f, tau_l, a_f, b_f, cw_g, a_w, b_w, c3, off = k
    if tau <= tau_l:
        ctau = c_f * tau
        r = 1.0 / (1.0 + ctau * ctau)
        pf = math.atan(ctau) * a_f
        dpf = b_f * r
        d2pf = -2.0 * c_f * ctau * dpf * r
    else:
        pf = off + 0.1 * b_f * tau
        dpf = 0.1 * b_f
        d2pf = 0.0
    em1 = math.expm1(-cw_g * tau)
    ew = (1.0 + em1) * b_w
    t2 = tau * tau
    return (pf - em1 * a_w + c3 * t2 * tau, dpf + ew + 3.0 * c3 * t2,
            d2pf - cw_g * ew + 6.0 * c3 * tau)


@nb.njit(**HOT)
def _phi_f_inv(y: float, k_f0: float, c_f: float) -> float:
    """Exact inverse of :func:`phi_f` for ``y >= 0``."""
    a = _ATAN3 / (c_f * k_f0)
    if y <= a:
        return math.tan(c_f * k_f0 * y) / c_f
    return 3.0 / c_f + 10.0 * k_f0 * (y - a)


@nb.njit(**HOT)
def compliance_consts(gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
                      scale: float, c3: float) -> tuple[float, float, float, float, float,
                                                        float, float, float, float]:
    """The constants of :func:`phi_inv_k` for one module (see :func:`_consts`): a plant that
    inverts the same module's compliance many times computes them once (``chain.pack``)."""
    return _consts(gamma, k_f0, c_f, k_w0, c_w, scale, c3)


@nb.njit(**HOT)
def phi_inv_d(dtheta: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
              scale: float = 1.0, c3: float = 0.0, guess: float = 0.0
              ) -> tuple[float, float, float]:
    """Transmitted torque for a link-side torsion, solving ``phi_eff(tau) = dtheta``, and the
    compliance ``phi_eff'`` and its derivative ``phi_eff''`` at the last iterate (rad/Nm,
    rad/Nm^2; the plant extrapolates its next start with them, see ``dynamics.rhs``).

    Safeguarded Newton on ``|dtheta|`` (``phi`` is odd) inside a bracket that always holds the
    root (``phi_eff(tau) >= (tau - tau_L) / (10 k_f0 scale)`` gives its upper end); a step that
    leaves the bracket is replaced by bisection. The start is one fixed-point pass through the
    exact flexspline inverse, which leaves 1-3 Newton steps, unless ``guess`` (a nearby
    solution, same sign as ``dtheta``; 0 for none) is given: the plant passes a second-order
    extrapolation from its previous evaluation, which mostly leaves one step. Newton converges
    quadratically: after a step ``s`` the error is about ``phi'' s^2 / (2 phi')``, and the step
    whose predicted error is below 1e-13 relative is the last one (docs/model.md asks 1e-12;
    ``tests/test_compliance.py`` checks the round trip). :func:`phi_inv_k` with the constants
    of :func:`compliance_consts`.
    """
    return phi_inv_k(dtheta, gamma, k_f0, c_f, k_w0, c_w, scale, guess,
                     _consts(gamma, k_f0, c_f, k_w0, c_w, scale, c3))


@nb.njit(**HOT, inline="always")
def phi_inv_k(dtheta: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
              scale: float, guess: float, k: tuple) -> tuple[float, float, float]:
    """:func:`phi_inv_d` with its module's constants ``k`` (:func:`compliance_consts` of the
    same module) given: the N-joint chain keeps them in its parameter vector, so its
    right-hand side does not recompute them, seven divisions per joint, at every call."""
    y = abs(dtheta)
    if y == 0.0:
        _, d1, _ = _phi_d2(0.0, k)
        return 0.0, d1, 0.0
    lo = 0.0
    hi = k[1] + 10.0 * k_f0 * scale * y
    if guess * dtheta > 0.0:
        x = abs(guess)
    else:
        ys = y * scale
        x = _phi_f_inv(ys, k_f0, c_f)
        x = _phi_f_inv(max(ys - phi_w(x / gamma, k_w0, c_w) / gamma, 0.0), k_f0, c_f)
    if x > hi:
        x = hi
    df = 1.0
    d2 = 0.0
    for _ in range(200):
        f, df, d2 = _phi_d2(x, k)
        r = f - y
        if r == 0.0:
            break
        if r > 0.0:
            hi = x
        else:
            lo = x
        xn = x - r / df
        st = xn - x
        # Newton's next error is ~ phi''/(2 phi') st^2: stop when that is below 1e-13 relative
        if st * st * abs(d2) <= 2e-13 * df * abs(xn) and lo <= xn <= hi:
            x = xn
            break
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        x = xn
    if dtheta > 0:
        return x, df, d2
    return -x, df, -d2


@nb.njit(**HOT)
def phi_inv(dtheta: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
            scale: float = 1.0, c3: float = 0.0, guess: float = 0.0) -> float:
    """Transmitted torque for a link-side torsion: solve ``phi_eff(tau) = dtheta`` (see
    :func:`phi_inv_d`)."""
    return phi_inv_d(dtheta, gamma, k_f0, c_f, k_w0, c_w, scale, c3, guess)[0]


@nb.njit(cache=True, fastmath=FAST)
def spring_energy(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float,
                  c_w: float) -> float:
    """Elastic energy ``U = int_0^dtheta phi^-1 = tau phi(tau) - int_0^tau phi`` (closed form).

    Used to check energy conservation (docs/model.md section 4); reference compliance only.
    """
    a = abs(tau)
    tau_l = 3.0 / c_f
    ck = c_f * k_f0
    if a <= tau_l:
        int_f = (a * math.atan(c_f * a) - math.log1p((c_f * a) ** 2) / (2.0 * c_f)) / ck
    else:
        int_f = (tau_l * _ATAN3 - math.log1p(9.0) / (2.0 * c_f)) / ck
        int_f += _ATAN3 / ck * (a - tau_l) + (a - tau_l) ** 2 / (20.0 * k_f0)
    u = a / gamma
    int_w = (u + math.expm1(-c_w * u) / c_w) / (c_w * k_w0)
    return a * phi(a, gamma, k_f0, c_f, k_w0, c_w) - int_f - int_w


def phi_np(tau: np.ndarray | float, gamma: float, k_f0: float, c_f: float, k_w0: float,
           c_w: float) -> np.ndarray:
    """Vectorized :func:`phi`."""
    t = np.atleast_1d(np.asarray(tau, dtype=float))
    return np.array([phi(v, gamma, k_f0, c_f, k_w0, c_w) for v in t.ravel()]).reshape(t.shape)


@nb.njit(cache=True, fastmath=FAST)
def _phi_inv_arr(d: np.ndarray, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float,
                 scale: float, c3: float) -> np.ndarray:
    out = np.empty_like(d)
    for i in range(d.size):
        out[i] = phi_inv(d[i], gamma, k_f0, c_f, k_w0, c_w, scale, c3)
    return out


def phi_inv_np(dtheta: np.ndarray | float, gamma: float, k_f0: float, c_f: float, k_w0: float,
               c_w: float, scale: float = 1.0, c3: float = 0.0) -> np.ndarray:
    """Vectorized :func:`phi_inv`."""
    d = np.atleast_1d(np.asarray(dtheta, dtype=float))
    return _phi_inv_arr(d.ravel().copy(), gamma, k_f0, c_f, k_w0, c_w, scale, c3).reshape(d.shape)
