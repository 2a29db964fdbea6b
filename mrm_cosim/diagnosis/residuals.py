"""Equation-error residuals of the dual-encoder arm (MODEL.md section 4), per cause.

With the encoders smoothed and differentiated without phase lag (Savitzky-Golay), every sample
gives the state ``x`` and the accelerations ``a`` of MODEL.md's ``A(q) x_ddot = F``. The force
residual of a model is ``R = A(q) a - F(x, tau_m)`` (the model's own kernel computes ``F``):

* rows 1-2, **link side**: transmitted torque minus link dynamics and gravity (Nm);
* rows 3-4, **motor side**: motor torque minus rotor inertia, friction and the transmitted
  torque's reaction (Nm, motor shaft);
* rows 5-6, **current**: measured current minus ``clip(tau_cmd) / K_t`` (A).

A transmission error shows in both the link and the motor rows (in the ratio ``-1/gamma``), a
motor-side one only in the motor rows, a link-side one only in the link rows. The residuals are
smoothed once more by the same zero-phase filter, which is linear, so regressors smoothed alike
stay exact for effects linear in their parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.signal import savgol_filter

from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import _index as K
from mrm_cosim.plant.dynamics import link_terms, motor_torque, rhs, transmission
from mrm_cosim.plant.effects import dahl_rate

#: Savitzky-Golay window (samples) and order of the encoder derivatives. Order 3 left a
#: systematic residual of 1e-2 Nm on the link rows of noise-free nominal data (its bias on the
#: 11-23 Hz link mode); order 4 leaves 1.5e-3 Nm, below the encoders' noise (1.5e-2 Nm).
SG_WINDOW = 21
SG_ORDER = 4
#: window of the second, residual smoothing (samples)
SMOOTH_WINDOW = 41
CHANNELS = ("link_1", "link_2", "motor_1", "motor_2", "current_1", "current_2")


@dataclass
class Signals:
    """Smoothed state and accelerations estimated from the encoders (N samples)."""

    t: np.ndarray
    x: np.ndarray  # N x 10 (z = 0)
    acc: np.ndarray  # N x 4: q1_dd, q2_dd, th1_dd, th2_dd
    tau_cmd: np.ndarray  # N x 2, aligned with the samples (mean of the two held values)
    current: np.ndarray  # N x 2
    tau_cmd_raw: np.ndarray  # N x 2 as in the file
    h: float


def estimate_signals(data: dict[str, np.ndarray], window: int | None = None) -> Signals:
    """Positions, speeds and accelerations from the quantized encoders, without phase lag."""
    window = window or SG_WINDOW
    t = np.asarray(data["time"], dtype=float)
    h = float(t[1] - t[0])
    n = len(t)
    if n < 3 * window:
        raise ValueError(f"the file has {n} samples; at least {3 * window} are needed")
    x = np.zeros((n, 10))
    acc = np.zeros((n, 4))
    cols = ("q_meas_1", "q_meas_2", "theta_meas_1", "theta_meas_2")
    for i, c in enumerate(cols):
        y = np.asarray(data[c], dtype=float)
        x[:, i] = savgol_filter(y, window, SG_ORDER, mode="interp")
        x[:, 4 + i] = savgol_filter(y, window, SG_ORDER, deriv=1, delta=h, mode="interp")
        acc[:, i] = savgol_filter(y, window, SG_ORDER, deriv=2, delta=h, mode="interp")
    raw = np.column_stack([data["tau_cmd_1"], data["tau_cmd_2"]]).astype(float)
    # row k's torque acts over [t_k, t_k+1): the torque "at" t_k is the mean of the two
    tau = raw.copy()
    tau[1:] = 0.5 * (raw[1:] + raw[:-1])
    cur = np.column_stack([data["current_1"], data["current_2"]]).astype(float)
    return Signals(t=t, x=x, acc=acc, tau_cmd=tau, current=cur, tau_cmd_raw=raw, h=h)


@nb.njit(cache=True)
def _dahl_states(x: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    """Integrate the hysteresis states along the measured torsion (zero if the model has none)."""
    n = x.shape[0]
    z = np.zeros((n, 2))
    for j in range(2):
        tau_h = p[K.P_hyst_tau_1 + j]
        if tau_h <= 0.0:
            continue
        k_h = p[K.P_hyst_k_1 + j]
        zj = 0.0
        for k in range(n):
            z[k, j] = zj
            _, _, de, _ = transmission(x[k], p, j, 0.0)
            v = x[k, 6 + j] * (1.0 / p[K.P_gamma] + de) - x[k, 4 + j]
            # exact for a rate held over the sample: the Dahl state relaxes exponentially
            r = dahl_rate(zj, v, tau_h, k_h)
            lam = k_h * abs(v) / tau_h
            if lam * h > 1e-9:
                zinf = tau_h * (1.0 if v > 0 else -1.0)
                zj = zinf + (zj - zinf) * np.exp(-lam * h)
            else:
                zj += r * h
    return z


@nb.njit(cache=True)
def _force_residual(x: np.ndarray, acc: np.ndarray, tau_cmd: np.ndarray, t: np.ndarray,
                    p: np.ndarray) -> np.ndarray:
    n = x.shape[0]
    out = np.empty((n, 4))
    dx = np.empty(10)
    hint = np.zeros(2)
    im1 = p[K.P_I_m] * p[K.P_motor_inertia_scale_1]
    im2 = p[K.P_I_m] * p[K.P_motor_inertia_scale_2]
    for k in range(n):
        xk = x[k]
        tm = motor_torque(tau_cmd[k], p)
        rhs(t[k], xk, tm, p, dx, hint)
        m11, m12, m22, _, _, _, _ = link_terms(xk[1], xk[4], xk[5], xk[0], p)
        e0 = acc[k, 0] - dx[4]
        e1 = acc[k, 1] - dx[5]
        e2 = acc[k, 2] - dx[6]
        e3 = acc[k, 3] - dx[7]
        # R = A(q) (a_meas - a_model), A as in MODEL.md section 4
        out[k, 0] = (m11 + im2) * e0 + m12 * e1 + im2 * e3
        out[k, 1] = m12 * e0 + m22 * e1
        out[k, 2] = im1 * e2
        out[k, 3] = im2 * (e0 + e3)
    return out


def smooth(y: np.ndarray, window: int = SMOOTH_WINDOW) -> np.ndarray:
    """The zero-phase smoothing applied alike to residuals and regressors."""
    return savgol_filter(y, window, 2, axis=0, mode="interp")


def residuals(sig: Signals, arm: ArmParams, effects: Effects | None = None,
              smooth_window: int | None = SMOOTH_WINDOW) -> np.ndarray:
    """Residual channels (N x 6, order :data:`CHANNELS`) of the model ``(arm, effects)``."""
    p = pack(arm, effects or Effects())
    x = sig.x.copy()
    x[:, 8:10] = _dahl_states(x, p, sig.h)
    r = np.empty((len(sig.t), 6))
    r[:, :4] = _force_residual(x, sig.acc, np.ascontiguousarray(sig.tau_cmd), sig.t, p)
    tc = np.clip(sig.tau_cmd_raw, -arm.tau_max, arm.tau_max)
    r[:, 4:6] = sig.current - tc / arm.K_t
    if smooth_window:
        r = smooth(r, smooth_window)
    return r


def model_torque(sig: Signals, arm: ArmParams, effects: Effects | None = None) -> np.ndarray:
    """Flexspline torque the model infers from the measured torsion (N x 2)."""
    p = pack(arm, effects or Effects())
    x = sig.x.copy()
    x[:, 8:10] = _dahl_states(x, p, sig.h)
    return np.array([[transmission(xk, p, j, 0.0)[0] for j in range(2)] for xk in x])


def noise_level(data: dict[str, np.ndarray], arm: ArmParams, effects: Effects | None = None,
                idx: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """Per-channel standard deviation of the residuals that sensor noise alone causes.

    The smoothed encoder signals are quantized again (with a random offset of their own, so
    that the pattern is a new one) and a current with the sensor's noise is drawn; the
    difference between the residuals of these pseudo-measurements and of their noise-free
    originals is a sample of pure sensor noise through the whole residual pipeline. Unlike a
    scale taken from the residuals themselves, it does not grow with a missing effect (a
    periodic one, cogging or kinematic error, varies as fast as the noise does).
    """
    rng = np.random.default_rng(seed)
    sig = estimate_signals(data)
    clean = dict(data)
    noisy = dict(data)
    steps = {"theta_meas": 2 * np.pi / arm.N_m, "q_meas": 2 * np.pi / arm.N_l}
    for j in (1, 2):
        for stem, col in (("q_meas", j - 1), ("theta_meas", j + 1)):
            x = sig.x[:, col]
            d = steps[stem]
            clean[f"{stem}_{j}"] = x
            off = rng.uniform(-0.5, 0.5) * d
            noisy[f"{stem}_{j}"] = d * np.round((x + off) / d) - off
        tc = np.clip(np.asarray(data[f"tau_cmd_{j}"], float), -arm.tau_max, arm.tau_max)
        clean[f"current_{j}"] = tc / arm.K_t
        n = rng.standard_normal(len(tc)) * arm.sigma_i
        noisy[f"current_{j}"] = arm.lsb_i * np.round((tc / arm.K_t + n) / arm.lsb_i)
    r_clean = residuals(estimate_signals(clean), arm, effects)
    r_noisy = residuals(estimate_signals(noisy), arm, effects)
    dr = r_noisy - r_clean
    if idx is not None:
        dr = dr[idx]
    s = dr.std(axis=0)
    s[s == 0] = 1.0
    return s
