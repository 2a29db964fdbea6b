"""Equations of motion of the 2-DOF arm (docs/model.md section 4) and their integration.

State ``x`` (10 floats): ``q1, q2, theta1, theta2, q1_dot, q2_dot, theta1_dot, theta2_dot,
z1, z2`` (``z_i``: the Dahl state of the ``hysteresis`` effect, 0 when it is off).
``p`` is the packed parameter vector of :func:`mrm_cosim.params.pack`.

The system ``A(q) x_ddot = F`` of docs/model.md is solved in closed form: the motor-1 row gives
``theta1_ddot = F3 / I_m1``; subtracting the rotor-2 row from the first link row leaves the link
block ``M(q) q_ddot = (F1 - F4, F2)``; then ``theta2_ddot = F4 / I_m2 - q1_ddot``.

Integration: classical RK4 with the motor torque held over the sample period ``h_s``, with a
number of equal sub-steps per sample chosen at its start from the motor speeds and the joints'
stiffness (:func:`step_ws`; defaults :data:`N_SUB`, :data:`N_COARSE`, :data:`OMEGA_DT`, from the
convergence study in ``benchmarks/convergence.py``, docs/integrator.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrm_cosim.plant import _index as K
from mrm_cosim.plant._jit import FAST, HOT
from mrm_cosim.plant.compliance import phi_inv_d
from mrm_cosim.plant.effects import (
    cogging_torque,
    dahl_rate,
    dahl_substeps,
    dead_zone,
    friction_peak,
    friction_total,
)

N_STATE = 10
#: floats of the compliance warm start carried between right-hand-side calls (see :func:`rhs`)
N_HINT = 8
#: RK4 sub-steps per sample period (0.1 ms at h_s = 1 ms), from the convergence study.
N_SUB = 10
#: sub-steps per sample when both motors are clear of zero speed (see :func:`step_ws`).
N_COARSE = 3
#: largest ``omega dt`` of a sub-step for the fastest torsional mode (see :func:`stiff_substeps`):
#: 0.15 gives 3 sub-steps at zero torque and up to 12 on the hardened flexspline
OMEGA_DT = 0.15
#: largest ``lambda dt`` for the friction pole at zero speed in a sample where a motor reverses,
#: and where it only sticks (see :func:`friction_substeps`): the reference's 7500 1/s gives 10 and 5
LAMBDA_DT_CROSS = 0.75
LAMBDA_DT_STICK = 1.5
#: largest change of a reversing motor's speed over one sub-step, in units of its
#: ``eps_w gamma`` (see :func:`crossing_substeps`): the ``tanh`` of its friction turns over
#: about 2 ``eps_w``, so a fast crossing is resolved in time, not only its pole
CROSS_EPS = 3.0
#: the most sub-steps the crossing floor asks for: a motor slammed through zero every sample
#: (bang-bang commands, a diverging loop) would otherwise take up to the 10000 cap, 420 times
#: the smooth run's cost on the reference arm at +-12 Nm (hostile pass, session 8); the
#: bench arm's window needs 55 at most
CROSS_MAX = 256


@nb.njit(**HOT)
def kinematic_error(theta: float, p: np.ndarray, j: int) -> tuple[float, float]:
    """Transmission error ``e_ke(theta)`` (rad, link side) and ``d e_ke / d theta``.

    docs/model.md section 2: ``A_ke sin(2 theta + phi_ke)``, plus the ``kinematic_error`` effect.
    """
    a = p[K.P_A_ke]
    arg = 2.0 * theta + p[K.P_phi_ke]
    e = a * math.sin(arg)
    de = 2.0 * a * math.cos(arg)
    a2 = p[K.P_ke_A_1 + j]
    if a2 != 0.0:
        n = p[K.P_ke_n_1 + j]
        arg2 = n * theta + p[K.P_ke_phi_1 + j]
        e += a2 * math.sin(arg2)
        de += a2 * n * math.cos(arg2)
    return e, de


@nb.njit(**HOT)
def transmission(x: np.ndarray, p: np.ndarray, j: int, guess: float = 0.0
                 ) -> tuple[float, float, float, float]:
    """Flexspline torque ``tau_f,j`` (Nm), torsion ``dtheta_j``, ``e_ke'(theta_j)`` and the
    elastic torque (the warm start for the next call, see :func:`phi_inv_d`).

    ``dtheta = theta / gamma + e_ke(theta) - q`` (docs/model.md section 2) and
    ``tau_f = phi^-1(dtheta)`` with the backlash, stiffness and hysteresis effects.
    """
    gamma = p[K.P_gamma]
    th = x[2 + j]
    e, de = kinematic_error(th, p, j)
    d = th / gamma + e - x[j]
    dz, slope = dead_zone(d, p[K.P_backlash_1 + j], p[K.P_backlash_eps_1 + j])
    tau = phi_inv_d(dz, gamma, p[K.P_k_f0], p[K.P_c_f], p[K.P_k_w0], p[K.P_c_w],
                    p[K.P_stiff_scale_1 + j], p[K.P_stiff_c3_1 + j], guess)[0]
    return tau * slope + x[8 + j], d, de, tau


@nb.njit(**HOT)
def transmission_warm(x: np.ndarray, p: np.ndarray, j: int, hint: np.ndarray
                      ) -> tuple[float, float, float]:
    """:func:`transmission` started from ``hint`` (see :func:`rhs`), which it updates;
    returns ``tau_f``, ``dtheta`` and ``e_ke'``."""
    gamma = p[K.P_gamma]
    th = x[2 + j]
    e, de = kinematic_error(th, p, j)
    d = th / gamma + e - x[j]
    dz, slope = dead_zone(d, p[K.P_backlash_1 + j], p[K.P_backlash_eps_1 + j])
    guess = hint[j]
    full = hint.size >= N_HINT
    if full and hint[4 + j] > 0.0:
        # second-order inverse Taylor step from the last solution: tau(dz) about (dz0, tau0),
        # tau' = 1/phi', tau'' = -phi''/phi'^3 (1.6 -> 1.1 Newton evaluations per call)
        u = (dz - hint[2 + j]) / hint[4 + j]
        guess += u - 0.5 * hint[6 + j] * u * u / hint[4 + j]
    tau, dphi, d2phi = phi_inv_d(dz, gamma, p[K.P_k_f0], p[K.P_c_f], p[K.P_k_w0], p[K.P_c_w],
                                 p[K.P_stiff_scale_1 + j], p[K.P_stiff_c3_1 + j], guess)
    hint[j] = tau
    if full:
        hint[2 + j] = dz
        hint[4 + j] = dphi
        hint[6 + j] = d2phi
    return tau * slope + x[8 + j], d, de


@nb.njit(**HOT)
def link_terms(q2: float, qd1: float, qd2: float, q1: float, p: np.ndarray):
    """``M11, M12, M22, c1, c2, g1, g2`` of docs/model.md section 4."""
    m1, l1, lc1 = p[K.P_m1], p[K.P_l1], p[K.P_lc1]
    m2, l2, lc2 = p[K.P_m2], p[K.P_l2], p[K.P_lc2]
    i1 = p[K.P_I1] * p[K.P_link_inertia_scale_1]
    i2 = p[K.P_I2] * p[K.P_link_inertia_scale_2]
    ma2, mp, g = p[K.P_m_a2], p[K.P_m_p], p[K.P_g]
    s2 = m2 * lc2 + mp * l2
    j2 = i2 + m2 * lc2 * lc2 + mp * l2 * l2
    mu1 = m1 * lc1 + (ma2 + m2 + mp) * l1
    c = math.cos(q2)
    s = math.sin(q2)
    # sin(q1 + q2) from the sines and cosines of q1 and q2 (LLVM fuses each pair into one
    # sincos): one libm call fewer per right-hand side
    s1 = math.sin(q1)
    c1q = math.cos(q1)
    s12 = s1 * c + c1q * s
    m11 = i1 + m1 * lc1 * lc1 + (ma2 + m2 + mp) * l1 * l1 + j2 + 2.0 * l1 * s2 * c
    m12 = j2 + l1 * s2 * c
    m22 = j2
    c1 = -l1 * s2 * s * (2.0 * qd1 * qd2 + qd2 * qd2)
    c2 = l1 * s2 * s * qd1 * qd1
    g1 = g * (mu1 * s1 + s2 * s12)
    g2 = g * s2 * s12
    return m11, m12, m22, c1, c2, g1, g2


@nb.njit(**HOT)
def rhs(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, dx: np.ndarray,
        hint: np.ndarray) -> None:
    """Write ``dx/dt`` into ``dx`` for the motor torques ``tau_m`` (Nm, motor shaft, after
    saturation and torque-constant scaling). docs/model.md section 4.

    ``hint`` carries the compliance inversion's warm start between calls and is updated in
    place: the elastic torques of the previous call (2 floats) or, with :data:`N_HINT` floats,
    also their torsions and the compliance and its derivative there, from which the start is
    extrapolated to second order (one Newton step fewer). It only changes the result at 1e-14.
    """
    gamma = p[K.P_gamma]
    tf1 = tf2 = fm1 = fm2 = 0.0
    for j in range(2):
        tau_f, _, de = transmission_warm(x, p, j, hint)
        thd = x[6 + j]
        w = thd / gamma
        # joint j's effect fields start at P_EFFECTS + j, one stem every EFFECT_STRIDE
        e = K.P_EFFECTS + j
        fr = friction_total(w, x[j], t, p, K.P_gamma, e, K.EFFECT_STRIDE)
        cog = cogging_torque(x[2 + j], p, e, K.EFFECT_STRIDE)
        fm = tau_m[j] + cog - fr - tau_f * (1.0 / gamma + de)
        if j == 0:
            tf1, fm1 = tau_f, fm
        else:
            tf2, fm2 = tau_f, fm
        # hysteresis state: driven by the torsion rate v = theta_dot (1/gamma + e') - q_dot
        v = thd * (1.0 / gamma + de) - x[4 + j]
        dx[8 + j] = dahl_rate(x[8 + j], v, p[K.P_hyst_tau_1 + j], p[K.P_hyst_k_1 + j])
    m11, m12, m22, c1, c2, g1, g2 = link_terms(x[1], x[4], x[5], x[0], p)
    im1 = p[K.P_I_m] * p[K.P_motor_inertia_scale_1]
    im2 = p[K.P_I_m] * p[K.P_motor_inertia_scale_2]
    b1 = tf1 - c1 - g1 - fm2
    b2 = tf2 - c2 - g2
    det = m11 * m22 - m12 * m12
    q1dd = (m22 * b1 - m12 * b2) / det
    q2dd = (m11 * b2 - m12 * b1) / det
    dx[0] = x[4]
    dx[1] = x[5]
    dx[2] = x[6]
    dx[3] = x[7]
    dx[4] = q1dd
    dx[5] = q2dd
    dx[6] = fm1 / im1
    dx[7] = fm2 / im2 - q1dd


#: rows of the integration work space (:func:`work_space`): k1, k2, k3, k4, stage state, and the
#: state and warm start at the sample's start (:func:`step_ws` may redo a sample from them)
N_WORK = 7


def work_space() -> np.ndarray:
    """The scratch array that :func:`step_ws` needs (``N_WORK x N_STATE`` floats)."""
    return np.empty((N_WORK, N_STATE))


@nb.njit(**HOT)
def _rk4_loop(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float, n_sub: int,
              hint: np.ndarray, ws: np.ndarray) -> None:
    """``n_sub`` RK4 sub-steps over ``h``; ``ws[0]`` holds ``f(t, x)`` on entry (reused)."""
    dt = h / n_sub
    k1 = ws[0]
    k2 = ws[1]
    k3 = ws[2]
    k4 = ws[3]
    xt = ws[4]
    for s in range(n_sub):
        ts = t + s * dt
        if s > 0:
            rhs(ts, x, tau_m, p, k1, hint)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        rhs(ts + 0.5 * dt, xt, tau_m, p, k2, hint)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        rhs(ts + 0.5 * dt, xt, tau_m, p, k3, hint)
        for i in range(N_STATE):
            xt[i] = x[i] + dt * k3[i]
        rhs(ts + dt, xt, tau_m, p, k4, hint)
        for i in range(N_STATE):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@nb.njit(cache=True, fastmath=FAST)
def rk4_step(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float,
             n_sub: int, hint: np.ndarray) -> None:
    """Advance ``x`` in place by ``h`` with ``n_sub`` RK4 sub-steps, ``tau_m`` held."""
    ws = np.empty((N_WORK, N_STATE))
    rhs(t, x, tau_m, p, ws[0], hint)
    _rk4_loop(t, x, tau_m, p, h, n_sub, hint, ws)


@nb.njit(**HOT)
def step_ws(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float,
            n_sub: int, n_coarse: int, hint: np.ndarray, ws: np.ndarray) -> int:
    """Advance one sample period; returns the number of RK4 sub-steps taken. ``ws`` is the
    work space of :func:`work_space` (:func:`sample_step` allocates one).

    The sub-step count follows the two things that limit RK4 here (docs/integrator.md,
    ``benchmarks/convergence.py``):

    * friction near zero motor speed: ``tanh(w / eps_w)`` gives the motor a pole of
      ``(f_c + f_s) / (eps_w gamma I_m)``, 7500 1/s here. A sample in which a motor's speed,
      extrapolated over 1.5 ``h`` from the sample's start, changes sign takes ``n_sub``; one
      in which it only comes within ``10 eps_w`` of zero takes ``n_sub // 2`` (sticking: the
      fast mode is barely excited); the others take ``n_coarse``. Friction effects that make
      the pole faster raise the first two (:func:`friction_substeps`);
    * the torsional modes, which harden up to 10x beyond ``tau_L``: at least
      :func:`stiff_substeps`, so that ``omega dt <= OMEGA_DT``. Without this floor an
      open-loop swing with 14 Nm torque peaks had 5.6e-3 Nm tau_f errors in 50 ms.

    ``n_coarse = 0`` takes ``n_sub`` everywhere (still raised by the floor).
    """
    k1 = ws[0]
    rhs(t, x, tau_m, p, k1, hint)
    n = n_sub
    if 0 < n_coarse < n_sub:
        gamma = p[K.P_gamma]
        margin = 10.0 * p[K.P_eps_w]
        smooth = True
        cross = False
        for j in range(2):
            w0 = x[6 + j]
            w1 = w0 + 1.5 * k1[6 + j] * h
            if w0 * w1 <= 0.0:
                cross = True
            elif min(abs(w0), abs(w1)) <= margin * gamma:
                smooth = False
        if cross:
            n = max(n_sub, friction_substeps(p, h, LAMBDA_DT_CROSS))
        elif not smooth:
            n = max(n_coarse, n_sub // 2, friction_substeps(p, h, LAMBDA_DT_STICK))
        else:
            n = n_coarse
    if hint.size >= N_HINT:
        m = stiff_substeps(p, hint, h)
        if m > n:
            n = m
    for j in range(2):
        if p[K.P_hyst_tau_1 + j] > 0.0:
            # the Dahl state's pole (hysteresis effect): v = theta_dot (1/gamma + e') - q_dot
            r = 1.0 / p[K.P_gamma] + kinematic_error(x[2 + j], p, j)[1]
            m = dahl_substeps(x[6 + j] * r - x[4 + j], k1[6 + j] * r - k1[4 + j],
                              p[K.P_hyst_tau_1 + j], p[K.P_hyst_k_1 + j], h)
            if m > n:
                n = m
    if not (0 < n_coarse < n_sub and hint.size >= N_HINT):
        _rk4_loop(t, x, tau_m, p, h, n, hint, ws)
        return n
    # the reversal test extrapolates from the sample's start; a motor can still reverse
    # within the sample unflagged (a fast torsional mode turns its rate): checked after the
    # fact and the sample redone with the crossing count (docs/integrator.md, "Reversals
    # found after the fact"; as chain.step_ws)
    x0 = ws[5]
    h0 = ws[6]
    for i in range(N_STATE):
        x0[i] = x[i]
    for i in range(N_HINT):
        h0[i] = hint[i]
    _rk4_loop(t, x, tau_m, p, h, n, hint, ws)
    need = n
    for j in range(2):
        if x0[6 + j] * x[6 + j] <= 0.0:
            need = max(need, n_sub, friction_substeps(p, h, LAMBDA_DT_CROSS),
                       crossing_substeps(x[6 + j] - x0[6 + j], p[K.P_eps_w] * p[K.P_gamma]))
    if need == n:
        return n
    for i in range(N_STATE):
        x[i] = x0[i]
    for i in range(N_HINT):
        hint[i] = h0[i]
    rhs(t, x, tau_m, p, k1, hint)
    _rk4_loop(t, x, tau_m, p, h, need, hint, ws)
    return need


@nb.njit(**HOT)
def crossing_substeps(dw: float, eps: float) -> int:
    """Sub-steps for a sample in which a motor reverses with the speed change ``dw`` (rad/s,
    motor side, over the sample), ``eps = eps_w gamma`` its ``tanh`` width in the same units:
    at most :data:`CROSS_EPS` widths per sub-step, and at most :data:`CROSS_MAX` sub-steps:
    beyond it (a motor slammed through zero by commands far above its torque) the crossing is
    resolved less finely (reference arm, commands +-12 Nm switched every sample: 1.65e-3 rad
    off a 1280-sub-step run, against 2.1e-6 uncapped at 20 times the cost; +-0.12 Nm, its
    real limit, is not affected: 1.95e-5 rad).

    The friction floor (:func:`friction_substeps`) resolves the pole of a motor at zero speed;
    a motor driven fast through zero by its spring crosses the ``tanh`` in a fraction of a
    sub-step, and RK4 steps over the friction's sign change as over a jump. On the 6-joint
    bench arm's window of ``tests/data/bench6_window.json`` (t0 = 0.517 s) joint 1 reversed
    by 64 widths in a sample of 10 sub-steps: that sample alone at 20 took the window's
    ``tau_f`` error against the independent plant from 3.43e-3 to 6.7e-4 Nm; the wrist's
    reversals (up to 163 widths at its friction floor of 41) held most of the rest of its
    2.47e-6 rad. With this floor: 1.40e-6 rad, 2.9e-4 Nm (docs/integrator.md, "Fast
    reversals"). Taken after the fact (``step_ws``), from the sample's own speed change.
    """
    m = abs(dw) / (CROSS_EPS * eps)
    if not m < CROSS_MAX:
        return CROSS_MAX
    return int(math.ceil(m))


@nb.njit(**HOT)
def friction_substeps(p: np.ndarray, h: float, lambda_dt: float) -> int:
    """Sub-steps that keep ``lambda dt <= lambda_dt`` for the friction pole at zero speed.

    ``lambda = level / (eps_w gamma I_m) + b / (gamma^2 I_m)`` is the slope of the friction at
    ``w = 0`` over the motor inertia, with the largest level the friction effects can give
    (:func:`~mrm_cosim.plant.effects.friction_peak`: Coulomb + Stribeck + each friction
    effect's peak, times the drift's largest factor). It is 7500 1/s for the reference, where
    the defaults give exactly ``N_SUB`` and ``N_SUB // 2``; friction effects raise it
    (``fc_delta = 0.01 Nm`` made the 50 ms windows' errors 1e-5 rad and 7e-3 Nm at the default
    sub-steps).
    """
    gamma = p[K.P_gamma]
    lam = 0.0
    for j in range(2):
        level, visc = friction_peak(p, K.P_gamma, K.P_EFFECTS + j, K.EFFECT_STRIDE)
        im = p[K.P_I_m] * p[K.P_motor_inertia_scale_1 + j]
        lam = max(lam, (abs(level) / p[K.P_eps_w] + visc) / (gamma * im))
    m = h * lam / lambda_dt - 1e-3  # the reference (viscous part 1e-5 of it) gives 10, not 11
    if not m < 10000.0:
        return 10000
    return int(math.ceil(m))


@nb.njit(**HOT)
def stiff_substeps(p: np.ndarray, hint: np.ndarray, h: float) -> int:
    """Sub-steps that keep ``omega dt <= OMEGA_DT`` for the fastest torsional mode.

    Each joint is a two-mass spring: ``omega^2 = k (1 / (I_m gamma^2) + 1 / M_jj)`` with the
    link-side stiffness ``k = 1 / phi_eff'`` at the present torque (``hint``), which hardens
    10x beyond ``tau_L`` (docs/model.md section 2), plus ``hyst_k`` when the ``hysteresis`` effect
    is on, and ``M_jj`` the smallest diagonal link inertia.
    """
    gamma = p[K.P_gamma]
    m1, l1, lc1 = p[K.P_m1], p[K.P_l1], p[K.P_lc1]
    m2, l2, lc2 = p[K.P_m2], p[K.P_l2], p[K.P_lc2]
    mp = p[K.P_m_p]
    i1 = p[K.P_I1] * p[K.P_link_inertia_scale_1]
    i2 = p[K.P_I2] * p[K.P_link_inertia_scale_2]
    s2 = m2 * lc2 + mp * l2
    j2 = i2 + m2 * lc2 * lc2 + mp * l2 * l2
    m11 = i1 + m1 * lc1 * lc1 + (p[K.P_m_a2] + m2 + mp) * l1 * l1 + j2 - 2.0 * l1 * abs(s2)
    w2 = 0.0
    for j in range(2):
        c = hint[4 + j]
        if c <= 0.0:
            continue
        im = p[K.P_I_m] * p[K.P_motor_inertia_scale_1 + j]
        mjj = m11 if j == 0 else j2
        k = 1.0 / c
        if p[K.P_hyst_tau_1 + j] > 0.0:
            k += abs(p[K.P_hyst_k_1 + j])  # a Dahl branch's initial slope adds in parallel
        w2 = max(w2, (1.0 / (im * gamma * gamma) + 1.0 / mjj) * k)
    m = math.ceil(h * math.sqrt(w2) / OMEGA_DT)
    if not m < 10000.0:  # also NaN: a state gone bad, caught by is_sane after the step
        return 10000
    return int(m)


@nb.njit(cache=True, fastmath=FAST)
def sample_step(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float,
                n_sub: int, n_coarse: int, hint: np.ndarray) -> int:
    """:func:`step_ws` with a work space of its own (for callers outside the hot loop)."""
    return step_ws(t, x, tau_m, p, h, n_sub, n_coarse, hint, np.empty((N_WORK, N_STATE)))


@nb.njit(cache=True, fastmath=FAST)
def motor_torque(tau_cmd: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``tau_m = kt_scale * clip(tau_cmd, -tau_max, tau_max)`` (docs/model.md section 5)."""
    tmax = p[K.P_tau_max]
    out = np.empty(2)
    for j in range(2):
        c = min(max(tau_cmd[j], -tmax), tmax)
        out[j] = c * p[K.P_kt_scale_1 + j]
    return out


@nb.njit(**HOT)
def is_sane(x: np.ndarray) -> bool:
    """False when the state is not finite or has run away (a diverged step)."""
    for i in range(N_STATE):
        if not math.isfinite(x[i]) or abs(x[i]) > 1e8:
            return False
    return True


@nb.njit(cache=True, fastmath=FAST)
def simulate(x0: np.ndarray, t0: float, tau_cmd: np.ndarray, p: np.ndarray,
             n_sub: int, n_coarse: int = N_COARSE) -> tuple[np.ndarray, np.ndarray, int]:
    """Open-loop run: row k of ``tau_cmd`` (N x 2) held over sample k.

    Returns ``states`` (N+1 x 10, row k at ``t0 + k h_s``), ``tau_f`` (N+1 x 2) and the number of
    completed samples (``N`` unless the state ran away).
    """
    n = tau_cmd.shape[0]
    h = p[K.P_h_s]
    xs = np.empty((n + 1, N_STATE))
    tf = np.empty((n + 1, 2))
    x = x0.copy()
    hint = np.zeros(N_HINT)
    ws = np.empty((N_WORK, N_STATE))
    xs[0] = x
    for j in range(2):
        tf[0, j] = transmission(x, p, j)[0]
    for k in range(n):
        tm = motor_torque(tau_cmd[k], p)
        step_ws(t0 + k * h, x, tm, p, h, n_sub, n_coarse, hint, ws)
        if not is_sane(x):
            return xs, tf, k
        xs[k + 1] = x
        for j in range(2):
            tf[k + 1, j] = transmission(x, p, j, hint[j])[0]  # warm: as advance()
    return xs, tf, n


@nb.njit(cache=True, fastmath=FAST)
def advance(t: float, x: np.ndarray, tau_cmd1: float, tau_cmd2: float, p: np.ndarray,
            n_samples: int, n_sub: int, n_coarse: int, hint: np.ndarray,
            tau_f: np.ndarray) -> bool:
    """Advance ``x`` in place by ``n_samples`` sample periods with the command held; write the
    final flexspline torques into ``tau_f``. One compiled call per communication step (the FMU's
    hot path). Returns False, leaving ``x`` at the last sane sample, if the state runs away."""
    h = p[K.P_h_s]
    cmd = np.empty(2)
    cmd[0] = tau_cmd1
    cmd[1] = tau_cmd2
    tm = motor_torque(cmd, p)
    xt = x.copy()
    ws = np.empty((N_WORK, N_STATE))
    for k in range(n_samples):
        step_ws(t + k * h, xt, tm, p, h, n_sub, n_coarse, hint, ws)
        if not is_sane(xt):
            return False
        x[:] = xt
    for j in range(2):
        tau_f[j] = transmission(x, p, j, hint[j])[0]  # hint untouched: as simulate()
    return True
