"""Decentralized joint controller: the robust law of docs/model.md section 7 and a PD baseline.

One :class:`JointController` per joint, local signals only (its two encoders, its torque
estimate ``tau_hat``, its desired trajectory). Plain Python floats, no numpy in the hot path: a
call costs about 10 us (``benchmarks/tracking.py`` prints the median).

The law (paper eqs. (36)-(48), docs/model.md section 7), in motor-shaft Nm::

    e = q - q_d,  r = e_dot + lam e,  a = q_d_ddot - 2 lam e_dot - lam^2 e               (38)
    tau = tau_lp / gamma + f_hat(w) + I_m gamma a - k_r r - k_i int r dt - m_v w_dot     (41)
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

Signals: ``tau_lp`` is ``tau_hat`` through a first-order low-pass at ``f_tau_lp``; angles are
differentiated by backward difference and a first-order low-pass at ``f_v``. The fed-back angle
``q`` is, by ``feedback``:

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

from mrm_cosim.controller.params import (
    FEEDBACK_CORRECTED,
    FEEDBACK_LINK,
    KIND_PD,
    ControllerParams,
)

_ATAN3 = math.atan(3.0)


def phi(tau: float, gamma: float, k_f0: float, c_f: float, k_w0: float, c_w: float) -> float:
    """Link-side torsion of a transmitted torque, docs/model.md section 2 / paper eq. (12).

    Plain-Python copy of :func:`mrm_cosim.plant.compliance.phi` (no numba in the controller);
    ``tests/test_controller.py`` checks that both agree.
    """
    a = abs(tau)
    tau_l = 3.0 / c_f
    if a <= tau_l:
        pf = math.atan(c_f * a) / (c_f * k_f0)
    else:
        pf = _ATAN3 / (c_f * k_f0) + (a - tau_l) / (10.0 * k_f0)
    pw = -math.expm1(-c_w * a / gamma) / (c_w * k_w0)
    v = pf + pw / gamma
    return v if tau >= 0.0 else -v


def _sat(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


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
    After a call the attributes ``q_fb, e, e_dot, r, w, tau_lp`` hold that sample's internal
    signals.
    """

    __slots__ = (
        "p",
        "e",
        "e_dot",
        "r",
        "w",
        "q_fb",
        "tau_lp",
        "_first",
        "_q_prev",
        "_th_prev",
        "_v",
        "_wf",
        "_ip",
        "_ic",
        "_a_tau",
        "_a_v",
        "_j",
        "_nl",
        "_kd",
        "_kp",
        "_ip_max",
        "_ic_max",
        "tau_cmd",
        "_a_a",
        "_acc",
        "_w_prev",
        "_ir",
        "_ir_max",
    )

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.p = (params or ControllerParams()).validate()
        p = self.p
        self._a_tau = -math.expm1(-2.0 * math.pi * p.f_tau_lp * p.h)
        self._a_v = -math.expm1(-2.0 * math.pi * p.f_v * p.h)
        self._a_a = -math.expm1(-2.0 * math.pi * p.f_a * p.h)
        self._j = p.I_m * p.gamma
        self._nl = p.joint - 1
        k = p.k_r + self._nl * p.k2
        self._kd = 2.0 * self._j * p.lam + k
        self._kp = self._j * p.lam * p.lam + p.lam * k
        self._ip_max = p.adapt_max / p.k_p if p.k_p > 0.0 else 0.0
        self._ic_max = p.adapt_max / p.k2i if p.k2i > 0.0 else 0.0
        self._ir_max = p.adapt_max / p.k_i if p.k_i > 0.0 else 0.0
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample (filters empty, integrals zero)."""
        self._first = True
        self._q_prev = self._th_prev = self._v = self._wf = 0.0
        self._ip = [0.0, 0.0, 0.0, 0.0]
        self._ic = self._ir = self._acc = self._w_prev = 0.0
        self.e = self.e_dot = self.r = self.w = self.q_fb = self.tau_lp = self.tau_cmd = 0.0

    def fed_back_angle(self, theta_meas: float, q_meas: float, tau_lp: float) -> float:
        """The joint angle the law feeds back (see the module doc, ``feedback``)."""
        p = self.p
        fb = p.feedback
        if fb == FEEDBACK_LINK:
            return q_meas
        q = theta_meas / p.gamma
        if fb == FEEDBACK_CORRECTED:
            q += p.A_ke * math.sin(2.0 * theta_meas + p.phi_ke)
            q -= phi(tau_lp, p.gamma, p.k_f0, p.c_f, p.k_w0, p.c_w)
        return q

    def friction(self, w: float) -> float:
        """Nominal friction ``f_hat(w)`` of docs/model.md section 3 (motor shaft, Nm)."""
        p = self.p
        return (p.f_c + p.f_s * math.exp(-p.f_tau * w * w)) * math.tanh(w / p.eps_w) + p.b * w

    def step(
        self,
        theta_meas: float,
        q_meas: float,
        tau_hat: float,
        q_d: float,
        q_d_dot: float,
        q_d_ddot: float,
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

        Returns
        -------
        float
            Motor torque command, clipped to ``+-tau_max``.
        """
        p = self.p
        h = p.h
        if self._first:
            self._first = False
            self.tau_lp = tau_hat
            q = self.fed_back_angle(theta_meas, q_meas, tau_hat)
            self._q_prev = q
            self._th_prev = theta_meas
        else:
            self.tau_lp += self._a_tau * (tau_hat - self.tau_lp)
            q = self.fed_back_angle(theta_meas, q_meas, self.tau_lp)
        av = self._a_v
        self._v += av * ((q - self._q_prev) / h - self._v)
        self._wf += av * ((theta_meas - self._th_prev) / (h * p.gamma) - self._wf)
        self._q_prev = q
        self._th_prev = theta_meas
        w = self._wf
        self._acc += self._a_a * ((w - self._w_prev) / h - self._acc)
        self._w_prev = w
        lam = p.lam
        e = q - q_d
        e_dot = self._v - q_d_dot
        r = e_dot + lam * e
        self.q_fb, self.e, self.e_dot, self.r, self.w = q, e, e_dot, r, w

        if p.kind == KIND_PD:
            tau = -self._kd * e_dot - self._kp * e
        else:
            a = q_d_ddot - 2.0 * lam * e_dot - lam * lam * e
            sg = math.tanh(w / p.eps_w)
            ex = math.exp(-p.f_tau * w * w)
            y0, y1, y2, y3 = w, sg, ex * sg, -p.f_s * w * w * ex * sg
            fric = (p.f_c + p.f_s * ex) * sg + p.b * w
            tau = self.tau_lp / p.gamma + fric + self._j * a - p.k_r * r - p.m_v * self._acc
            if p.k_i > 0.0:
                v = self._ir + r * h
                lim = self._ir_max
                self._ir = lim if v > lim else (-lim if v < -lim else v)
                tau -= p.k_i * self._ir
            # friction-parameter uncertainty: adaptive PI (43) and robust (44), per element
            ip = self._ip
            kp = p.k_p
            lim = self._ip_max
            s = 0.0
            for n, (yn, rho, eps) in enumerate(
                (
                    (y0, p.rho_p1, p.eps_p1),
                    (y1, p.rho_p2, p.eps_p2),
                    (y2, p.rho_p3, p.eps_p3),
                    (y3, p.rho_p4, p.eps_p4),
                )
            ):
                yr = yn * r
                u = 0.0
                if kp > 0.0:
                    v = ip[n] + yr * h
                    ip[n] = lim if v > lim else (-lim if v < -lim else v)
                    u = -kp * (ip[n] + yr)
                if rho > 0.0:
                    u -= rho * _sat(yr / eps)
                s += yn * u
            tau += s
            # non-parametric uncertainty (42)
            if p.rho_f > 0.0:
                tau -= p.rho_f * _sat(r / p.eps_f)
            # coupling of the lower joints (45)-(46), own r only
            if self._nl > 0:
                v = self._ic + r * h
                lim = self._ic_max
                self._ic = lim if v > lim else (-lim if v < -lim else v)
                kr = p.k2 * r
                u = -(p.k2i * self._ic + kr)
                u -= p.rho_D1 * _sat(kr / p.eps_D1) + p.rho_D2 * _sat(kr / p.eps_D2)
                tau += self._nl * u
        tm = p.tau_max
        tau = tm if tau > tm else (-tm if tau < -tm else tau)
        self.tau_cmd = tau
        return tau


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
