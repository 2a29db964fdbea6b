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
output ``tau_meas`` is always eq. (13) on the raw encoders (also for method 5). All state is
plain Python floats.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mrm_cosim.estimator.core import (
    adapt_log_omega,
    descend_log_omega,
    gain_sensitivity,
    kf_predict,
    lowpass_design,
    lowpass_init,
    rarkf_update,
    rls_ke_update,
    rw_process_var,
    torsion_noise_var,
)
from mrm_cosim.estimator.params import EstimatorParams
from mrm_cosim.plant.compliance import phi_inv, phi_inv_d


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
    k : int
        Number of samples processed.
    """

    def __init__(self, params: EstimatorParams | None = None, **changes: Any) -> None:
        p = params if params is not None else EstimatorParams()
        if changes:
            p = p.replace(**changes)
        self.params = p.validate()
        self.method = int(p.method)
        self._g = float(p.gamma)
        self._c = (float(p.gamma), float(p.k_f0), float(p.c_f), float(p.k_w0), float(p.c_w))
        self._h = float(p.h_s)
        self._robust = bool(p.robust) and self.method in (3, 4, 5)
        # measurement noise from the data sheet (docs/model.md 6.1): the ripple is noise unless
        # method 5 compensates it
        self._vt = torsion_noise_var(
            float(p.N_m), float(p.N_l), self._g, float(p.A_ke), ripple=self.method != 5
        )
        # its quantization part: the error of the ripple-compensated measurement against which
        # methods 2-4 judge their own error (docs/model.md 6.1)
        self._vq = torsion_noise_var(float(p.N_m), float(p.N_l), self._g, 0.0, ripple=False)
        self._descend = self.method != 5
        self._rho = float(p.rho)
        self._beta_min = float(p.beta_min)
        # eq. (31) on the current: sigma (1/A) = sigma_tau (1/N.m) times the link-side torque
        # per ampere, gamma K_t, so that one default fits any drive; AREKF: beta = beta_min
        self._sigma = (
            0.0 if self.method == 3 else float(p.sigma_tau) * self._g * float(p.K_t)
        )
        # the current's own noise (Gaussian + ADC step) does not count as load
        self._i_noise = 2.0 * math.sqrt(float(p.sigma_i) ** 2 + float(p.lsb_i) ** 2 / 12.0)
        self._rate = self._h / float(p.T_adapt)
        self._target = float(p.nis_target5)
        self._lw0 = math.log(2.0 * math.pi * float(p.f_init))
        self._lw_lo = math.log(2.0 * math.pi * float(p.f_min))
        self._lw_hi = math.log(2.0 * math.pi * min(float(p.f_max), 0.25 / self._h))
        self._lw0 = min(max(self._lw0, self._lw_lo), self._lw_hi)
        self._coef = (
            lowpass_design(float(p.omega), float(p.zeta), float(p.h_s))
            if self.method == 1
            else (0.0, 0.0, 0.0, 0.0, 0.0)
        )
        # e_ke = A sin(2 theta + phi) = Ac sin(2 theta) + As cos(2 theta)
        self._Ac = float(p.A_ke) * math.cos(float(p.phi_ke))
        self._As = float(p.A_ke) * math.sin(float(p.phi_ke))
        self._adapt = bool(p.ke_adapt)
        self._lam = float(p.ke_lambda)
        self._p0 = float(p.ke_p0)
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample."""
        self.k = 0
        self.x = 0.0
        self.P = 0.0
        self.V = 0.0
        self.sbar = 0.0
        self.psi = self.m_r = self.m_psi = 0.0
        self.log_omega = self._lw0
        self.z1 = 0.0
        self.z2 = 0.0
        self.ke_a = 0.0
        self.ke_b = 0.0
        self.ke_P = [self._p0, 0.0, self._p0]
        self._s = self._cc = self._d0 = 0.0
        self._tm = 0.0  # previous tau_meas (Newton start)
        self._ty = 0.0  # previous compensated measurement (method 5)
        self.tau_hat = 0.0
        self.tau_meas = 0.0
        self.mode = 0

    def measurement(self, theta_meas: float, q_meas: float) -> float:
        """``tau_meas`` of eq. (13) for these encoders, without changing the state."""
        g, k_f0, c_f, k_w0, c_w = self._c
        return phi_inv(theta_meas / g - q_meas, g, k_f0, c_f, k_w0, c_w, 1.0, 0.0, self._tm)

    def step(self, theta_meas: float, q_meas: float, current: float) -> tuple[float, float, int]:
        """Process one sample.

        Parameters
        ----------
        theta_meas : float
            Motor encoder, rad (motor shaft).
        q_meas : float
            Link encoder, rad.
        current : float
            Measured motor current, A (used by the RARKF's ``beta_k``, eq. (31)).

        Returns
        -------
        tau_hat : float
            Torque estimate, N.m (link side).
        tau_meas : float
            Eq. (13) on the raw encoders, N.m.
        robust_mode : int
            1 if the AREKF/RARKF took its robust branch this sample, else 0.
        """
        g, k_f0, c_f, k_w0, c_w = self._c
        d = theta_meas / g - q_meas
        tm, comp, _ = phi_inv_d(d, g, k_f0, c_f, k_w0, c_w, 1.0, 0.0, self._tm)
        self._tm = tm
        m = self.method
        first = self.k == 0
        self.k += 1
        mode = 0
        if m == 0:
            out = tm
        elif m == 1:
            if first:
                self.z1, self.z2 = lowpass_init(tm, self._coef)
            b0, b1, b2, a1, a2 = self._coef
            out = b0 * tm + self.z1
            self.z1 = b1 * tm - a1 * out + self.z2
            self.z2 = b2 * tm - a2 * out
        else:
            if m == 5:
                y, comp = self._compensated(theta_meas, d, first)
            else:
                y = tm
            # the measurement variance at this torque, from the sensor specifications
            V = self._vt / (comp * comp)
            self.V = V
            if first:
                self.x, self.P, self.sbar = y, V, 0.0
                self.psi = self.m_r = self.m_psi = 0.0
            else:
                h = self._h
                xp, Pp = kf_predict(self.x, self.P, rw_process_var(self.log_omega, V, h))
                e = y - xp
                if not self._descend:
                    # method 5: white quantization only, the innovation's variance is matched
                    self.log_omega = adapt_log_omega(
                        self.log_omega, e * e / (Pp + V), self._rate, self._target,
                        self._lw_lo, self._lw_hi,
                    )
                a = abs(current) - self._i_noise
                self.x, self.P, self.sbar, mode = rarkf_update(
                    xp, Pp, y, self.sbar, a if a > 0.0 else 0.0, V, self._rho, self._sigma,
                    self._robust, self._beta_min,
                )
                if self._descend:
                    # methods 2-4 (docs/model.md 6.1): descend the mean-square error. Its
                    # reference is the measurement with the data-sheet ripple added back
                    # (linearised, the ripple is 1e-4 rad): that one errs by the quantization
                    # only, so the ripple, which is not white, cannot pass for torque
                    r = self.x - (
                        y + (self._Ac * math.sin(2.0 * theta_meas)
                             + self._As * math.cos(2.0 * theta_meas)) / comp
                    )
                    K = self.P / V  # the gain just used, robust branch included
                    dK = gain_sensitivity(K)
                    self.psi = (1.0 - K) * self.psi + dK * e
                    rate = self._rate
                    self.m_r += rate * (r * r - self.m_r)
                    self.m_psi += rate * (self.psi * self.psi - self.m_psi)
                    # -(x - y_c) psi - K' V_q: the quantization y_c shares with y correlates
                    # with x through this sample's gain, K' V_q of the product's mean
                    self.log_omega = descend_log_omega(
                        self.log_omega, -(r * self.psi + dK * self._vq / (comp * comp)),
                        self.m_r, self.m_psi, rate, self._lw_lo, self._lw_hi,
                    )
            out = self.x
        self.tau_hat, self.tau_meas, self.mode = out, tm, mode
        return out, tm, mode

    def _compensated(self, theta: float, d: float, first: bool) -> tuple[float, float]:
        """Method 5: torque of the torsion with the kinematic-error model added back, and the
        compliance there."""
        g, k_f0, c_f, k_w0, c_w = self._c
        s = math.sin(2.0 * theta)
        c = math.cos(2.0 * theta)
        d0 = d + self._Ac * s + self._As * c
        if self._adapt and not first:
            P = self.ke_P
            self.ke_a, self.ke_b, P[0], P[1], P[2] = rls_ke_update(
                self.ke_a,
                self.ke_b,
                P[0],
                P[1],
                P[2],
                s - self._s,
                c - self._cc,
                self._d0 - d0,
                self._lam,
            )
        self._s, self._cc, self._d0 = s, c, d0
        y, comp, _ = phi_inv_d(
            d0 + self.ke_a * s + self.ke_b * c, g, k_f0, c_f, k_w0, c_w, 1.0, 0.0, self._ty
        )
        self._ty = y
        return y, comp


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
        Per sample; identical to calling :meth:`TorqueEstimator.step` in a loop (it is that
        loop, on plain floats, so that offline and per-step results agree to the bit).
    """
    if method is not None:
        changes["method"] = int(method)
    est = TorqueEstimator(params, **changes)
    th = np.asarray(theta_meas, dtype=float).tolist()
    qq = np.asarray(q_meas, dtype=float).tolist()
    ii = np.asarray(current, dtype=float).tolist()
    if not len(th) == len(qq) == len(ii):
        raise ValueError("theta_meas, q_meas and current must have the same length")
    n = len(th)
    tau_hat = np.empty(n)
    tau_m = np.empty(n)
    mode = np.empty(n, dtype=np.int8)
    step = est.step
    for k in range(n):
        tau_hat[k], tau_m[k], mode[k] = step(th[k], qq[k], ii[k])
    return tau_hat, tau_m, mode
