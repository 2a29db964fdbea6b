"""The N-joint planar chain (N = 1..7): equations of motion and their integration.

The arm of an arm file (:class:`mrm_cosim.arm.Arm`, docs/arm_file.md) generalises the 2-DOF
arm of docs/model.md section 4; for the reference arm it is that plant (``tests/test_chain.py``
checks it against a stored run of ``mrm_cosim.plant.dynamics``).

Kinematics (the one place; spatial arms come next). Joint i drives link i, base first. The
absolute angle of link i is ``phi_i = q_1 + ... + q_i`` in a vertical plane, ``q = 0`` hanging
down, so its joint sits at ``sum_{k<i} l_k (sin phi_k, -cos phi_k)``. Link i has mass ``m_i``
at ``lc_i`` from its joint and inertia ``I_i`` about its centre; at its tip it carries the
point mass ``m_a,i`` of joint i+1's actuator, and the last link the payload ``m_p``. Rotor i
(inertia ``I_m,i``) turns on link i-1: its absolute rate is ``phi_dot_{i-1} + theta_dot_i``.

Lagrangian (exact, closed form). With ``J_a`` link a's second moment about its joint, ``s_a``
its first moment (masses at ``lc_a`` and at the tip), ``R_a`` the mass of everything beyond
it, the link kinetic energy in absolute rates is ``1/2 phi_dot' D phi_dot`` with
``D_ab = W_ab cos(phi_a - phi_b)``, ``W_aa = J_a + R_a l_a^2``, ``W_ab = l_a (s_b + R_b l_b)``
(a < b), and gravity ``V = -g sum_a G_a cos(phi_a)``, ``G_a = s_a + R_a l_a``. Lagrange's
equations in absolute angles are ``D phi_ddot + h = Q`` with
``h_a = sum_b W_ab sin(phi_a - phi_b) phi_dot_b^2 + g G_a sin(phi_a)``; with ``phi = L q``
(``L`` lower triangular of ones) ``M(q) = L' D L`` and the bias is ``L' h`` (suffix sums).
The rotors add ``I_m,i (phi_dot_{i-1} + theta_dot_i)^2 / 2``; as in docs/model.md section 4
their rows give ``theta_ddot_i = F_theta,i / I_m,i - sum_{k<i} q_ddot_k`` and leave, in the
link rows, ``M q_ddot = tau_f - L' h - sum_{i>j} F_theta,i`` (``F_theta,i`` the motor row's
right-hand side: motor torque, cogging, friction, reaction of the transmission). ``M`` is
solved by Cholesky (N <= 7). Each joint has its own module and effects (the scalar kernels of
``compliance.py`` and ``effects.py``).

State ``x`` (5 N floats): ``q (N), theta (N), q_dot (N), theta_dot (N), z (N)`` (for N = 2 the
layout of ``dynamics``). ``p`` is :func:`pack` of an arm. The integrator is ``dynamics``'s: RK4
with the torque held over ``h_s``, the sub-step count chosen per sample from the motor speeds
of every joint and floored per joint (docs/integrator.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrm_cosim.arm import EFFECT_STEMS, JOINT_FIELDS, LINK_FIELDS, Arm
from mrm_cosim.plant._jit import FAST, HOT
from mrm_cosim.plant.compliance import compliance_consts, phi_inv_d, phi_inv_k
from mrm_cosim.plant.dynamics import (
    LAMBDA_DT_CROSS,
    LAMBDA_DT_STICK,
    N_COARSE,
    OMEGA_DT,
    crossing_substeps,
)
from mrm_cosim.plant.effects import (
    cogging_torque,
    dahl_rate,
    dahl_substeps,
    dead_zone,
    friction_level_slope,
    friction_peak,
    friction_total,
)

# --- the packed parameter vector ---------------------------------------------------------
#: header: joint count, then the arm's own fields
P_N, P_G, P_H_S, P_M_P, P_SEED = 0, 1, 2, 3, 4
HEAD = 5
#: one block per joint: its module and effect fields, then its link's (arm.py's order)
CHAIN_FIELDS: tuple[str, ...] = JOINT_FIELDS + LINK_FIELDS
STRIDE = len(CHAIN_FIELDS)
_F = {name: i for i, name in enumerate(CHAIN_FIELDS)}
# offsets in a joint's block, read as compile-time constants by numba (derived from arm.py's
# field order, so they cannot go stale)
C_gamma, C_I_m, C_k_f0, C_c_f = _F["gamma"], _F["I_m"], _F["k_f0"], _F["c_f"]
C_k_w0, C_c_w, C_A_ke, C_phi_ke = _F["k_w0"], _F["c_w"], _F["A_ke"], _F["phi_ke"]
C_f_c, C_f_s, C_f_tau, C_b, C_eps_w = _F["f_c"], _F["f_s"], _F["f_tau"], _F["b"], _F["eps_w"]
C_K_t, C_tau_max, C_N_m, C_N_l = _F["K_t"], _F["tau_max"], _F["N_m"], _F["N_l"]
C_sigma_i, C_lsb_i = _F["sigma_i"], _F["lsb_i"]
#: the joint's effect fields (``plant/effects.py``'s stems, stride 1) start here
C_EFFECTS = len(JOINT_FIELDS) - len(EFFECT_STEMS)
C_hyst_tau, C_hyst_k = _F["hyst_tau"], _F["hyst_k"]
C_backlash, C_backlash_eps = _F["backlash"], _F["backlash_eps"]
C_ke_A, C_ke_n, C_ke_phi = _F["ke_A"], _F["ke_n"], _F["ke_phi"]
C_stiff_scale, C_stiff_c3 = _F["stiff_scale"], _F["stiff_c3"]
C_link_inertia_scale = _F["link_inertia_scale"]
C_motor_inertia_scale = _F["motor_inertia_scale"]
C_kt_scale = _F["kt_scale"]
C_m, C_l, C_lc, C_I, C_m_a = _F["m"], _F["l"], _F["lc"], _F["I"], _F["m_a"]


@nb.njit(cache=True)
def derived_offset(n: int) -> int:
    """Where the derived constants start in :func:`pack`'s vector: ``W`` (N x N, row major),
    ``G`` (N), the smallest link inertia of each joint (N), then :data:`N_KC` compliance
    constants per joint (:func:`compliance_offset`)."""
    return HEAD + n * STRIDE


#: constants of each joint's compliance inversion
#: (:func:`~mrm_cosim.plant.compliance.compliance_consts`)
N_KC = 9


@nb.njit(cache=True)
def compliance_offset(n: int) -> int:
    """Where joint 0's :data:`N_KC` compliance constants start in :func:`pack`'s vector."""
    return derived_offset(n) + n * n + 2 * n


@nb.njit(cache=True)
def n_params(n: int) -> int:
    return compliance_offset(n) + N_KC * n


def pack(arm: Arm) -> np.ndarray:
    """Flat float64 vector of an (already validated) arm for the compiled kernels: header,
    one block of :data:`CHAIN_FIELDS` per joint, then the configuration-independent constants
    of the Lagrangian (``W``, ``G``, see the module doc), of the stiffness floor and of each
    joint's compliance inversion (:func:`compliance_offset`)."""
    n = arm.n
    p = np.zeros(n_params(n))
    p[P_N], p[P_G], p[P_H_S], p[P_M_P], p[P_SEED] = n, arm.g, arm.h_s, arm.m_p, arm.seed
    for j, (jt, lk) in enumerate(zip(arm.joints, arm.links, strict=True)):
        o = HEAD + j * STRIDE
        p[o:o + len(JOINT_FIELDS)] = [float(getattr(jt, f)) for f in JOINT_FIELDS]
        p[o + len(JOINT_FIELDS):o + STRIDE] = [float(getattr(lk, f)) for f in LINK_FIELDS]
    w, g, mmin = link_constants(arm)
    d = derived_offset(n)
    p[d:d + n * n] = w.ravel()
    p[d + n * n:d + n * n + n] = g
    p[d + n * n + n:d + n * n + 2 * n] = mmin
    kc = compliance_offset(n)
    for j in range(n):
        o = HEAD + j * STRIDE
        p[kc + N_KC * j:kc + N_KC * (j + 1)] = compliance_consts(
            p[o + C_gamma], p[o + C_k_f0], p[o + C_c_f], p[o + C_k_w0], p[o + C_c_w],
            p[o + C_stiff_scale], p[o + C_stiff_c3])
    return p


def link_constants(arm: Arm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``W`` (N x N), ``G`` (N) of the module doc, and for each joint a lower bound of the
    link inertia it moves (``M_jj`` over all configurations), for the stiffness floor."""
    n = arm.n
    lk = arm.links
    tip = np.array([lk[a].m_a + (arm.m_p if a == n - 1 else 0.0) for a in range(n)])
    m = np.array([x.m for x in lk])
    ll = np.array([x.l for x in lk])
    lc = np.array([x.lc for x in lk])
    inertia = np.array([x.I * jt.link_inertia_scale for x, jt in zip(lk, arm.joints,
                                                                     strict=True)])
    total = m + tip
    r = np.array([total[a + 1:].sum() for a in range(n)])  # mass beyond link a
    s = m * lc + tip * ll  # first moment about the link's joint
    jj = inertia + m * lc**2 + tip * ll**2  # second moment about the link's joint
    w = np.empty((n, n))
    for a in range(n):
        w[a, a] = jj[a] + r[a] * ll[a] ** 2
        for b in range(a + 1, n):
            w[a, b] = w[b, a] = ll[a] * (s[b] + r[b] * ll[b])
    g = s + r * ll
    mmin = np.empty(n)
    for j in range(n):
        # M_jj = sum_{a,b>=j} W_ab cos(phi_a - phi_b): at least the diagonal minus every
        # off-diagonal term (exact for two links), and at least what stays at a fixed
        # distance from joint j's axis (the own inertias beyond it, link j's masses)
        sub = w[j:, j:]
        bound1 = np.trace(sub) - (np.abs(sub).sum() - np.trace(np.abs(sub)))
        bound2 = jj[j] + inertia[j + 1:].sum()
        mmin[j] = max(bound1, bound2)
    return w, g, mmin


# --- the compiled kernels ------------------------------------------------------------------
@nb.njit(**HOT)
def kinematic_error(theta: float, p: np.ndarray, o: int) -> tuple[float, float]:
    """``e_ke(theta)`` and its derivative for the joint whose block starts at ``o``
    (docs/model.md section 2.5 plus the ``kinematic_error`` effect)."""
    arg = 2.0 * theta + p[o + C_phi_ke]
    return kinematic_error_sc(theta, math.sin(arg), math.cos(arg), p, o)


@nb.njit(**HOT)
def kinematic_error_sc(theta: float, sn: float, cs: float, p: np.ndarray,
                       o: int) -> tuple[float, float]:
    """:func:`kinematic_error` given ``sin`` and ``cos`` of its first harmonic's argument
    ``2 theta + phi_ke`` (the integrator's later stages take them by angle addition)."""
    a = p[o + C_A_ke]
    e = a * sn
    de = 2.0 * a * cs
    a2 = p[o + C_ke_A]
    if a2 != 0.0:
        n = p[o + C_ke_n]
        arg2 = n * theta + p[o + C_ke_phi]
        e += a2 * math.sin(arg2)
        de += a2 * n * math.cos(arg2)
    return e, de


#: :func:`rhs`'s modes: compute every sine and cosine (for callers outside the integrator);
#: also keep those of the link angles and of the kinematic error in the scratch's stage cache
#: (the first stage of an RK4 sub-step); or take them from that cache by angle addition
#: (the sub-step's later stages, see :func:`sincos_near`)
EXACT, FRESH, NEAR = 0, 1, 2
#: the largest angle step (rad) that :func:`rhs`'s ``NEAR`` mode takes by angle addition;
#: beyond it (the kinematic error of a motor faster than 750 rad/s at 3 sub-steps per sample)
#: it calls sincos
NEAR_MAX = 0.5


@nb.njit(**HOT, inline="always")
def sincos_near(d: float) -> tuple[float, float]:
    """``sin(d)``, ``cos(d)`` for ``|d| <= NEAR_MAX`` by their Taylor series (to ``d^13`` and
    ``d^14``; the first term left out is below 2.3e-17 at 0.5, a fifth of an ulp of the
    result). With the angle-addition theorem this gives the sines and cosines of an RK4
    stage's angles from those of the sub-step's first stage: one ``sincos`` call costs about
    as much as a sixth of a joint's share of the right-hand side (docs/integrator.md)."""
    d2 = d * d
    sn = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0 * (
        1.0 - d2 / 110.0 * (1.0 - d2 / 156.0))))))
    cs = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0 * (
        1.0 - d2 / 90.0 * (1.0 - d2 / 132.0 * (1.0 - d2 / 182.0))))))
    return sn, cs


@nb.njit(**HOT, inline="always")
def sincos_cached(a: float, sc: np.ndarray, i: int, mode: int) -> tuple[float, float]:
    """``sin(a)``, ``cos(a)``; ``sc[i], sc[i + 1], sc[i + 2]`` hold a nearby angle's sine,
    cosine and the angle itself, written in mode ``FRESH``, read in mode ``NEAR`` (angle
    addition with :func:`sincos_near` of the difference, which is exact when the two angles
    are within a factor 2 of each other (Sterbenz) and otherwise
    rounded to at most half an ulp of ``NEAR_MAX``: a few ulp of 1 on the result, an absolute
    error: a result near 0 has a larger relative one, 2.2e-16 absolute at most over 200000
    random pairs, hostile9b)."""
    if mode == NEAR:
        d = a - sc[i + 2]
        if abs(d) <= NEAR_MAX:
            sd, cd = sincos_near(d)
            s0, c0 = sc[i], sc[i + 1]
            return s0 * cd + c0 * sd, c0 * cd - s0 * sd
    sa = math.sin(a)
    ca = math.cos(a)
    if mode == FRESH:
        sc[i] = sa
        sc[i + 1] = ca
        sc[i + 2] = a
    return sa, ca


@nb.njit(**HOT)
def transmission(x: np.ndarray, p: np.ndarray, j: int, guess: float = 0.0
                 ) -> tuple[float, float, float, float]:
    """Joint ``j``'s flexspline torque ``tau_f`` (Nm), torsion, ``e_ke'`` and elastic torque
    (docs/model.md section 2, with backlash, stiffness and hysteresis; as ``dynamics``)."""
    n = int(p[P_N])
    o = HEAD + j * STRIDE
    gamma = p[o + C_gamma]
    th = x[n + j]
    e, de = kinematic_error(th, p, o)
    d = th / gamma + e - x[j]
    dz, slope = dead_zone(d, p[o + C_backlash], p[o + C_backlash_eps])
    tau = phi_inv_d(dz, gamma, p[o + C_k_f0], p[o + C_c_f], p[o + C_k_w0], p[o + C_c_w],
                    p[o + C_stiff_scale], p[o + C_stiff_c3], guess)[0]
    return tau * slope + x[4 * n + j], d, de, tau


@nb.njit(**HOT, inline="always")
def _transmission_warm(x: np.ndarray, p: np.ndarray, n: int, j: int, hint: np.ndarray,
                       sc: np.ndarray, mode: int) -> tuple[float, float]:
    """:func:`transmission` from the warm start ``hint`` (4 N floats: elastic torques,
    torsions, compliances and their derivatives, as ``dynamics.transmission_warm``), which it
    updates; returns ``tau_f`` and ``e_ke'``. ``sc``, ``mode``: :func:`rhs`'s (the module's
    kinematic-error harmonic through the stage cache)."""
    o = HEAD + j * STRIDE
    gamma = p[o + C_gamma]
    th = x[n + j]
    if mode == EXACT:
        e, de = kinematic_error(th, p, o)
    else:
        # kinematic_error, its module harmonic's sine and cosine from the stage cache
        sn, cs = sincos_cached(2.0 * th + p[o + C_phi_ke], sc, cache_offset(n) + 3 * (n + j),
                               mode)
        e, de = kinematic_error_sc(th, sn, cs, p, o)
    d = th / gamma + e - x[j]
    dz, slope = dead_zone(d, p[o + C_backlash], p[o + C_backlash_eps])
    guess = hint[j]
    c = hint[2 * n + j]
    if c > 0.0:
        # second-order inverse Taylor step from the last solution (dynamics.transmission_warm)
        u = (dz - hint[n + j]) / c
        guess += u - 0.5 * hint[3 * n + j] * u * u / c
    kc = compliance_offset(n) + N_KC * j
    k = (p[kc], p[kc + 1], p[kc + 2], p[kc + 3], p[kc + 4], p[kc + 5], p[kc + 6], p[kc + 7],
         p[kc + 8])
    tau, dphi, d2phi = phi_inv_k(dz, gamma, p[o + C_k_f0], p[o + C_c_f], p[o + C_k_w0],
                                 p[o + C_c_w], p[o + C_stiff_scale], guess, k)
    hint[j] = tau
    hint[n + j] = dz
    hint[2 * n + j] = dphi
    hint[3 * n + j] = d2phi
    return tau * slope + x[4 * n + j], de


@nb.njit(**HOT)
def link_dynamics(x: np.ndarray, p: np.ndarray, n: int, sc: np.ndarray, mode: int = EXACT
                  ) -> None:
    """The link terms at state ``x``: ``M(q)`` into ``sc[0:N*N]`` (row major) and the bias
    ``L' h`` (Coriolis, centrifugal and gravity terms of the q rows) into ``sc[N*N:N*N+N]``.
    Uses ``sc[N*N+N : N*N+4N]`` as scratch, and with ``mode`` (:func:`rhs`'s) other than
    ``EXACT`` the link angles' part of the stage cache. See the module doc."""
    d = HEAD + n * STRIDE
    nn = n * n
    bias = nn
    sp = nn + n
    cp = nn + 2 * n
    pd = nn + 3 * n
    g = p[P_G]
    ph = 0.0
    phd = 0.0
    cache = cache_offset(n)
    for a in range(n):
        ph += x[a]
        phd += x[2 * n + a]
        sc[sp + a], sc[cp + a] = sincos_cached(ph, sc, cache + 3 * a, mode)
        sc[pd + a] = phd
    for a in range(n):
        sa, ca = sc[sp + a], sc[cp + a]
        h = g * p[d + nn + a] * sa
        sc[a * n + a] = p[d + a * n + a]
        for b in range(n):
            if b != a:
                w = p[d + a * n + b]
                sb, cb = sc[sp + b], sc[cp + b]
                h += w * (sa * cb - ca * sb) * sc[pd + b] * sc[pd + b]
                sc[a * n + b] = w * (ca * cb + sa * sb)
        sc[bias + a] = h
    # M = L' D L: suffix sums over the columns, then over the rows; the bias: L' h
    for a in range(n):
        for k in range(n - 2, -1, -1):
            sc[a * n + k] += sc[a * n + k + 1]
    for k in range(n):
        for a in range(n - 2, -1, -1):
            sc[a * n + k] += sc[(a + 1) * n + k]
    for a in range(n - 2, -1, -1):
        sc[bias + a] += sc[bias + a + 1]


@nb.njit(**HOT)
def rhs(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, dx: np.ndarray,
        hint: np.ndarray, sc: np.ndarray, mode: int = EXACT) -> None:
    """Write ``dx/dt`` into ``dx`` for the motor torques ``tau_m`` (Nm, motor shaft, after
    saturation and torque-constant scaling); ``hint`` is the compliance warm start (4 N
    floats, updated), ``sc`` scratch of at least ``N*N + 6N`` floats (``EXACT`` mode) or
    :func:`ws_cols` (the others: the stage cache follows). ``mode``: ``EXACT``, ``FRESH`` (as
    ``EXACT``, and keep the sines and cosines of the link angles and of each module's
    kinematic-error harmonic in the cache) or ``NEAR`` (take them from the cache by angle
    addition, :func:`sincos_cached`: the same maths, to a few ulp of 1, at a fraction of the cost;
    the integrator's later RK4 stages). See the module doc."""
    n = int(p[P_N])
    nn = n * n
    bias = nn
    fmv = nn + 4 * n  # motor rows' right-hand sides
    qdd = nn + 5 * n
    for j in range(n):
        o = HEAD + j * STRIDE
        gamma = p[o + C_gamma]
        tau_f, de = _transmission_warm(x, p, n, j, hint, sc, mode)
        thd = x[3 * n + j]
        w = thd / gamma
        fr = friction_total(w, x[j], t, p, o, o + C_EFFECTS, 1)
        cog = cogging_torque(x[n + j], p, o + C_EFFECTS, 1)
        sc[fmv + j] = tau_m[j] + cog - fr - tau_f * (1.0 / gamma + de)
        sc[qdd + j] = tau_f  # the q rows' right-hand side is built here
        # hysteresis state: driven by the torsion rate v = theta_dot (1/gamma + e') - q_dot
        v = thd * (1.0 / gamma + de) - x[2 * n + j]
        dx[4 * n + j] = dahl_rate(x[4 * n + j], v, p[o + C_hyst_tau], p[o + C_hyst_k])
    link_dynamics(x, p, n, sc, mode)
    # q rows: tau_f,j - (L' h)_j - sum_{i>j} F_theta,i (the rotors beyond joint j ride on it)
    beyond = 0.0
    for j in range(n - 1, -1, -1):
        sc[qdd + j] -= sc[bias + j] + beyond
        beyond += sc[fmv + j]
    # Cholesky M = L L' in place (lower triangle, its diagonal stored as 1 / L_jj: one
    # division per column instead of one per element and solve row), then the two solves
    for j in range(n):
        s = sc[j * n + j]
        for k in range(j):
            s -= sc[j * n + k] * sc[j * n + k]
        r = 1.0 / math.sqrt(s)
        sc[j * n + j] = r
        for i in range(j + 1, n):
            s = sc[i * n + j]
            for k in range(j):
                s -= sc[i * n + k] * sc[j * n + k]
            sc[i * n + j] = s * r
    for i in range(n):
        s = sc[qdd + i]
        for k in range(i):
            s -= sc[i * n + k] * sc[qdd + k]
        sc[qdd + i] = s * sc[i * n + i]
    for i in range(n - 1, -1, -1):
        s = sc[qdd + i]
        for k in range(i + 1, n):
            s -= sc[k * n + i] * sc[qdd + k]
        sc[qdd + i] = s * sc[i * n + i]
    below = 0.0
    for j in range(n):
        o = HEAD + j * STRIDE
        dx[j] = x[2 * n + j]
        dx[n + j] = x[3 * n + j]
        dx[2 * n + j] = sc[qdd + j]
        im = p[o + C_I_m] * p[o + C_motor_inertia_scale]
        dx[3 * n + j] = sc[fmv + j] / im - below
        below += sc[qdd + j]


#: rows of :func:`work_space`: k1..k4, the stage state, :func:`rhs`'s scratch, and the state
#: and warm start at the start of a sample (:func:`step_ws` redoes a sample from them)
WS_ROWS = 8


@nb.njit(cache=True)
def cache_offset(n: int) -> int:
    """Where :func:`rhs`'s stage cache starts in its scratch: sine, cosine and angle of each
    link angle (N triples), then of each module's kinematic-error harmonic (N triples)."""
    return n * n + 6 * n


@nb.njit(cache=True)
def ws_cols(n: int) -> int:
    """Columns of :func:`work_space` (what :func:`rhs` needs as scratch, its stage cache
    included)."""
    return cache_offset(n) + 6 * n


def work_space(n: int) -> np.ndarray:
    """Scratch of :func:`step_ws`: rows k1..k4, the stage state, :func:`rhs`'s scratch, and the
    sample's start (state, warm start)."""
    return np.empty((WS_ROWS, ws_cols(n)))


@nb.njit(**HOT)
def _rk4_loop(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float, n_sub: int,
              hint: np.ndarray, ws: np.ndarray) -> None:
    """``n_sub`` RK4 sub-steps over ``h``; ``ws[0]`` holds ``f(t, x)`` on entry (reused),
    computed in :func:`rhs`'s ``FRESH`` mode (its stage cache in ``ws[5]``)."""
    ns = 5 * int(p[P_N])
    dt = h / n_sub
    k1 = ws[0]
    k2 = ws[1]
    k3 = ws[2]
    k4 = ws[3]
    xt = ws[4]
    sc = ws[5]
    for s in range(n_sub):
        ts = t + s * dt
        if s > 0:
            rhs(ts, x, tau_m, p, k1, hint, sc, FRESH)
        # the later stages are within a sub-step of the first: their sines and cosines by
        # angle addition from the first's (rhs's NEAR mode)
        for i in range(ns):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        rhs(ts + 0.5 * dt, xt, tau_m, p, k2, hint, sc, NEAR)
        for i in range(ns):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        rhs(ts + 0.5 * dt, xt, tau_m, p, k3, hint, sc, NEAR)
        for i in range(ns):
            xt[i] = x[i] + dt * k3[i]
        rhs(ts + dt, xt, tau_m, p, k4, hint, sc, NEAR)
        for i in range(ns):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@nb.njit(**HOT)
def joint_friction_substeps(p: np.ndarray, j: int, h: float, lambda_dt: float) -> int:
    """``dynamics.friction_substeps`` for joint ``j`` with its module's friction, effects and
    motor: the sub-steps that keep ``lambda dt <= lambda_dt`` for its friction pole at zero
    speed."""
    o = HEAD + j * STRIDE
    gamma = p[o + C_gamma]
    level, visc = friction_peak(p, o, o + C_EFFECTS, 1)
    im = p[o + C_I_m] * p[o + C_motor_inertia_scale]
    lam = (abs(level) / p[o + C_eps_w] + visc) / (gamma * im)
    m = h * lam / lambda_dt - 1e-3  # as dynamics: the reference gives 10, not 11
    if not m < 10000.0:
        return 10000
    return int(math.ceil(m))


#: how much closer to zero (in units of the module's ``eps_w``) a sticking joint's speed is
#: assumed to come within the sample than the ends of its extrapolation show, for the
#: speed-aware stick floor (:func:`joint_stick_substeps`; docs/integrator.md)
STICK_MARGIN = 2.0


@nb.njit(**HOT)
def joint_stick_substeps(p: np.ndarray, j: int, h: float, a: float) -> int:
    """The stick floor of joint ``j`` (``lambda dt <= LAMBDA_DT_STICK``) for its friction pole
    at a speed of at least ``a eps_w`` (``a >= 0``; ``w = theta_dot / gamma``): the slope of
    ``level tanh(w / eps_w)`` there is ``level sech^2(a) / eps_w``, plus the level's own slope
    (:func:`~mrm_cosim.plant.effects.friction_level_slope`) and the viscous part. At ``a = 0``
    it is :func:`joint_friction_substeps`; at the stick threshold's ``10 eps_w`` the ``tanh``
    term is 8e-9 of that and the floor is no longer the friction's."""
    o = HEAD + j * STRIDE
    gamma = p[o + C_gamma]
    level, visc = friction_peak(p, o, o + C_EFFECTS, 1)
    im = p[o + C_I_m] * p[o + C_motor_inertia_scale]
    ch = math.cosh(min(a, 300.0))
    # the larger of the two slopes, not their sum: at a = 0 the pole is then exactly
    # joint_friction_substeps's (the level's slope is multiplied by tanh(a) = 0 there)
    slope = max(abs(level) / (p[o + C_eps_w] * ch * ch),
                friction_level_slope(p, o, o + C_EFFECTS, 1))
    lam = (slope + visc) / (gamma * im)
    m = h * lam / LAMBDA_DT_STICK - 1e-3  # as joint_friction_substeps
    if not m < 10000.0:
        return 10000
    return int(math.ceil(m))


@nb.njit(**HOT)
def friction_substeps(p: np.ndarray, h: float, lambda_dt: float) -> int:
    """The largest :func:`joint_friction_substeps` of the chain (for two identical modules,
    ``dynamics.friction_substeps``)."""
    m = 0
    for j in range(int(p[P_N])):
        m = max(m, joint_friction_substeps(p, j, h, lambda_dt))
    return m


@nb.njit(**HOT)
def stiff_substeps(p: np.ndarray, hint: np.ndarray, h: float) -> int:
    """``dynamics.stiff_substeps`` per joint: ``omega^2 = k (1 / (I_m gamma^2) + 1 / M_jj)``
    with each joint's present stiffness (``hint``), ``hyst_k`` when its hysteresis is on, and
    the smallest ``M_jj`` over all configurations (:func:`link_constants`)."""
    n = int(p[P_N])
    d = HEAD + n * STRIDE + n * n + n
    w2 = 0.0
    for j in range(n):
        c = hint[2 * n + j]
        if c <= 0.0:
            continue
        o = HEAD + j * STRIDE
        gamma = p[o + C_gamma]
        im = p[o + C_I_m] * p[o + C_motor_inertia_scale]
        k = 1.0 / c
        if p[o + C_hyst_tau] > 0.0:
            k += abs(p[o + C_hyst_k])  # a Dahl branch's initial slope adds in parallel
        w2 = max(w2, (1.0 / (im * gamma * gamma) + 1.0 / p[d + j]) * k)
    m = math.ceil(h * math.sqrt(w2) / OMEGA_DT)
    if not m < 10000.0:  # also NaN: a state gone bad, caught by is_sane after the step
        return 10000
    return int(m)


@nb.njit(**HOT)
def step_ws(t: float, x: np.ndarray, tau_m: np.ndarray, p: np.ndarray, h: float,
            n_sub: int, n_coarse: int, hint: np.ndarray, ws: np.ndarray) -> int:
    """Advance one sample period; returns the RK4 sub-steps taken. The count is chosen as in
    ``dynamics.step_ws`` (docs/integrator.md) over every joint: if any motor's extrapolated
    speed changes sign, ``n_sub`` and at least the friction floor of each joint that reverses
    (:func:`joint_friction_substeps` at ``LAMBDA_DT_CROSS``) and of each that sticks; else if
    one only comes within ``10 eps_w gamma`` of zero (its module's), ``n_sub // 2`` and at least
    the floor at ``LAMBDA_DT_STICK`` of each such joint; else ``n_coarse``; never below the
    stiffness floor of any joint. ``n_coarse = 0`` takes ``n_sub`` everywhere (still raised by
    the stiffness floor).
    Each joint with hysteresis also floors the count by its Dahl pole
    (:func:`~mrm_cosim.plant.effects.dahl_substeps`).

    The friction floors are those of the joints near zero speed only, since a joint's friction
    pole is fast only there (``dynamics`` takes the larger of both joints'): on
    ``arm_plant_speed.py``'s 6-joint arm this cuts the mean sub-steps per sample from 16.0 to
    12.0. For modules of equal friction the count is ``dynamics``'s, sample for sample; with
    different friction (the stored ``effects`` run) the runs differ by the integrator's error
    (``tests/test_chain.py``, docs/integrator.md).
    """
    n = int(p[P_N])
    k1 = ws[0]
    rhs(t, x, tau_m, p, k1, hint, ws[5], FRESH)
    m = n_sub
    if 0 < n_coarse < n_sub:
        smooth = True
        cross = False
        floor = 0  # the friction floors of the joints near zero speed, each at its own level
        for j in range(n):
            o = HEAD + j * STRIDE
            w0 = x[3 * n + j]
            w1 = w0 + 1.5 * k1[3 * n + j] * h
            if w0 * w1 <= 0.0:
                cross = True
                floor = max(floor, joint_friction_substeps(p, j, h, LAMBDA_DT_CROSS))
            else:
                a = min(abs(w0), abs(w1)) / (p[o + C_eps_w] * p[o + C_gamma])
                if a <= 10.0:
                    smooth = False
                    floor = max(floor, joint_stick_substeps(p, j, h,
                                                            max(a - STICK_MARGIN, 0.0)))
        if cross:
            m = max(n_sub, floor)
        elif not smooth:
            m = max(n_coarse, n_sub // 2, floor)
        else:
            m = n_coarse
    f = stiff_substeps(p, hint, h)
    if f > m:
        m = f
    for j in range(n):
        o = HEAD + j * STRIDE
        if p[o + C_hyst_tau] > 0.0:
            # the Dahl state's pole, per joint (hysteresis effect; as dynamics.step_ws)
            r = 1.0 / p[o + C_gamma] + kinematic_error(x[n + j], p, o)[1]
            f = dahl_substeps(x[3 * n + j] * r - x[2 * n + j], k1[3 * n + j] * r - k1[2 * n + j],
                              p[o + C_hyst_tau], p[o + C_hyst_k], h)
            if f > m:
                m = f
    if not 0 < n_coarse < n_sub:
        _rk4_loop(t, x, tau_m, p, h, m, hint, ws)
        return m
    # The reversal test above extrapolates each motor's speed from its rate at the sample's
    # start; a fast mode (a light distal link's spring) can turn the rate within the sample,
    # so a motor may reverse unflagged and cross its friction's steep tanh with too few
    # sub-steps (1.6e-5 rad against the independent plant, tests/test_chain_independent.py's
    # stored 6-joint window). So the sample is checked after the fact: a motor whose speed
    # changed sign over it and whose crossing floor is above the count taken has the sample
    # redone from its start with that floor (docs/integrator.md, "Reversals found after the
    # fact"). Samples the test flagged already have it.
    ns = 5 * n
    x0 = ws[6]
    h0 = ws[7]
    for i in range(ns):
        x0[i] = x[i]
    for i in range(4 * n):
        h0[i] = hint[i]
    _rk4_loop(t, x, tau_m, p, h, m, hint, ws)
    need = m
    for j in range(n):
        if x0[3 * n + j] * x[3 * n + j] <= 0.0:
            # the crossing's pole and its speed (dynamics.crossing_substeps)
            o = HEAD + j * STRIDE
            need = max(need, n_sub, joint_friction_substeps(p, j, h, LAMBDA_DT_CROSS),
                       crossing_substeps(x[3 * n + j] - x0[3 * n + j],
                                         p[o + C_eps_w] * p[o + C_gamma]))
    if need == m:
        return m
    for i in range(ns):
        x[i] = x0[i]
    for i in range(4 * n):
        hint[i] = h0[i]
    rhs(t, x, tau_m, p, k1, hint, ws[5], FRESH)
    _rk4_loop(t, x, tau_m, p, h, need, hint, ws)
    return need


@nb.njit(**HOT)
def motor_torque_into(tau_cmd: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """``tau_m = kt_scale clip(tau_cmd, -tau_max, tau_max)`` per joint (docs/model.md s. 5)."""
    for j in range(int(p[P_N])):
        o = HEAD + j * STRIDE
        tmax = p[o + C_tau_max]
        out[j] = min(max(tau_cmd[j], -tmax), tmax) * p[o + C_kt_scale]


@nb.njit(**HOT)
def is_sane(x: np.ndarray, ns: int) -> bool:
    """False when the first ``ns`` floats of the state are not finite or have run away."""
    for i in range(ns):
        if not math.isfinite(x[i]) or abs(x[i]) > 1e8:
            return False
    return True


@nb.njit(cache=True, fastmath=FAST)
def simulate(x0: np.ndarray, t0: float, tau_cmd: np.ndarray, p: np.ndarray,
             n_sub: int, n_coarse: int = N_COARSE) -> tuple[np.ndarray, np.ndarray, int]:
    """Open-loop run: row k of ``tau_cmd`` (K x N) held over sample k. Returns ``states``
    (K+1 x 5N), ``tau_f`` (K+1 x N) and the completed samples (as ``dynamics.simulate``)."""
    n = int(p[P_N])
    ns = 5 * n
    k_max = tau_cmd.shape[0]
    h = p[P_H_S]
    xs = np.empty((k_max + 1, ns))
    tf = np.empty((k_max + 1, n))
    x = x0.copy()
    hint = np.zeros(4 * n)
    ws = np.empty((WS_ROWS, ws_cols(n)))
    tm = np.empty(n)
    xs[0] = x
    for j in range(n):
        tf[0, j] = transmission(x, p, j)[0]
    for k in range(k_max):
        motor_torque_into(tau_cmd[k], p, tm)
        step_ws(t0 + k * h, x, tm, p, h, n_sub, n_coarse, hint, ws)
        if not is_sane(x, ns):
            return xs, tf, k
        xs[k + 1] = x
        for j in range(n):
            tf[k + 1, j] = transmission(x, p, j, hint[j])[0]  # warm: as advance()
    return xs, tf, k_max


@nb.njit(cache=True, fastmath=FAST)
def advance(t: float, x: np.ndarray, tau_cmd: np.ndarray, p: np.ndarray, n_samples: int,
            n_sub: int, n_coarse: int, hint: np.ndarray, tau_f: np.ndarray,
            ws: np.ndarray) -> bool:
    """Advance ``x`` in place by ``n_samples`` sample periods with the command held; write the
    final flexspline torques into ``tau_f`` (as ``dynamics.advance``; ``ws`` from
    :func:`work_space`). False, ``x`` left at the last sane sample, if the state runs away."""
    n = int(p[P_N])
    ns = 5 * n
    h = p[P_H_S]
    tm = np.empty(n)
    motor_torque_into(tau_cmd, p, tm)
    xt = x.copy()
    for k in range(n_samples):
        step_ws(t + k * h, xt, tm, p, h, n_sub, n_coarse, hint, ws)
        if not is_sane(xt, ns):
            return False
        x[:] = xt
    for j in range(n):
        tau_f[j] = transmission(x, p, j, hint[j])[0]  # hint untouched: as simulate()
    return True


# --- Python-side helpers -------------------------------------------------------------------
@nb.njit(cache=True)
def mass_and_bias(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``M(q)`` (N x N) and the bias ``L' h`` (N) at state ``x`` (for tests and tools)."""
    n = int(p[P_N])
    sc = np.empty(n * n + 6 * n)
    link_dynamics(x, p, n, sc)
    return sc[:n * n].reshape((n, n)).copy(), sc[n * n:n * n + n].copy()


def initial_state(n: int, q0=None, q_dot0=None, theta0=None, theta_dot0=None,
                  gamma=None) -> np.ndarray:
    """State vector of an N-joint arm; by default hanging at rest. ``theta0`` defaults to
    ``gamma q0`` per joint (``gamma``: one ratio or one per joint)."""
    z = np.zeros(n)
    q0 = z if q0 is None else np.asarray(q0, dtype=float)
    q_dot0 = z if q_dot0 is None else np.asarray(q_dot0, dtype=float)
    g = np.broadcast_to(np.asarray(100.0 if gamma is None else gamma, dtype=float), (n,))
    theta0 = g * q0 if theta0 is None else np.asarray(theta0, dtype=float)
    theta_dot0 = g * q_dot0 if theta_dot0 is None else np.asarray(theta_dot0, dtype=float)
    x = np.zeros(5 * n)
    x[0:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n] = q0, theta0, q_dot0, theta_dot0
    return x


def gammas(arm: Arm) -> np.ndarray:
    return np.array([j.gamma for j in arm.joints])


def energy(x: np.ndarray, arm: Arm, p: np.ndarray | None = None) -> float:
    """Total energy (J): links and rotors kinetic, gravity, springs (reference compliance:
    valid with the ``stiffness`` and ``backlash`` effects off and no hysteresis state)."""
    from mrm_cosim.plant.compliance import spring_energy

    p = pack(arm) if p is None else p
    n = arm.n
    m, _ = mass_and_bias(x, p)
    qd = x[2 * n:3 * n]
    e = 0.5 * qd @ m @ qd
    _, g, _ = link_constants(arm)
    phi = np.cumsum(x[:n])
    e -= arm.g * float(g @ np.cos(phi))
    carried = np.concatenate([[0.0], np.cumsum(qd)[:-1]])  # rate of link i-1
    for j, jt in enumerate(arm.joints):
        im = jt.I_m * jt.motor_inertia_scale
        e += 0.5 * im * (carried[j] + x[3 * n + j]) ** 2
        tau = transmission(x, p, j)[3]
        e += spring_energy(tau, jt.gamma, jt.k_f0, jt.c_f, jt.k_w0, jt.c_w)
    return float(e)
