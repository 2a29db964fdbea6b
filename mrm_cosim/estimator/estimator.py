"""Per-joint torque estimator: one object, one interface, six methods (docs/model.md sections 2, 6).

``TorqueEstimator(params).step(theta_meas, q_meas, current) -> (tau_hat, tau_meas, mode)``
runs one sample; :func:`estimate` runs a whole record. Methods (``EstimatorParams.method``):

0. unfiltered: ``tau_hat = tau_meas`` of eq. (13);
1. second-order low-pass ``omega^2 / (s^2 + 2 zeta omega s + omega^2)``, ZOH-discretized;
2. Kalman filter, random walk ``x = tau_f``: measurement variance ``V_k`` from the sensor
   specifications at the current torque, process variance ``W_k`` adapted on line by
   stochastic gradient descent of the estimate's mean-square error, the error judged against
   the measurement with the data-sheet ripple added back (whose error is the quantization
   alone), while the filter itself runs on eq. (13) (docs/model.md section 6.1);
3. AREKF: the RARKF with ``beta = beta_min`` (its ref. [10]);
4. RARKF as docs/model.md section 6 (``beta_k`` from the current, eq. (31)) on that Kalman
   filter: with ``robust = 0`` methods 3 and 4 are method 2 exactly;
5. the project's method: the kinematic-error ripple ``e_ke(theta) = A_ke sin(2 theta +
   phi_ke)`` (2 cycles per motor revolution, docs/model.md section 2) is added back to the encoder
   torsion before the inversion (its coefficients optionally refined on line by recursive
   least squares on the differenced torsion, ``ke_adapt = 1``), and the compensated
   measurement, whose error is then essentially encoder quantization (``V_k`` without the
   ripple), is filtered by the same RARKF.

Every filter starts at its first measurement (``x = tau_meas_0``, ``P = V_0``, low-pass at rest
there, ``Sbar = 0``, bandwidth ``f_init``), so the first output equals ``tau_meas_0``. The
output ``tau_meas`` is always eq. (13) on the raw encoders (also for method 5). A sample is
one numba kernel on float64 arrays of parameters and state.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.estimator.core import (
    adapt_log_omega,
    descend_log_omega,
    gain_sensitivity,
    kf_predict,
    lowpass_design,
    lowpass_init,
    lowpass_step,
    meas_var,
    rarkf_update,
    rls_ke_update,
    rw_process_var,
    torsion_noise_var,
)
from mrm_cosim.estimator.params import EstimatorParams
from mrm_cosim.plant._jit import HOT
from mrm_cosim.plant.compliance import phi_inv, phi_inv_d

# One sample is one compiled kernel (``_step``) on float64 arrays of parameters and state, laid
# out by the indices below: a call passes two arrays and the three inputs and allocates nothing.

#: parameter array: method, compliance, sample period, then the constants :class:`TorqueEstimator`
#: derives from the data sheet (noise variances, adaptation, low-pass and ripple coefficients)
(P_METHOD, P_GAMMA, P_K_F0, P_C_F, P_K_W0, P_C_W, P_H, P_ROBUST, P_VT, P_VQ, P_DESCEND,
 P_RHO, P_BETA_MIN, P_SIGMA, P_I_NOISE, P_RATE, P_TARGET, P_LW_LO, P_LW_HI, P_B0, P_B1, P_B2,
 P_A1, P_A2, P_AC, P_AS, P_ADAPT, P_LAM) = range(28)
_N_P = 28

#: state array (the attributes of :class:`TorqueEstimator`; ``S_S, S_C, S_D0`` are method 5's
#: previous regressors and compensated torsion, ``S_TM, S_TY`` the previous inversions, the
#: Newton starts of the next)
(S_K, S_X, S_P, S_V, S_SBAR, S_PSI, S_M_R, S_M_PSI, S_LOG_OMEGA, S_Z1, S_Z2, S_KE_A, S_KE_B,
 S_KE_P11, S_KE_P12, S_KE_P22, S_S, S_C, S_D0, S_TM, S_TY, S_TAU_HAT, S_TAU_MEAS,
 S_MODE) = range(24)
_N_S = 24


@nb.njit(**HOT)
def _compensated(p: np.ndarray, s: np.ndarray, theta: float, d: float,
                 first: bool) -> tuple[float, float]:
    """Method 5: torque of the torsion with the kinematic-error model added back, and the
    compliance there (the ripple's coefficients refined by RLS when ``P_ADAPT``)."""
    sn = math.sin(2.0 * theta)
    cs = math.cos(2.0 * theta)
    d0 = d + p[P_AC] * sn + p[P_AS] * cs
    if p[P_ADAPT] != 0.0 and not first:
        s[S_KE_A], s[S_KE_B], s[S_KE_P11], s[S_KE_P12], s[S_KE_P22] = rls_ke_update(
            s[S_KE_A], s[S_KE_B], s[S_KE_P11], s[S_KE_P12], s[S_KE_P22],
            sn - s[S_S], cs - s[S_C], s[S_D0] - d0, p[P_LAM],
        )
    s[S_S] = sn
    s[S_C] = cs
    s[S_D0] = d0
    y, comp, _ = phi_inv_d(d0 + s[S_KE_A] * sn + s[S_KE_B] * cs, p[P_GAMMA], p[P_K_F0],
                           p[P_C_F], p[P_K_W0], p[P_C_W], 1.0, 0.0, s[S_TY])
    s[S_TY] = y
    return y, comp


@nb.njit(**HOT)
def _sample(p: np.ndarray, s: np.ndarray, theta_meas: float, q_meas: float,
            current: float) -> None:
    """One sample of :meth:`TorqueEstimator.step` (the module doc's methods) on the state."""
    g = p[P_GAMMA]
    d = theta_meas / g - q_meas
    tm, comp, _ = phi_inv_d(d, g, p[P_K_F0], p[P_C_F], p[P_K_W0], p[P_C_W], 1.0, 0.0, s[S_TM])
    s[S_TM] = tm
    m = int(p[P_METHOD])
    first = s[S_K] == 0.0
    s[S_K] += 1.0
    mode = 0
    if m == 0:
        out = tm
    elif m == 1:
        coef = (p[P_B0], p[P_B1], p[P_B2], p[P_A1], p[P_A2])
        if first:
            s[S_Z1], s[S_Z2] = lowpass_init(tm, coef)
        out, s[S_Z1], s[S_Z2] = lowpass_step(tm, s[S_Z1], s[S_Z2], coef)
    else:
        if m == 5:
            y, comp = _compensated(p, s, theta_meas, d, first)
        else:
            y = tm
        # the measurement variance at this torque, from the sensor specifications
        V = meas_var(p[P_VT], comp)
        s[S_V] = V
        if first:
            s[S_X] = y
            s[S_P] = V
            s[S_SBAR] = 0.0
            s[S_PSI] = s[S_M_R] = s[S_M_PSI] = 0.0
        else:
            h = p[P_H]
            descend = p[P_DESCEND] != 0.0
            rate = p[P_RATE]
            xp, Pp = kf_predict(s[S_X], s[S_P], rw_process_var(s[S_LOG_OMEGA], V, h))
            e = y - xp
            if not descend:
                # method 5: white quantization only, the innovation's variance is matched
                s[S_LOG_OMEGA] = adapt_log_omega(
                    s[S_LOG_OMEGA], e * e / (Pp + V), rate, p[P_TARGET], p[P_LW_LO],
                    p[P_LW_HI],
                )
            a = abs(current) - p[P_I_NOISE]
            s[S_X], s[S_P], s[S_SBAR], mode = rarkf_update(
                xp, Pp, y, s[S_SBAR], a if a > 0.0 else 0.0, V, p[P_RHO], p[P_SIGMA],
                p[P_ROBUST] != 0.0, p[P_BETA_MIN],
            )
            if descend:
                # methods 2-4 (docs/model.md 6.1): descend the mean-square error. Its
                # reference is the measurement with the data-sheet ripple added back
                # (linearised, the ripple is 1e-4 rad): that one errs by the quantization
                # only, so the ripple, which is not white, cannot pass for torque
                r = s[S_X] - (
                    y + (p[P_AC] * math.sin(2.0 * theta_meas)
                         + p[P_AS] * math.cos(2.0 * theta_meas)) / comp
                )
                K = s[S_P] / V  # the gain just used, robust branch included
                dK = gain_sensitivity(K)
                s[S_PSI] = (1.0 - K) * s[S_PSI] + dK * e
                s[S_M_R] += rate * (r * r - s[S_M_R])
                s[S_M_PSI] += rate * (s[S_PSI] * s[S_PSI] - s[S_M_PSI])
                # -(x - y_c) psi - K' V_q: the quantization y_c shares with y correlates
                # with x through this sample's gain, K' V_q of the product's mean
                s[S_LOG_OMEGA] = descend_log_omega(
                    s[S_LOG_OMEGA], -(r * s[S_PSI] + dK * p[P_VQ] / (comp * comp)),
                    s[S_M_R], s[S_M_PSI], rate, p[P_LW_LO], p[P_LW_HI],
                )
        out = s[S_X]
    s[S_TAU_HAT] = out
    s[S_TAU_MEAS] = tm
    s[S_MODE] = mode


@nb.njit(**HOT)
def _step(p: np.ndarray, s: np.ndarray, n: int, theta_meas: float, q_meas: float,
          current: float) -> tuple[float, float, int]:
    """``n`` samples on held inputs; the last one's ``(tau_hat, tau_meas, mode)``."""
    for _ in range(n):
        _sample(p, s, theta_meas, q_meas, current)
    return s[S_TAU_HAT], s[S_TAU_MEAS], int(s[S_MODE])


@nb.njit(**HOT)
def _record(p: np.ndarray, s: np.ndarray, theta_meas: np.ndarray, q_meas: np.ndarray,
            current: np.ndarray, tau_hat: np.ndarray, tau_meas: np.ndarray,
            mode: np.ndarray) -> None:
    """:func:`_sample` over a record, the outputs into the arrays given (:func:`estimate`)."""
    for k in range(theta_meas.shape[0]):
        _sample(p, s, theta_meas[k], q_meas[k], current[k])
        tau_hat[k] = s[S_TAU_HAT]
        tau_meas[k] = s[S_TAU_MEAS]
        mode[k] = int(s[S_MODE])


def _state_attr(i: int, doc: str) -> property:
    return property(lambda self: self._s.item(i), doc=doc)


class TorqueEstimator:
    """Scalar torque estimator of one joint, with explicit state.

    Parameters
    ----------
    params : EstimatorParams, optional
        Validated on construction (``ParameterError`` names a bad field). Default: reference.
    **changes
        Field overrides applied to ``params``.

    Attributes
    ----------
    x, P, sbar : float
        Kalman/RARKF state (methods 2-5): estimate (N.m), its variance (N.m^2), observed
        innovation variance.
    log_omega : float
        Adapted bandwidth ``ln(omega / (rad/s))`` of the torque random walk (methods 2-5).
    psi, m_r, m_psi : float
        Methods 2-4: the sensitivity ``d x / d ln omega`` of the estimate to the bandwidth, and
        the running means of the squared error against the ripple-compensated measurement and
        of ``psi^2`` (:func:`~.core.descend_log_omega`).
    V : float
        Measurement variance of the last sample (N.m^2), from the sensor specifications.
    z1, z2 : float
        Low-pass state (method 1).
    ke_a, ke_b : float
        Method 5: residual ripple coefficients (rad) on ``sin 2theta``, ``cos 2theta``.
    ke_P : list of float
        Method 5: their covariance ``[P11, P12, P22]`` (a copy).
    k : int
        Number of samples processed.

    Notes
    -----
    The attributes are read-only views of the float64 state array ``_s`` that the compiled
    kernel ``_step`` updates (layout ``S_*``; parameters in ``_p``, layout ``P_*``).
    """

    x = _state_attr(S_X, "estimate (N.m)")
    P = _state_attr(S_P, "its variance (N.m^2)")
    V = _state_attr(S_V, "measurement variance of the last sample (N.m^2)")
    sbar = _state_attr(S_SBAR, "observed innovation variance")
    psi = _state_attr(S_PSI, "d x / d ln omega (methods 2-4)")
    m_r = _state_attr(S_M_R, "running mean of the squared error (methods 2-4)")
    m_psi = _state_attr(S_M_PSI, "running mean of psi^2 (methods 2-4)")
    log_omega = _state_attr(S_LOG_OMEGA, "adapted bandwidth ln(omega / (rad/s))")
    z1 = _state_attr(S_Z1, "low-pass state (method 1)")
    z2 = _state_attr(S_Z2, "low-pass state (method 1)")
    ke_a = _state_attr(S_KE_A, "residual ripple on sin 2theta (rad, method 5)")
    ke_b = _state_attr(S_KE_B, "residual ripple on cos 2theta (rad, method 5)")
    tau_hat = _state_attr(S_TAU_HAT, "last estimate (N.m)")
    tau_meas = _state_attr(S_TAU_MEAS, "last eq. (13) on the raw encoders (N.m)")
    _ty = _state_attr(S_TY, "last compensated measurement (N.m, method 5)")

    @property
    def k(self) -> int:
        return int(self._s[S_K])

    @property
    def mode(self) -> int:
        return int(self._s[S_MODE])

    @property
    def ke_P(self) -> list[float]:
        return self._s[S_KE_P11:S_KE_P22 + 1].tolist()

    def __init__(self, params: EstimatorParams | None = None, **changes: Any) -> None:
        p = params if params is not None else EstimatorParams()
        if changes:
            p = p.replace(**changes)
        self.params = p.validate()
        self.method = int(p.method)
        g = float(p.gamma)
        h = float(p.h_s)
        a = np.zeros(_N_P)
        a[P_METHOD] = self.method
        a[P_GAMMA], a[P_K_F0], a[P_C_F], a[P_K_W0], a[P_C_W] = (
            g, float(p.k_f0), float(p.c_f), float(p.k_w0), float(p.c_w))
        a[P_H] = h
        a[P_ROBUST] = bool(p.robust) and self.method in (3, 4, 5)
        # measurement noise from the data sheet (docs/model.md 6.1): the ripple is noise unless
        # method 5 compensates it
        a[P_VT] = torsion_noise_var(
            float(p.N_m), float(p.N_l), g, float(p.A_ke), ripple=self.method != 5
        )
        # its quantization part: the error of the ripple-compensated measurement against which
        # methods 2-4 judge their own error (docs/model.md 6.1)
        a[P_VQ] = torsion_noise_var(float(p.N_m), float(p.N_l), g, 0.0, ripple=False)
        a[P_DESCEND] = self.method != 5
        a[P_RHO] = float(p.rho)
        a[P_BETA_MIN] = float(p.beta_min)
        # eq. (31) on the current: sigma (1/A) = sigma_tau (1/N.m) times the link-side torque
        # per ampere, gamma K_t, so that one default fits any drive; AREKF: beta = beta_min
        a[P_SIGMA] = 0.0 if self.method == 3 else float(p.sigma_tau) * g * float(p.K_t)
        # the current's own noise (Gaussian + ADC step) does not count as load
        a[P_I_NOISE] = 2.0 * math.sqrt(float(p.sigma_i) ** 2 + float(p.lsb_i) ** 2 / 12.0)
        a[P_RATE] = h / float(p.T_adapt)
        a[P_TARGET] = float(p.nis_target5)
        lw0 = math.log(2.0 * math.pi * float(p.f_init))
        a[P_LW_LO] = math.log(2.0 * math.pi * float(p.f_min))
        a[P_LW_HI] = math.log(2.0 * math.pi * min(float(p.f_max), 0.25 / h))
        self._lw0 = min(max(lw0, a[P_LW_LO]), a[P_LW_HI])
        if self.method == 1:
            a[P_B0:P_A2 + 1] = lowpass_design(float(p.omega), float(p.zeta), h)
        # e_ke = A sin(2 theta + phi) = Ac sin(2 theta) + As cos(2 theta)
        a[P_AC] = float(p.A_ke) * math.cos(float(p.phi_ke))
        a[P_AS] = float(p.A_ke) * math.sin(float(p.phi_ke))
        a[P_ADAPT] = bool(p.ke_adapt)
        a[P_LAM] = float(p.ke_lambda)
        self._p0 = float(p.ke_p0)
        self._p = a
        self._s = np.zeros(_N_S)
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample."""
        s = self._s
        s[:] = 0.0
        s[S_LOG_OMEGA] = self._lw0
        s[S_KE_P11] = s[S_KE_P22] = self._p0

    def warm_up(self) -> None:
        """Compile the kernel now (or load it from numba's cache, about 0.6 s, against 6 s cold)
        with one sample on a copy of the state: the FMU calls this at the end of its
        initialization so that a host's first communication step, and its timing, do not
        include the compilation (as the plant's ``PlantStepper.warm_up``)."""
        _step(self._p, self._s.copy(), 1, 0.0, 0.0, 0.0)

    def measurement(self, theta_meas: float, q_meas: float) -> float:
        """``tau_meas`` of eq. (13) for these encoders, without changing the state."""
        a = self._p
        g = a[P_GAMMA]
        return phi_inv(theta_meas / g - q_meas, g, a[P_K_F0], a[P_C_F], a[P_K_W0], a[P_C_W],
                       1.0, 0.0, self._s[S_TM])

    def step(
        self, theta_meas: float, q_meas: float, current: float, n: int = 1
    ) -> tuple[float, float, int]:
        """Process one sample.

        Parameters
        ----------
        theta_meas : float
            Motor encoder, rad (motor shaft).
        q_meas : float
            Link encoder, rad.
        current : float
            Measured motor current, A (used by the RARKF's ``beta_k``, eq. (31)).
        n : int
            Samples to process with these inputs held (a communication step of ``n`` sample
            periods); the outputs are the last one's.

        Returns
        -------
        tau_hat : float
            Torque estimate, N.m (link side).
        tau_meas : float
            Eq. (13) on the raw encoders, N.m.
        robust_mode : int
            1 if the AREKF/RARKF took its robust branch this sample, else 0.
        """
        return _step(self._p, self._s, n, theta_meas, q_meas, current)


def estimate(
    method: int | None,
    theta_meas: np.ndarray,
    q_meas: np.ndarray,
    current: np.ndarray,
    params: EstimatorParams | None = None,
    **changes: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run one estimator over a record (offline use).

    Parameters
    ----------
    method : int or None
        Method id 0..5 (overrides ``params.method``; None keeps it).
    theta_meas, q_meas, current : array_like
        Samples of one joint's motor encoder (rad), link encoder (rad), current (A).
    params : EstimatorParams, optional
        Default: the reference values. ``**changes`` override fields.

    Returns
    -------
    tau_hat, tau_meas, robust_mode : ndarray
        Per sample; identical to calling :meth:`TorqueEstimator.step` in a loop (the loop runs
        in one compiled call of the same per-sample kernel, so that offline and per-step
        results agree to the bit).
    """
    if method is not None:
        changes["method"] = int(method)
    est = TorqueEstimator(params, **changes)
    th = np.ascontiguousarray(theta_meas, dtype=float).ravel()
    qq = np.ascontiguousarray(q_meas, dtype=float).ravel()
    ii = np.ascontiguousarray(current, dtype=float).ravel()
    if not len(th) == len(qq) == len(ii):
        raise ValueError("theta_meas, q_meas and current must have the same length")
    n = len(th)
    tau_hat = np.empty(n)
    tau_m = np.empty(n)
    mode = np.empty(n, dtype=np.int8)
    _record(est._p, est._s, th, qq, ii, tau_hat, tau_m, mode)
    return tau_hat, tau_m, mode
