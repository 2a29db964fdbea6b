"""Decentralized joint controller: the robust law of docs/model.md section 7 and a PD baseline.

One :class:`JointController` per joint, local signals only (its two encoders, its torque
estimate ``tau_hat``, its desired trajectory). The law is one numba kernel (``_law``) on float64
arrays of parameters and state, called once per :meth:`JointController.step`
(``benchmarks/tracking.py`` prints the median cost of a call).

The law (paper eqs. (36)-(48), docs/model.md section 7), in motor-shaft Nm::

    e = q - q_d,  r = e_dot + lam e,  a = q_d_ddot - 2 lam e_dot - lam^2 e               (38)
    tau = tau_ff / gamma + f_hat(w) + I_m gamma a - k_r r - k_i int r dt - m_v w_dot     (41)
          + sum_n Y_n(w) (u_pc,n + u_pv,n) + u_u + (i - 1) (u_jc + u_jv)
    u_pc,n = -k_p (int Y_n r dt + Y_n r)                                                 (43)
    u_pv,n = -rho_pn sat(Y_n r / eps_pn)                                                 (44)
    u_u    = -rho_f sat(r / eps_f)                                                       (42)
    u_jc   = -(k2i int r dt + k2 r)            (paper: k2i = k2^2)                       (45)
    u_jv   = -sum_{n=1,2} rho_Dn sat(k2 r / eps_Dn)                                      (46)
    Y(w)   = [w, sgn(w), exp(-f_tau w^2) sgn(w), -f_s w^2 exp(-f_tau w^2) sgn(w)]      (39)

with ``sat(x) = clip(x, -1, 1)`` (the boundary layer of (42)/(44)/(46)), ``sgn(w) =
tanh(w / eps_w)`` and ``w`` the motor speed in joint units (``d/dt theta_meas / gamma``). The
coupling-velocity compensators (47)-(48) multiply ``z_mi' (z_k x z_j) = 0`` for parallel axes and
are left out. Three terms are additions to (41) (all 0 gives the paper's law): ``k_r`` and
``k_i``, a PI on ``r`` for every joint in the form of (45) (joint 1 has no lower joints, so
without them only ``k_p |Y|^2`` and the inertia term would act on ``r``; the integral removes
the lag of the 4 Hz torque feedback at the trajectory's frequency), and ``m_v``, a virtual rotor
inertia on the measured motor acceleration ``w_dot``: under a loop delay ``T`` an impedance
``m_v s e^(-sT)`` has the positive real part ``m_v omega sin(omega T)``, so it damps joint 2's
60-95 Hz link mode, which the delayed velocity feedback ``(2 I_m gamma lam + k_r) e^(-sT)``
(real part ``cos(omega T) < 0`` beyond 90 degrees) drives unstable.
Readings of the garbled text: (43) is read ``-k(int Y' r + Y' r)`` (the paper's
``+ r_i`` has the wrong dimension for a 4-vector), and the two gains of (45) are kept apart.

Signals: ``tau_lp`` is ``tau_hat`` through a first-order low-pass at ``f_tau_lp``; the
feed-forward's ``tau_ff`` is ``tau_lp`` through a second one at ``f_tau_ff`` (an addition: the
paper feeds ``tau_hat`` forward; the second pole keeps the loop's fast modes out of the
feed-forward whatever bandwidth the estimator adapts to, see ``ControllerParams.f_tau_ff``);
angles are differentiated by backward difference and a first-order low-pass at ``f_v``. The
fed-back angle ``q`` is, by ``feedback``:

* ``FEEDBACK_LINK``: the link encoder ``q_meas`` (non-collocated);
* ``FEEDBACK_MOTOR``: ``theta_meas / gamma`` (collocated, blind to the torsion);
* ``FEEDBACK_CORRECTED``: ``theta_meas / gamma + e_ke(theta_meas) - phi(tau_lp)``, the motor
  angle corrected by the nominal kinematic error and by the torsion of the estimated torque
  (docs/model.md section 2: ``q = theta / gamma + e_ke(theta) - phi(tau_f)``).

The default is ``FEEDBACK_CORRECTED``: measured in closed loop (``benchmarks/tracking.py``), it is
the only one of the three that brings the true link error to the 1e-4 rad level (see the report
of that benchmark; the link encoder gives a torque-saturated limit cycle, the motor angle leaves
joint 1's torsion, about 1e-3 rad, uncorrected).

PD baseline (``kind = KIND_PD``): ``tau = -K_d e_dot - K_p e`` with ``K_d = 2 I_m gamma lam + K``
and ``K_p = I_m gamma lam^2 + lam K``, ``K = k_r + (i - 1) k2``: the linear feedback of the
robust law without its torque feedback, friction and inertia feed-forward and compensators, so
the same bandwidth.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrm_cosim.controller.params import (
    FEEDBACK_CORRECTED,
    FEEDBACK_LINK,
    KIND_PD,
    ControllerParams,
)
from mrm_cosim.plant._jit import HOT
from mrm_cosim.plant.compliance import phi

# The law runs in one compiled kernel per call (issue 13: as plain Python floats a sample cost
# about 10 us, most of the closed loop's controller time). Its parameters and state are float64
# arrays, laid out by the indices below, so that a call passes two arrays and the six inputs
# and allocates nothing.

#: parameter array: the fields of ControllerParams the law reads, then derived constants
_P_FIELDS = (
    "kind", "feedback", "h", "gamma", "f_c", "f_s", "f_tau", "b", "eps_w", "k_f0", "c_f",
    "k_w0", "c_w", "A_ke", "phi_ke", "lam", "k_r", "k_i", "m_v", "k_p", "rho_p1", "rho_p2",
    "rho_p3", "rho_p4", "eps_p1", "eps_p2", "eps_p3", "eps_p4", "rho_f", "eps_f", "k2", "k2i",
    "rho_D1", "rho_D2", "eps_D1", "eps_D2", "tau_max",
)
(P_KIND, P_FEEDBACK, P_H, P_GAMMA, P_F_C, P_F_S, P_F_TAU, P_B, P_EPS_W, P_K_F0, P_C_F,
 P_K_W0, P_C_W, P_A_KE, P_PHI_KE, P_LAM, P_K_R, P_K_I, P_M_V, P_K_P, P_RHO_P1, P_RHO_P2,
 P_RHO_P3, P_RHO_P4, P_EPS_P1, P_EPS_P2, P_EPS_P3, P_EPS_P4, P_RHO_F, P_EPS_F, P_K2, P_K2I,
 P_RHO_D1, P_RHO_D2, P_EPS_D1, P_EPS_D2, P_TAU_MAX) = range(len(_P_FIELDS))
# derived: the filters' coefficients, I_m gamma, the number of lower joints, the PD gains and
# the clamps of the integrals (adapt_max over each integral's gain, 0 when the gain is 0)
(P_A_TAU, P_A_V, P_A_A, P_J, P_NL, P_KD, P_KP, P_IP_MAX, P_IC_MAX, P_IR_MAX,
 P_A_FF) = range(len(_P_FIELDS), len(_P_FIELDS) + 11)
_N_P = len(_P_FIELDS) + 11

#: state array: filters, integrals (ip: one per element of Y, (43)), then the last sample's
#: internal signals (the attributes of JointController)
(S_FIRST, S_Q_PREV, S_TH_PREV, S_V, S_WF, S_IP, _S_IP1, _S_IP2, _S_IP3, S_IC, S_IR, S_ACC,
 S_W_PREV, S_E, S_E_DOT, S_R, S_W, S_Q_FB, S_TAU_LP, S_TAU_CMD, S_TAU_FF) = range(21)
_N_S = 21


def _param_array(p: ControllerParams) -> np.ndarray:
    """The kernel's parameter array of validated parameters ``p`` (layout ``P_*``)."""
    a = np.empty(_N_P)
    for i, name in enumerate(_P_FIELDS):
        a[i] = float(getattr(p, name))
    j = p.I_m * p.gamma
    nl = p.joint - 1
    k = p.k_r + nl * p.k2
    a[P_A_TAU] = -math.expm1(-2.0 * math.pi * p.f_tau_lp * p.h)
    # f_tau_ff = 0: no second stage (the coefficient 1 passes tau_lp through)
    a[P_A_FF] = -math.expm1(-2.0 * math.pi * p.f_tau_ff * p.h) if p.f_tau_ff > 0.0 else 1.0
    a[P_A_V] = -math.expm1(-2.0 * math.pi * p.f_v * p.h)
    a[P_A_A] = -math.expm1(-2.0 * math.pi * p.f_a * p.h)
    a[P_J] = j
    a[P_NL] = nl
    a[P_KD] = 2.0 * j * p.lam + k
    a[P_KP] = j * p.lam * p.lam + p.lam * k
    a[P_IP_MAX] = p.adapt_max / p.k_p if p.k_p > 0.0 else 0.0
    a[P_IC_MAX] = p.adapt_max / p.k2i if p.k2i > 0.0 else 0.0
    a[P_IR_MAX] = p.adapt_max / p.k_i if p.k_i > 0.0 else 0.0
    return a


@nb.njit(**HOT)
def _sat(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


@nb.njit(**HOT)
def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


@nb.njit(**HOT)
def _fed_back(p: np.ndarray, theta_meas: float, q_meas: float, tau_lp: float) -> float:
    """The fed-back joint angle of ``p[P_FEEDBACK]`` (module doc)."""
    fb = int(p[P_FEEDBACK])
    if fb == FEEDBACK_LINK:
        return q_meas
    g = p[P_GAMMA]
    q = theta_meas / g
    if fb == FEEDBACK_CORRECTED:
        q += p[P_A_KE] * math.sin(2.0 * theta_meas + p[P_PHI_KE])
        q -= phi(tau_lp, g, p[P_K_F0], p[P_C_F], p[P_K_W0], p[P_C_W])
    return q


@nb.njit(**HOT)
def _friction(p: np.ndarray, w: float) -> float:
    """Nominal friction ``f_hat(w)``, docs/model.md section 3 (motor shaft, Nm)."""
    ex = math.exp(-p[P_F_TAU] * w * w)
    return (p[P_F_C] + p[P_F_S] * ex) * math.tanh(w / p[P_EPS_W]) + p[P_B] * w


@nb.njit(**HOT)
def _law(
    p: np.ndarray,
    s: np.ndarray,
    n: int,
    theta_meas: float,
    q_meas: float,
    tau_hat: float,
    q_d: float,
    q_d_dot: float,
    q_d_ddot: float,
) -> float:
    """``n`` samples of the law (module doc) on held inputs; updates the state ``s``, returns
    the last ``tau_cmd`` (Nm, motor)."""
    h = p[P_H]
    gamma = p[P_GAMMA]
    lam = p[P_LAM]
    tau = s[S_TAU_CMD]
    for _ in range(n):
        if s[S_FIRST] != 0.0:
            s[S_FIRST] = 0.0
            s[S_TAU_LP] = tau_hat
            s[S_TAU_FF] = tau_hat
            q = _fed_back(p, theta_meas, q_meas, tau_hat)
            s[S_Q_PREV] = q
            s[S_TH_PREV] = theta_meas
        else:
            s[S_TAU_LP] += p[P_A_TAU] * (tau_hat - s[S_TAU_LP])
            s[S_TAU_FF] += p[P_A_FF] * (s[S_TAU_LP] - s[S_TAU_FF])
            q = _fed_back(p, theta_meas, q_meas, s[S_TAU_LP])
        av = p[P_A_V]
        s[S_V] += av * ((q - s[S_Q_PREV]) / h - s[S_V])
        s[S_WF] += av * ((theta_meas - s[S_TH_PREV]) / (h * gamma) - s[S_WF])
        s[S_Q_PREV] = q
        s[S_TH_PREV] = theta_meas
        w = s[S_WF]
        s[S_ACC] += p[P_A_A] * ((w - s[S_W_PREV]) / h - s[S_ACC])
        s[S_W_PREV] = w
        e = q - q_d
        e_dot = s[S_V] - q_d_dot
        r = e_dot + lam * e
        s[S_Q_FB] = q
        s[S_E] = e
        s[S_E_DOT] = e_dot
        s[S_R] = r
        s[S_W] = w

        if int(p[P_KIND]) == KIND_PD:
            tau = -p[P_KD] * e_dot - p[P_KP] * e
        else:
            a = q_d_ddot - 2.0 * lam * e_dot - lam * lam * e
            sg = math.tanh(w / p[P_EPS_W])
            ex = math.exp(-p[P_F_TAU] * w * w)
            fric = (p[P_F_C] + p[P_F_S] * ex) * sg + p[P_B] * w
            tau = (s[S_TAU_FF] / gamma + fric + p[P_J] * a - p[P_K_R] * r
                   - p[P_M_V] * s[S_ACC])
            if p[P_K_I] > 0.0:
                s[S_IR] = _clip(s[S_IR] + r * h, p[P_IR_MAX])
                tau -= p[P_K_I] * s[S_IR]
            # friction-parameter uncertainty: adaptive PI (43) and robust (44), per element of
            # Y(w) = [w, sgn(w), exp(-f_tau w^2) sgn(w), -f_s w^2 exp(-f_tau w^2) sgn(w)] (39)
            kp = p[P_K_P]
            lim = p[P_IP_MAX]
            acc = 0.0
            for k in range(4):
                if k == 0:
                    yn = w
                elif k == 1:
                    yn = sg
                elif k == 2:
                    yn = ex * sg
                else:
                    yn = -p[P_F_S] * w * w * ex * sg
                yr = yn * r
                u = 0.0
                if kp > 0.0:
                    s[S_IP + k] = _clip(s[S_IP + k] + yr * h, lim)
                    u = -kp * (s[S_IP + k] + yr)
                rho = p[P_RHO_P1 + k]
                if rho > 0.0:
                    u -= rho * _sat(yr / p[P_EPS_P1 + k])
                acc += yn * u
            tau += acc
            # non-parametric uncertainty (42)
            if p[P_RHO_F] > 0.0:
                tau -= p[P_RHO_F] * _sat(r / p[P_EPS_F])
            # coupling of the lower joints (45)-(46), own r only
            if p[P_NL] > 0.0:
                s[S_IC] = _clip(s[S_IC] + r * h, p[P_IC_MAX])
                kr = p[P_K2] * r
                u = -(p[P_K2I] * s[S_IC] + kr)
                u -= p[P_RHO_D1] * _sat(kr / p[P_EPS_D1]) + p[P_RHO_D2] * _sat(kr / p[P_EPS_D2])
                tau += p[P_NL] * u
        tau = _clip(tau, p[P_TAU_MAX])
        s[S_TAU_CMD] = tau
    return tau


def _state_attr(i: int, doc: str) -> property:
    return property(lambda self: self._s.item(i), doc=doc)


class JointController:
    """The controller of one joint (docs/model.md section 7); state is explicit and per instance.

    Parameters
    ----------
    params
        Gains, filters and nominal model, validated here. Default :class:`ControllerParams()`.

    Notes
    -----
    :meth:`step` is called once per sample ``params.h`` with the sensors sampled at ``t_k``; it
    returns ``tau_cmd_k``, to be held over ``[t_k, t_k+1]`` (docs/measurements.md section 2).
    After a call the attributes ``q_fb, e, e_dot, r, w, tau_lp, tau_ff, tau_cmd`` hold that
    sample's internal signals. The law itself is the compiled kernel ``_law`` on the float64 arrays
    ``_p`` (parameters) and ``_s`` (state).
    """

    __slots__ = ("p", "_p", "_s")

    q_fb = _state_attr(S_Q_FB, "fed-back angle of the last sample (rad)")
    e = _state_attr(S_E, "position error q_fb - q_d (rad)")
    e_dot = _state_attr(S_E_DOT, "its filtered derivative (rad/s)")
    r = _state_attr(S_R, "r = e_dot + lam e of (38) (rad/s)")
    w = _state_attr(S_W, "filtered motor speed in joint units (rad/s)")
    tau_lp = _state_attr(S_TAU_LP, "low-passed torque estimate (Nm, link side)")
    tau_ff = _state_attr(S_TAU_FF, "the torque feed-forward's tau_lp, low-passed again (Nm, "
                         "link side)")
    tau_cmd = _state_attr(S_TAU_CMD, "last command (Nm, motor)")

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.p = (params or ControllerParams()).validate()
        self._p = _param_array(self.p)
        self._s = np.zeros(_N_S)
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample (filters empty, integrals zero)."""
        self._s[:] = 0.0
        self._s[S_FIRST] = 1.0

    def warm_up(self) -> None:
        """Compile the kernel now (or load it from numba's cache, about 0.6 s, against 3 s cold)
        with one sample on a copy of the state: the FMU calls this at the end of its
        initialization so that a host's first communication step, and its timing, do not
        include the compilation (as the plant's ``PlantStepper.warm_up``)."""
        _law(self._p, self._s.copy(), 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def fed_back_angle(self, theta_meas: float, q_meas: float, tau_lp: float) -> float:
        """The joint angle the law feeds back (see the module doc, ``feedback``)."""
        return _fed_back(self._p, theta_meas, q_meas, tau_lp)

    def friction(self, w: float) -> float:
        """Nominal friction ``f_hat(w)`` of docs/model.md section 3 (motor shaft, Nm)."""
        return _friction(self._p, w)

    def step(
        self,
        theta_meas: float,
        q_meas: float,
        tau_hat: float,
        q_d: float,
        q_d_dot: float,
        q_d_ddot: float,
        n: int = 1,
    ) -> float:
        """One sample of the law: sensors and reference at ``t_k`` -> ``tau_cmd_k`` (Nm, motor).

        Parameters
        ----------
        theta_meas, q_meas
            Motor encoder (rad, motor shaft) and link encoder (rad) at ``t_k``.
        tau_hat
            Estimated flexspline torque (Nm, link side), e.g. the RARKF output
            (docs/model.md section 6).
        q_d, q_d_dot, q_d_ddot
            Desired link angle, speed and acceleration at ``t_k``.
        n
            Samples to run on these inputs held (a communication step of ``n`` sample
            periods); the attributes then hold the last one's signals.

        Returns
        -------
        float
            Motor torque command, clipped to ``+-tau_max``.
        """
        return _law(self._p, self._s, n, theta_meas, q_meas, tau_hat, q_d, q_d_dot, q_d_ddot)


def ultimate_bound(params: ControllerParams, delta0: float = 0.0) -> float:
    """Ultimate bound on ``|r|`` from the Lyapunov argument of paper eqs. (49)-(51).

    Derivation (rigid joint, motor inertia ``J = I_m gamma`` known, as the paper assumes). With
    the law of this module the motor equation ``J theta_ddot / gamma = tau - f - tau_f / gamma``
    becomes ``J (r_dot + lam r) = -K r + sum_n c_n (d_n + u_vn) + D`` with
    ``K = k_r + k_p |Y|^2 + (i - 1) k2 >= k_r``: each robust compensator ``u_vn = -rho_n
    sat(c_n r / eps_n)`` faces an uncertainty ``|d_n| <= rho_n`` (what it is sized for) on its own
    signal ``c_n r`` (``c_n = Y_n, 1, k2``), and ``D`` is what no compensator covers (torque
    estimate error over gamma, the kinematic-error acceleration, sampling), ``|D| <= delta0``.
    With ``V = J r^2 / 2`` (49), each term obeys ``c_n r (d_n + u_vn) <= rho_n eps_n / 4`` (its
    maximum, inside the boundary layer, at ``c_n r = eps_n / 2``), so

        V_dot <= -(J lam + k_r) r^2 + delta0 |r| + sum_n rho_n eps_n / 4,

    negative as soon as ``|r| > r_b`` with

        r_b = delta0 / (2 K0) + sqrt(delta0^2 / (4 K0^2) + sum_n rho_n eps_n / (4 K0)),
        K0 = J lam + k_r.

    With ``delta0 = 0`` this is the paper's (51), ``|r| >= sqrt(sum rho_n eps_n / (4 K0))``.
    ``r`` is the controller's own ``r`` (of the fed-back angle).

    Parameters
    ----------
    params
        The controller's parameters (robust kind).
    delta0
        Bound of the uncovered uncertainty ``D`` (Nm, motor shaft).

    Returns
    -------
    float
        ``r_b`` in rad/s.
    """
    p = params
    nl = p.joint - 1
    k0 = p.I_m * p.gamma * p.lam + p.k_r
    rho_eps = (
        p.rho_p1 * p.eps_p1
        + p.rho_p2 * p.eps_p2
        + p.rho_p3 * p.eps_p3
        + p.rho_p4 * p.eps_p4
        + p.rho_f * p.eps_f
        + nl * (p.rho_D1 * p.eps_D1 + p.rho_D2 * p.eps_D2)
    )
    b = delta0 / (2.0 * k0)
    return b + math.sqrt(b * b + rho_eps / (4.0 * k0))
