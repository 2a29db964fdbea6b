"""Functional core of the torque estimators: pure functions on floats.

Every filter is written as ``predict``/``update`` functions that take the state and return the
new state (the style of filterpy), so that the per-joint object of
:mod:`mrm_cosim.estimator.estimator` only holds the state and the FMU adapter only copies
values. Equation numbers ``(n)`` are the paper's, as used in ``docs/model.md``.
No FMI import here. The per-sample functions are numba-compiled (``HOT`` options of
:mod:`mrm_cosim.plant._jit`): the estimator's per-sample kernel calls them, and they stay
callable from Python (issue 13: as plain Python floats a sample cost about 10 us).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrm_cosim.plant._jit import HOT
from mrm_cosim.plant.compliance import phi_inv, phi_inv_np

# --------------------------------------------------------------------------------------------
# Measurement, eq. (13)


def torsion_meas(theta_meas: float, q_meas: float, gamma: float) -> float:
    """Torsion seen by the dual encoders, eq. (6): ``theta_meas / gamma - q_meas`` (rad, link)."""
    return theta_meas / gamma - q_meas


def tau_meas(
    theta_meas: float,
    q_meas: float,
    gamma: float,
    k_f0: float,
    c_f: float,
    k_w0: float,
    c_w: float,
    guess: float = 0.0,
) -> float:
    """Joint torque from the two encoders, eq. (13), with the FULL inverse compliance.

    Parameters
    ----------
    theta_meas, q_meas : float
        Motor encoder (rad, motor shaft) and link encoder (rad).
    gamma, k_f0, c_f, k_w0, c_w : float
        Compliance of docs/model.md section 2 (eqs. (8)-(12)).
    guess : float
        A nearby solution (e.g. the previous sample's value) to shorten the Newton iteration;
        0 for none. It changes the result only in the last bits.

    Returns
    -------
    float
        ``tau_meas = phi^-1(dtheta_meas)`` (N.m, link side), ``dtheta_meas`` from eq. (6).

    Notes
    -----
    The wave-generator torque inside ``phi`` is taken self-consistently as ``tau / gamma``
    (docs/model.md section 2), so ``phi^-1`` is exact: this equals the paper's closed form (13)
    evaluated with ``tau_w`` known exactly, and, unlike (13), has no ``tan`` singularity (the
    flexspline law is continued linearly beyond ``tau_L``).
    """
    return phi_inv(theta_meas / gamma - q_meas, gamma, k_f0, c_f, k_w0, c_w, 1.0, 0.0, guess)


def tau_meas_np(
    theta_meas: np.ndarray,
    q_meas: np.ndarray,
    gamma: float,
    k_f0: float,
    c_f: float,
    k_w0: float,
    c_w: float,
) -> np.ndarray:
    """Vectorized :func:`tau_meas` (eq. (13)) for arrays of encoder readings."""
    d = np.asarray(theta_meas, dtype=float) / gamma - np.asarray(q_meas, dtype=float)
    return phi_inv_np(d, gamma, k_f0, c_f, k_w0, c_w)


def ke_model(theta: float, A_ke: float, phi_ke: float) -> float:
    """Kinematic error ``e_ke = A_ke sin(2 theta + phi_ke)`` (rad), docs/model.md section 2.5."""
    return A_ke * math.sin(2.0 * theta + phi_ke)


# --------------------------------------------------------------------------------------------
# Kalman filter, AREKF and RARKF, docs/model.md section 6, eqs. (14)-(33)


@nb.njit(**HOT)
def beta(current: float, sigma: float, floor: float = 1.0) -> float:
    """Redundancy factor, eq. (31): ``beta_k = (sigma i_k)^2`` if that exceeds ``floor``, else
    ``floor`` (the paper's floor is 1; the estimator's is ``EstimatorParams.beta_min``).

    ``sigma = 0`` gives ``beta = floor`` always: the AREKF of the paper's ref. [10].
    """
    b = (sigma * current) ** 2
    return b if b > floor else floor


# --------------------------------------------------------------------------------------------
# Noise model from the sensor specifications and adaptation, docs/model.md section 6.1


def torsion_noise_var(N_m: float, N_l: float, gamma: float, A_ke: float, ripple: bool) -> float:
    """Variance (rad^2, link side) of the encoder torsion's error, eq. (6) against the truth.

    ``Delta^2 / 12`` of each encoder's quantization step (``Delta_m = 2 pi / N_m`` on the motor
    shaft, brought to the link side by ``1 / gamma``; ``Delta_l = 2 pi / N_l``), independent, plus
    the kinematic-error ripple ``A_ke^2 / 2`` (the variance of ``A_ke sin(2 theta + phi)``) when
    it is not compensated (``ripple``). Through the compliance map this is the measurement
    variance: :func:`meas_var`.
    """
    d_m = 2.0 * math.pi / N_m / gamma
    d_l = 2.0 * math.pi / N_l
    v = (d_m * d_m + d_l * d_l) / 12.0
    return v + 0.5 * A_ke * A_ke if ripple else v


@nb.njit(**HOT)
def meas_var(var_torsion: float, compliance: float) -> float:
    """Measurement variance of ``tau_meas`` (N.m^2): a torsion error ``dtheta`` maps to a torque
    error ``dtheta / phi'(tau)`` (the local stiffness), so ``V = var_torsion / phi'(tau)^2``
    with ``phi'`` at the current torque (``phi_inv_d`` returns it with the inversion)."""
    return var_torsion / (compliance * compliance)


@nb.njit(**HOT)
def rw_process_var(log_omega: float, V: float, h: float) -> float:
    """Process-noise variance per sample ``W = (omega h)^2 V`` of the torque random walk whose
    steady-state Kalman filter has the corner ``omega`` (rad/s): for ``W << V`` its gain is
    ``K = sqrt(W / V) = omega h``, a first-order low-pass at ``omega``. Adapting ``omega``
    (on a log scale) adapts ``W`` relative to the spec-derived ``V``."""
    wh = math.exp(log_omega) * h
    return wh * wh * V


@nb.njit(**HOT)
def adapt_log_omega(
    log_omega: float, nis: float, rate: float, target: float, lo: float, hi: float
) -> float:
    """One step of the rule that adapts the bandwidth of method 5 (docs/model.md 6.1).

    ``log omega += rate (min(nis, 9 target) - target)``, clipped to ``[lo, hi]``: a
    stochastic-approximation rule that drives the mean of the statistic ``nis`` to ``target``,
    i.e. an exponential forgetting average with time constant ``h / rate``. ``nis`` is the
    normalised innovation squared ``e^2 / S`` (method 5: covariance matching; methods 2-4
    descend the error instead, :func:`descend_log_omega`). Values above target (a lagging
    filter) raise the bandwidth, below it (a filter that follows the noise) lower it. The clip
    at ``9 target`` (3 sigma) keeps one outlier from moving the bandwidth by more than
    ``8 rate target``.
    """
    n = nis if nis < 9.0 * target else 9.0 * target
    lw = log_omega + rate * (n - target)
    return lo if lw < lo else hi if lw > hi else lw


#: the normalised gradient sample of :func:`descend_log_omega` is clipped at this many of its
#: standard deviations, so that one outlier moves the bandwidth by at most ``3 rate``
GRAD_CLIP = 3.0


@nb.njit(**HOT)
def gain_sensitivity(K: float) -> float:
    """``dK / d ln omega`` of the random walk's steady-state Kalman gain (docs/model.md 6.1).

    With ``q = W / V = (omega h)^2`` (:func:`rw_process_var`) the steady-state gain solves
    ``K^2 = q (1 - K)``, so ``dK / dq = (1 - K) / (2 K + q)`` and, with ``dq / d ln omega = 2 q``,
    ``dK / d ln omega = 2 K (1 - K) / (2 - K)`` (``K`` for ``K << 1``, 0 at ``K = 1``).
    """
    return 2.0 * K * (1.0 - K) / (2.0 - K)


@nb.njit(**HOT)
def descend_log_omega(
    log_omega: float, g: float, m_r: float, m_psi: float, rate: float, lo: float, hi: float
) -> float:
    """One step of the rule that adapts the bandwidth of methods 2-4 (docs/model.md 6.1):
    stochastic gradient descent of the estimate's mean-square error in ``ln omega``.

    Parameters
    ----------
    log_omega : float
        The bandwidth ``ln(omega / (rad/s))``.
    g : float
        A sample of minus half the gradient, ``-((x - y_c) psi + K' V_q)``: ``x`` the
        estimate, ``y_c`` the measurement with the data-sheet ripple added back (its error is
        the quantization, variance ``V_q``), ``psi = dx / d ln omega``, ``K'`` of
        :func:`gain_sensitivity`.
    m_r, m_psi : float
        Running means of ``(x - y_c)^2`` and ``psi^2``: ``g / sqrt(m_r m_psi)`` is a
        correlation, scale-free, so that one ``rate`` fits any torque and noise level.
    rate, lo, hi : float
        Step per sample ``h / T_adapt`` and the clip of ``ln omega``.

    Returns
    -------
    float
        ``ln omega + rate clip(g / sqrt(m_r m_psi), +-GRAD_CLIP)``, clipped to ``[lo, hi]``
        (unchanged while the means are still zero).
    """
    den = m_r * m_psi
    if den <= 0.0:
        return log_omega
    z = g / math.sqrt(den)
    z = GRAD_CLIP if z > GRAD_CLIP else -GRAD_CLIP if z < -GRAD_CLIP else z
    lw = log_omega + rate * z
    return lo if lw < lo else hi if lw > hi else lw


@nb.njit(**HOT)
def kf_predict(x: float, P: float, W: float) -> tuple[float, float]:
    """Predict of the random-walk model ``F(k, x) = x``: ``x- = x``, ``P- = P + W``."""
    return x, P + W


@nb.njit(**HOT)
def kf_update(x_prior: float, P_prior: float, y: float, V: float) -> tuple[float, float]:
    """Standard Kalman update with measurement ``y = x + v``, ``var v = V``.

    Returns ``(x, P)`` with ``K = P- / (P- + V)``, ``x = x- + K e``, ``P = P- V / (P- + V)``.
    """
    K = P_prior / (P_prior + V)
    return x_prior + K * (y - x_prior), P_prior * V / (P_prior + V)


@nb.njit(**HOT)
def rarkf_update(
    x_prior: float,
    P_prior: float,
    y: float,
    sbar: float,
    current: float,
    V: float,
    rho: float,
    sigma: float,
    robust: bool = True,
    beta_min: float = 1.0,
) -> tuple[float, float, float, int]:
    """RARKF update, exactly docs/model.md section 6.

    Parameters
    ----------
    x_prior, P_prior : float
        Prediction from :func:`kf_predict`.
    y : float
        Measurement ``tau_meas`` (eq. (13)).
    sbar : float
        Observed innovation variance of the previous sample, ``Sbar_(k-1)``.
    current : float
        Motor current ``i_k`` (A), for ``beta_k`` (eq. (31)).
    V, rho, sigma : float
        Measurement variance, forgetting factor, redundancy scale (``sigma = 0``: AREKF).
    robust : bool
        False: the robust branch is never taken, which is the standard Kalman filter.
    beta_min : float
        Floor of ``beta_k`` (eq. (31) has 1).

    Returns
    -------
    x, P, sbar, mode : float, float, float, int
        ``mode`` is 1 where the robust branch was taken.

    Notes
    -----
    ::

        e = y - x-,  S = P- + V,  Sbar_k = (rho Sbar_(k-1) + e^2) / (rho + 1)
        robust if Sbar_k > beta_k S:  Sigma = P- / f_beta,  f_beta = beta_k S / Sbar_k
        else:                         Sigma = P-
        K = Sigma / (Sigma + V),  x = x- + K e,  P = Sigma V / (Sigma + V)
    """
    e = y - x_prior
    S = P_prior + V
    sbar = (rho * sbar + e * e) / (rho + 1.0)
    b = (sigma * current) ** 2
    if b <= beta_min:
        b = beta_min
    if robust and sbar > b * S:
        sig = P_prior / (b * S / sbar)
        mode = 1
    else:
        sig = P_prior
        mode = 0
    K = sig / (sig + V)
    return x_prior + K * e, sig * V / (sig + V), sbar, mode


# --------------------------------------------------------------------------------------------
# Second-order low-pass filter (the paper's baseline)


def lowpass_design(omega: float, zeta: float, h: float) -> tuple[float, float, float, float, float]:
    """Discretize ``omega^2 / (s^2 + 2 zeta omega s + omega^2)`` with python-control (ZOH).

    Returns
    -------
    b0, b1, b2, a1, a2 : float
        ``H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`` (``b0 = 0`` for ZOH).

    Notes
    -----
    ``control.sample_system(..., method="zoh")``: the discrete filter is EXACT at the sample
    instants for an input held constant over each sample (a step, or the sampled measurement
    as the hold sees it), so its step response equals ``control.step_response`` of the
    continuous design at ``t = k h`` to rounding (tests check 1e-9). For a smooth input the
    error against the continuous filter is that of the hold: a delay of ``h / 2`` (0.5 ms);
    there is no frequency warping (Tustin would warp ``omega`` by ``(omega h)^2 / 12`` and
    miss the step response at the samples by ``O(omega h)``).
    """
    import control

    sysd = control.sample_system(
        control.tf([omega * omega], [1.0, 2.0 * zeta * omega, omega * omega]), h, method="zoh"
    )
    num, den = control.tfdata(sysd)
    num = [float(v) for v in np.atleast_1d(np.squeeze(num))]
    den = [float(v) for v in np.atleast_1d(np.squeeze(den))]
    num = [0.0] * (3 - len(num)) + num
    a0 = den[0]
    return num[0] / a0, num[1] / a0, num[2] / a0, den[1] / a0, den[2] / a0


@nb.njit(**HOT)
def lowpass_init(y0: float, coef: tuple[float, float, float, float, float]) -> tuple[float, float]:
    """State of the direct-form-II-transposed filter at rest with constant input ``y0``."""
    b0, b1, b2, a1, a2 = coef
    g = (b0 + b1 + b2) / (1.0 + a1 + a2)  # DC gain (1 up to rounding)
    out = g * y0
    return out - b0 * y0, b2 * y0 - a2 * out


@nb.njit(**HOT)
def lowpass_step(
    u: float, z1: float, z2: float, coef: tuple[float, float, float, float, float]
) -> tuple[float, float, float]:
    """One sample of the biquad (direct form II transposed). Returns ``(y, z1, z2)``."""
    b0, b1, b2, a1, a2 = coef
    y = b0 * u + z1
    return y, b1 * u - a1 * y + z2, b2 * u - a2 * y


# --------------------------------------------------------------------------------------------
# Method 5: recursive least squares on the kinematic-error ripple

#: an RLS update needs this much regressor change ``|d(sin 2theta, cos 2theta)|^2`` (the motor
#: moved at least about 2 encoder counts in the sample); below it the sample carries no
#: information and forgetting alone would wind the covariance up
RLS_MIN_EXCITATION = 1e-6


@nb.njit(**HOT)
def rls_ke_update(
    a: float,
    b: float,
    P11: float,
    P12: float,
    P22: float,
    u1: float,
    u2: float,
    z: float,
    lam: float,
) -> tuple[float, float, float, float, float]:
    """Recursive least squares with forgetting for ``z = a u1 + b u2 + noise``.

    Used by method 5 on the first difference of the compensated torsion: with
    ``d0 = theta/gamma - q + e_ke_model(theta)`` and a residual ripple ``a sin 2theta +
    b cos 2theta``, the true torsion ``d0 + a s + b c`` changes little from one sample to the
    next (the torque is slow at 1 kHz), so ``-(d0_k - d0_(k-1)) = a (s_k - s_(k-1)) +
    b (c_k - c_(k-1)) + noise``. Differencing removes the unknown torque entirely, so the
    estimate is unbiased whatever the filter does (no feedback from the torque estimate).

    Returns ``(a, b, P11, P12, P22)`` (``P`` symmetric 2x2, normalised by the noise variance).
    """
    if u1 * u1 + u2 * u2 <= RLS_MIN_EXCITATION:
        return a, b, P11, P12, P22
    p1 = P11 * u1 + P12 * u2
    p2 = P12 * u1 + P22 * u2
    den = lam + u1 * p1 + u2 * p2
    g1 = p1 / den
    g2 = p2 / den
    r = z - (a * u1 + b * u2)
    return (
        a + g1 * r,
        b + g2 * r,
        (P11 - g1 * p1) / lam,
        (P12 - g1 * p2) / lam,
        (P22 - g2 * p2) / lam,
    )
