"""Equation-error residuals of the dual-encoder arm (docs/model.md section 4), per cause.

With the encoders smoothed and differentiated without phase lag (Savitzky-Golay), every sample
gives the state ``x`` and the accelerations ``a`` of docs/model.md's ``A(q) x_ddot = F``. The force
residual of a model is ``R = A(q) a - F(x, tau_m)`` (the model's own kernel computes ``F``):

* rows 1-2, **link side**: transmitted torque minus link dynamics and gravity (Nm);
* rows 3-4, **motor side**: motor torque minus rotor inertia, friction and the transmitted
  torque's reaction (Nm, motor shaft);
* rows 5-6, **current**: measured current minus ``clip(tau_cmd) / K_t`` (A).

A transmission error shows in both the link and the motor rows (in the ratio ``-1/gamma``), a
motor-side one only in the motor rows, a link-side one only in the link rows. The residuals are
smoothed once more by the same zero-phase filter, which is linear, so regressors smoothed alike
stay exact for effects linear in their parameters.

``improve`` uses the motor rows in a reversal-aware form (``speed_band``,
:func:`band_motor_rows`): near a reversal the encoder speed cannot resolve the friction's sign
switch, and the plain residual holds artefacts there even for the true model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.signal import savgol_filter

from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import _index as K
from mrm_cosim.plant.dynamics import link_terms, motor_torque, rhs, transmission
from mrm_cosim.plant.effects import dahl_rate, friction_total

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
        # R = A(q) (a_meas - a_model), A as in docs/model.md section 4
        out[k, 0] = (m11 + im2) * e0 + m12 * e1 + im2 * e3
        out[k, 1] = m12 * e0 + m22 * e1
        out[k, 2] = im1 * e2
        out[k, 3] = im2 * (e0 + e3)
    return out


def smooth(y: np.ndarray, window: int = SMOOTH_WINDOW) -> np.ndarray:
    """The zero-phase smoothing applied alike to residuals and regressors."""
    return savgol_filter(y, window, 2, axis=0, mode="interp")


def residuals(sig: Signals, arm: ArmParams, effects: Effects | None = None,
              smooth_window: int | None = SMOOTH_WINDOW, speed_band: float = 0.0,
              at: np.ndarray | None = None) -> np.ndarray:
    """Residual channels (N x 6, order :data:`CHANNELS`) of the model ``(arm, effects)``.

    ``speed_band`` > 0 (rad/s of ``w``, smoothed residuals only) filters the motor rows
    consistently with the acceleration estimate and treats the friction's sign as unknown where
    ``|w|`` is below it: see :func:`band_motor_rows`. ``at`` (sample indices at least a window
    from the ends, smoothed residuals only) returns those rows only, smoothed there only.
    """
    p = pack(arm, effects or Effects())
    x = sig.x.copy()
    x[:, 8:10] = _dahl_states(x, p, sig.h)
    r = np.empty((len(sig.t), 6))
    r[:, :4] = _force_residual(x, sig.acc, np.ascontiguousarray(sig.tau_cmd), sig.t, p)
    tc = np.clip(sig.tau_cmd_raw, -arm.tau_max, arm.tau_max)
    r[:, 4:6] = sig.current - tc / arm.K_t
    if not smooth_window:
        return r
    n = len(sig.t)
    if at is None:
        rs = smooth(r, smooth_window)
    else:
        rs = _sparse_filter(n, at, _sg_kernel(smooth_window)) @ r
    if speed_band > 0:
        im = p[K.P_I_m] * np.array([p[K.P_motor_inertia_scale_1],
                                    p[K.P_motor_inertia_scale_2]])
        inertial = np.column_stack([im[0] * sig.acc[:, 2],
                                    im[1] * (sig.acc[:, 0] + sig.acc[:, 3])])
        rs[:, 2:4] = band_motor_rows(sig, p, r[:, 2:4], inertial, speed_band, smooth_window,
                                     at)
    return rs


def _sg_kernel(window: int) -> np.ndarray:
    from scipy.signal import savgol_coeffs

    return savgol_coeffs(window, 2)


def _accel_kernel() -> np.ndarray:
    """The kernel ``K`` with ``a_SG = K * a`` (sample accelerations): the Savitzky-Golay second
    derivative filter divided by the second difference (exact, its coefficients have zero sum
    and zero first moment)."""
    from scipy.signal import savgol_coeffs

    c = savgol_coeffs(SG_WINDOW, SG_ORDER, deriv=2, delta=1.0, use="dot")
    k, _ = np.polydiv(c, [1.0, -2.0, 1.0])
    return k


def _hann(window: int) -> np.ndarray:
    hw = np.hanning(window + 2)[1:-1]
    return hw / hw.sum()


_SPARSE_CACHE: dict = {}


def _sparse_filter(n: int, at: np.ndarray, kernel: np.ndarray):
    """Sparse (len(at) x n) matrix of the symmetric ``kernel`` centred on the samples ``at``."""
    from scipy.sparse import csr_matrix

    key = (n, at.tobytes(), kernel.tobytes())
    m = _SPARSE_CACHE.get(key)
    if m is None:
        half = len(kernel) // 2
        rows = np.repeat(np.arange(len(at)), len(kernel))
        cols = (at[:, None] + np.arange(-half, half + 1)[None, :]).ravel()
        if cols.min() < 0 or cols.max() >= n:
            raise ValueError("samples closer to the ends than half a smoothing window")
        m = csr_matrix((np.tile(kernel, len(at)), (rows, cols)), shape=(len(at), n))
        if len(_SPARSE_CACHE) > 16:
            _SPARSE_CACHE.clear()
        _SPARSE_CACHE[key] = m
    return m


def _filt(y: np.ndarray, k: np.ndarray) -> np.ndarray:
    return np.column_stack([np.convolve(y[:, j], k, mode="same") for j in range(y.shape[1])])


#: speed resolution of :func:`band_motor_rows` (rad/s of ``w``): below it the sign of the
#: estimated speed, and so the friction's, is taken as unknown. Half the friction's own
#: smoothing ``eps_w``; chosen on synthetic Stribeck data (seeds 0-2, improve's split) as the
#: value that leaves the true model with the least residual beyond the sensor noise relative
#: to the nominal model's: with unquantized encoders the true model then leaves 1e-3 to 3e-3
#: of the noise variance in the motor rows (0.5-1.7 times the noise without the band).
SPEED_BAND = 0.001
_BAND_POINTS = 5


@nb.njit(cache=True)
def _friction_at(w: float, q: float, t: float, p: np.ndarray, j: int) -> float:
    return friction_total(w, q, t, p, K.P_gamma, K.P_EFFECTS + j, K.EFFECT_STRIDE)


@nb.njit(cache=True)
def _friction_band(x: np.ndarray, t: np.ndarray, p: np.ndarray, u: float, npts: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least and greatest model friction over ``w +- u`` where ``|w| < u`` (else the value at
    ``w``) per sample and joint, and the value at ``w``."""
    n = x.shape[0]
    lo = np.empty((n, 2))
    hi = np.empty((n, 2))
    f0 = np.empty((n, 2))
    g = p[K.P_gamma]
    for k in range(n):
        for j in range(2):
            w0 = x[k, 6 + j] / g
            f0[k, j] = _friction_at(w0, x[k, j], t[k], p, j)
            lo[k, j] = f0[k, j]
            hi[k, j] = f0[k, j]
            if abs(w0) >= u:
                continue
            # only where the sign of w is not resolved
            for i in range(npts):
                f = _friction_at(w0 - u + 2.0 * u * i / (npts - 1), x[k, j], t[k], p, j)
                lo[k, j] = min(lo[k, j], f)
                hi[k, j] = max(hi[k, j], f)
    return lo, hi, f0


def band_motor_rows(sig: Signals, p: np.ndarray, r_motor: np.ndarray, inertial: np.ndarray,
                    u: float, window: int = SMOOTH_WINDOW, at: np.ndarray | None = None
                    ) -> np.ndarray:
    """Smoothed motor-row residuals, filtered consistently and with the speed known to ``+-u``.

    The motor row is ``R = I a - F``; ``I a`` comes from the Savitzky-Golay acceleration, which
    is the true acceleration filtered by a kernel ``K`` (:func:`_accel_kernel`), while ``F`` is
    evaluated sample by sample. Where ``F`` jumps -- friction switching sign at a reversal, a
    motor breaking away -- the two disagree over the filter's span even for the true model.
    The consistent residual is ``I a - K * F``. With ``f_req = K * (F + f) - I a``, the friction
    that the measured motion requires, it is ``K * f - f_req``.

    Near a reversal the speed estimate cannot resolve the friction's sign switch nor a motor
    that sticks, so the model predicts there any friction between its least and greatest over
    ``w +- u``, not its value at the estimated ``w``. The residual is the distance of (smoothed)
    ``f_req`` from that (filtered, smoothed) interval: zero where the model can explain the
    motion, the consistent residual where the speed is resolved (the interval shrinks to a
    point). A model whose friction is too small at low speed (a missing Stribeck excess) still
    leaves ``f_req`` beyond the interval.

    The smoothing here is a Hann window as long as :func:`smooth`'s: a positive kernel keeps a
    value that lies inside its interval at every sample inside the smoothed interval (the
    Savitzky-Golay smoother's negative lobes do not). On unquantized synthetic encoders the true
    model's residual is then zero to 1e-3 of the noise level; with the SG smoother it was not.
    """
    x = np.ascontiguousarray(sig.x)
    lo, hi, f0 = _friction_band(x, sig.t, p, u, _BAND_POINTS)
    hw = _hann(window)
    both = np.convolve(_accel_kernel(), hw)  # K, then the Hann window
    if at is None:
        def sm(y):
            return _filt(y, hw)

        def sm2(y):
            return _filt(y, both)
    else:
        n = len(sig.t)
        m_h, m_b = _sparse_filter(n, at, hw), _sparse_filter(n, at, both)

        def sm(y):
            return m_h @ y

        def sm2(y):
            return m_b @ y
    fr = sm2(inertial - r_motor + f0) - sm(inertial)
    return np.clip(fr, sm2(lo), sm2(hi)) - fr


def model_torque(sig: Signals, arm: ArmParams, effects: Effects | None = None) -> np.ndarray:
    """Flexspline torque the model infers from the measured torsion (N x 2)."""
    p = pack(arm, effects or Effects())
    x = sig.x.copy()
    x[:, 8:10] = _dahl_states(x, p, sig.h)
    return np.array([[transmission(xk, p, j, 0.0)[0] for j in range(2)] for xk in x])


def noise_level(data: dict[str, np.ndarray], arm: ArmParams, effects: Effects | None = None,
                idx: np.ndarray | None = None, seed: int = 0, realizations: int = 1,
                speed_band: float = 0.0) -> np.ndarray:
    """Per-channel standard deviation of the residuals that sensor noise alone causes.

    The smoothed encoder signals are quantized again (with a random offset of their own, so
    that the pattern is a new one) and a current with the sensor's noise is drawn; the
    difference between the residuals of these pseudo-measurements and of their noise-free
    originals is a sample of pure sensor noise through the whole residual pipeline. Unlike a
    scale taken from the residuals themselves, it does not grow with a missing effect (a
    periodic one, cogging or kinematic error, varies as fast as the noise does).

    One offset gives a rough level: the quantization error of a slow signal is set by the
    offset (on nominal data one realization gave 0.6-1.6 times the link rows' true noise
    variance); ``realizations`` > 1 averages the variance over that many offsets and draws.
    ``speed_band`` is passed to :func:`residuals`.
    """
    rng = np.random.default_rng(seed)
    sig = estimate_signals(data)
    clean = dict(data)
    steps = {"theta_meas": 2 * np.pi / arm.N_m, "q_meas": 2 * np.pi / arm.N_l}
    for j in (1, 2):
        for stem, col in (("q_meas", j - 1), ("theta_meas", j + 1)):
            clean[f"{stem}_{j}"] = sig.x[:, col]
        tc = np.clip(np.asarray(data[f"tau_cmd_{j}"], float), -arm.tau_max, arm.tau_max)
        clean[f"current_{j}"] = tc / arm.K_t
    at = idx if idx is not None and speed_band > 0 else None
    r_clean = residuals(estimate_signals(clean), arm, effects, speed_band=speed_band, at=at)
    var = np.zeros(6)
    for _ in range(max(1, int(realizations))):
        noisy = dict(data)
        for j in (1, 2):
            for stem, col in (("q_meas", j - 1), ("theta_meas", j + 1)):
                x = sig.x[:, col]
                d = steps[stem]
                off = rng.uniform(-0.5, 0.5) * d
                noisy[f"{stem}_{j}"] = d * np.round((x + off) / d) - off
            tc = clean[f"current_{j}"]
            n = rng.standard_normal(len(tc)) * arm.sigma_i
            noisy[f"current_{j}"] = arm.lsb_i * np.round((tc + n) / arm.lsb_i)
        r_noisy = residuals(estimate_signals(noisy), arm, effects, speed_band=speed_band, at=at)
        dr = r_noisy - r_clean
        if idx is not None and at is None:
            dr = dr[idx]
        var += dr.var(axis=0)
    s = np.sqrt(var / max(1, int(realizations)))
    s[s == 0] = 1.0
    return s
