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

from mrm_cosim.arm import Arm
from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import _index as K
from mrm_cosim.plant import chain
from mrm_cosim.plant.chain import (
    C_EFFECTS,
    HEAD,
    STRIDE,
    C_gamma,
    C_hyst_k,
    C_hyst_tau,
    C_I_m,
    C_motor_inertia_scale,
)
from mrm_cosim.plant.dynamics import link_terms, motor_torque, rhs, transmission
from mrm_cosim.plant.effects import dahl_rate, friction_total

#: Savitzky-Golay window (samples) and order of the encoder derivatives. Order 3 left a
#: systematic residual of 1e-2 Nm on the link rows of noise-free nominal data (its bias on the
#: 11-23 Hz link mode); order 4 leaves 1.5e-3 Nm, below the encoders' noise (1.5e-2 Nm).
SG_WINDOW = 21
SG_ORDER = 4
#: window of the second, residual smoothing (samples)
SMOOTH_WINDOW = 41


def channels(n: int) -> tuple[str, ...]:
    """The residual channels of an n-joint arm: link rows, motor rows, current rows."""
    return tuple(f"{kind}_{i}" for kind in ("link", "motor", "current")
                 for i in range(1, n + 1))


#: the channels of the reference 2-DOF arm
CHANNELS = channels(2)


def joint_count(data: dict[str, np.ndarray]) -> int:
    """Joints of a loaded measurement file (its ``q_meas_i`` columns, i = 1, 2, ...)."""
    n = 0
    while f"q_meas_{n + 1}" in data:
        n += 1
    return n


def modules(arm: ArmParams | Arm) -> list:
    """Each joint's module (an object with ``gamma``, ``tau_max``, ``K_t``, ``N_m``, ...):
    the joints of an :class:`~mrm_cosim.arm.Arm`, the one module of ``ArmParams`` twice."""
    return list(arm.joints) if isinstance(arm, Arm) else [arm, arm]


@dataclass
class Signals:
    """Smoothed state and accelerations estimated from the encoders (N samples, n joints)."""

    t: np.ndarray
    x: np.ndarray  # N x 5n: q, theta, q_dot, theta_dot, z = 0 (the plant's state layout)
    acc: np.ndarray  # N x 2n: q_dd (n), theta_dd (n)
    tau_cmd: np.ndarray  # N x n, aligned with the samples (mean of the two held values)
    current: np.ndarray  # N x n
    tau_cmd_raw: np.ndarray  # N x n as in the file
    h: float

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.tau_cmd.shape[1]


def estimate_signals(data: dict[str, np.ndarray], window: int | None = None) -> Signals:
    """Positions, speeds and accelerations from the quantized encoders, without phase lag."""
    window = window or SG_WINDOW
    t = np.asarray(data["time"], dtype=float)
    h = float(t[1] - t[0])
    n = len(t)
    if n < 3 * window:
        raise ValueError(f"the file has {n} samples; at least {3 * window} are needed")
    nj = joint_count(data)
    x = np.zeros((n, 5 * nj))
    acc = np.zeros((n, 2 * nj))
    cols = ([f"q_meas_{i}" for i in range(1, nj + 1)]
            + [f"theta_meas_{i}" for i in range(1, nj + 1)])
    for i, c in enumerate(cols):
        y = np.asarray(data[c], dtype=float)
        x[:, i] = savgol_filter(y, window, SG_ORDER, mode="interp")
        x[:, 2 * nj + i] = savgol_filter(y, window, SG_ORDER, deriv=1, delta=h, mode="interp")
        acc[:, i] = savgol_filter(y, window, SG_ORDER, deriv=2, delta=h, mode="interp")
    joints = range(1, nj + 1)
    raw = np.column_stack([data[f"tau_cmd_{i}"] for i in joints]).astype(float)
    # row k's torque acts over [t_k, t_k+1): the torque "at" t_k is the mean of the two
    tau = raw.copy()
    tau[1:] = 0.5 * (raw[1:] + raw[:-1])
    cur = np.column_stack([data[f"current_{i}"] for i in joints]).astype(float)
    return Signals(t=t, x=x, acc=acc, tau_cmd=tau, current=cur, tau_cmd_raw=raw, h=h)


@nb.njit(cache=True)
def _dahl_advance(z: float, v: float, tau_h: float, k_h: float, h: float) -> float:
    """The Dahl state (``hysteresis``) one sample on, exact for a torsion rate ``v`` held over
    the sample: it relaxes exponentially towards ``+-tau_h``."""
    lam = k_h * abs(v) / tau_h
    if lam * h > 1e-9:
        zinf = tau_h * (1.0 if v > 0 else -1.0)
        return zinf + (z - zinf) * np.exp(-lam * h)
    return z + dahl_rate(z, v, tau_h, k_h) * h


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
            zj = _dahl_advance(zj, v, tau_h, k_h, h)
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


@nb.njit(cache=True)
def _dahl_states_chain(x: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    """:func:`_dahl_states` for the N-joint chain (``p`` of :func:`mrm_cosim.plant.chain.pack`)."""
    n = int(p[chain.P_N])
    ns = x.shape[0]
    z = np.zeros((ns, n))
    for j in range(n):
        o = HEAD + j * STRIDE
        tau_h = p[o + C_hyst_tau]
        if tau_h <= 0.0:
            continue
        k_h = p[o + C_hyst_k]
        gamma = p[o + C_gamma]
        zj = 0.0
        for k in range(ns):
            z[k, j] = zj
            _, _, de, _ = chain.transmission(x[k], p, j, 0.0)
            v = x[k, 3 * n + j] * (1.0 / gamma + de) - x[k, 2 * n + j]
            zj = _dahl_advance(zj, v, tau_h, k_h, h)
    return z


@nb.njit(cache=True)
def _force_residual_chain(x: np.ndarray, acc: np.ndarray, tau_cmd: np.ndarray, t: np.ndarray,
                          p: np.ndarray) -> np.ndarray:
    """:func:`_force_residual` for the N-joint chain: ``R = A (a_meas - a_model)``.

    In the coordinates ``(q, theta)`` the kinetic energy is ``1/2 q_dot' M q_dot`` plus, for
    rotor i, ``1/2 I_m,i (s_i)^2`` with ``s_i = sum_{k<i} q_dot_k + theta_dot_i``
    (mrm_cosim.plant.chain's module doc), so ``A e = (M e_q + sum_i I_m,i c_i (c_i' e_q +
    e_th,i), I_m,i (c_i' e_q + e_th,i))`` with ``c_i`` the ones of the links below rotor i: for
    two joints docs/model.md section 4's ``A``.
    """
    n = int(p[chain.P_N])
    ns = x.shape[0]
    out = np.empty((ns, 2 * n))
    dx = np.empty(5 * n)
    hint = np.zeros(4 * n)
    sc = np.empty(n * n + 6 * n)
    sm = np.empty(n * n + 6 * n)
    tm = np.empty(n)
    im = np.empty(n)
    e_q = np.empty(n)
    for j in range(n):
        o = HEAD + j * STRIDE
        im[j] = p[o + C_I_m] * p[o + C_motor_inertia_scale]
    for k in range(ns):
        xk = x[k]
        chain.motor_torque_into(tau_cmd[k], p, tm)
        chain.rhs(t[k], xk, tm, p, dx, hint, sc)
        chain.link_dynamics(xk, p, n, sm)  # M(q) in sm[0:n*n] (rhs factors its own copy)
        for i in range(n):
            e_q[i] = acc[k, i] - dx[2 * n + i]
        below = 0.0
        for i in range(n):
            s_i = below + acc[k, n + i] - dx[3 * n + i]
            out[k, n + i] = im[i] * s_i
            below += e_q[i]
            r = 0.0
            for b in range(n):
                r += sm[i * n + b] * e_q[b]
            out[k, i] = r
        beyond = 0.0
        for i in range(n - 1, -1, -1):
            out[k, i] += beyond  # the rotors beyond link i ride on it
            beyond += out[k, n + i]
    return out


def smooth(y: np.ndarray, window: int = SMOOTH_WINDOW) -> np.ndarray:
    """The zero-phase smoothing applied alike to residuals and regressors."""
    return savgol_filter(y, window, 2, axis=0, mode="interp")


def residuals(sig: Signals, arm: ArmParams, effects: Effects | None = None,
              smooth_window: int | None = SMOOTH_WINDOW, speed_band: float = 0.0,
              at: np.ndarray | None = None) -> np.ndarray:
    """Residual channels (N x 3n, order :func:`channels`) of the model ``(arm, effects)``.

    ``arm`` is the 2-DOF :class:`~mrm_cosim.params.ArmParams` with ``effects``, or an N-joint
    :class:`~mrm_cosim.arm.Arm` (its effects per joint, ``effects`` None): the channels are then
    :func:`channels` of N, the kernels the chain's (equal to the 2-DOF ones for the reference
    arm). ``speed_band`` > 0 (rad/s of ``w`` on a module of ratio ``GAMMA_REF``, scaled per
    joint as :data:`SPEED_BAND` says; smoothed residuals only) filters the motor rows
    consistently with the acceleration estimate and treats the friction's sign as unknown where
    ``|w|`` is below it: see :func:`band_motor_rows`. ``at`` (sample indices at least a window
    from the ends, smoothed residuals only) returns those rows only, smoothed there only.
    """
    n = sig.n
    p, x = _model_state(sig, arm, effects)
    r = np.empty((len(sig.t), 3 * n))
    mods = modules(arm)
    if isinstance(arm, Arm):
        r[:, :2 * n] = _force_residual_chain(x, sig.acc, np.ascontiguousarray(sig.tau_cmd),
                                             sig.t, p)
    else:
        r[:, :4] = _force_residual(x, sig.acc, np.ascontiguousarray(sig.tau_cmd), sig.t, p)
    tmax = np.array([m.tau_max for m in mods])
    tc = np.clip(sig.tau_cmd_raw, -tmax, tmax)
    r[:, 2 * n:] = sig.current - tc / np.array([m.K_t for m in mods])
    if not smooth_window:
        return r
    n_s = len(sig.t)
    if at is None:
        rs = smooth(r, smooth_window)
    else:
        rs = _sparse_filter(n_s, at, _sg_kernel(smooth_window)) @ r
    if speed_band > 0:
        im = motor_inertias(arm, effects)
        # rotor i's acceleration: theta_ddot_i plus the links it rides on (chain's module doc)
        carried = np.cumsum(sig.acc[:, :n], axis=1) - sig.acc[:, :n]
        inertial = im[None, :] * (carried + sig.acc[:, n:2 * n])
        rs[:, n:2 * n] = band_motor_rows(sig, p, r[:, n:2 * n], inertial, speed_band,
                                         smooth_window, at, chain_p=isinstance(arm, Arm))
    return rs


def motor_inertias(arm: ArmParams | Arm, effects: Effects | None = None) -> np.ndarray:
    """Each rotor's inertia ``I_m motor_inertia_scale`` (kg m^2)."""
    if isinstance(arm, Arm):
        return np.array([j.I_m * j.motor_inertia_scale for j in arm.joints])
    e = effects or Effects()
    return arm.I_m * np.array([e.motor_inertia_scale_1, e.motor_inertia_scale_2])


def _model_state(sig: Signals, arm: ArmParams | Arm, effects: Effects | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The packed parameters of the model and the estimated state with its hysteresis states
    integrated along the measured torsion. An :class:`~mrm_cosim.arm.Arm` carries its effects
    per joint (``effects`` must then be None or empty) and runs the chain's kernels."""
    x = sig.x.copy()
    n = sig.n
    if isinstance(arm, Arm):
        if effects is not None and effects.active():
            raise ValueError("an Arm carries its effects per joint; pass effects=None")
        if arm.n != n:
            raise ValueError(f"the data have {n} joints, the arm {arm.n}")
        p = chain.pack(arm)
        x[:, 4 * n:5 * n] = _dahl_states_chain(x, p, sig.h)
        return p, x
    if n != 2:
        raise ValueError(f"the data have {n} joints; ArmParams is the 2-DOF arm, use an Arm")
    p = pack(arm, effects or Effects())
    x[:, 8:10] = _dahl_states(x, p, sig.h)
    return p, x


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
#: It is the band of a module of the reference ratio ``GAMMA_REF``: joint j's is
#: ``SPEED_BAND * (GAMMA_REF / gamma_j)``, the same band of 0.1 rad/s on the *motor* shaft,
#: where the encoder measures the speed (a wrist of ratio 50 resolves ``w`` half as finely; with
#: the reference's band its true Stribeck model kept 2.5 noise levels of its motor row, 0.4
#: with its own, 3-joint example arm, seed 0). Not yet scaled with the encoder's counts ``N_m``
#: (the modules measured so far have the reference's).
SPEED_BAND = 0.001
GAMMA_REF = ArmParams().gamma
_BAND_POINTS = 5


@nb.njit(cache=True)
def _friction_at(w: float, q: float, t: float, p: np.ndarray, j: int) -> float:
    return friction_total(w, q, t, p, K.P_gamma, K.P_EFFECTS + j, K.EFFECT_STRIDE)


@nb.njit(cache=True)
def _friction_band(x: np.ndarray, t: np.ndarray, p: np.ndarray, u: float, npts: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least and greatest model friction over ``w +- u`` (``u`` scaled with the ratio as
    :data:`SPEED_BAND` says) where ``|w| < u`` (else the value at
    ``w``) per sample and joint, and the value at ``w``."""
    n = x.shape[0]
    lo = np.empty((n, 2))
    hi = np.empty((n, 2))
    f0 = np.empty((n, 2))
    g = p[K.P_gamma]
    u = u * (GAMMA_REF / g)  # the band on the motor shaft (SPEED_BAND)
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


@nb.njit(cache=True)
def _friction_band_chain(x: np.ndarray, t: np.ndarray, p: np.ndarray, u: float, npts: int
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_friction_band` for the N-joint chain."""
    n = int(p[chain.P_N])
    ns = x.shape[0]
    lo = np.empty((ns, n))
    hi = np.empty((ns, n))
    f0 = np.empty((ns, n))
    for k in range(ns):
        for j in range(n):
            o = HEAD + j * STRIDE
            w0 = x[k, 3 * n + j] / p[o + C_gamma]
            uj = u * (GAMMA_REF / p[o + C_gamma])  # joint j's band (SPEED_BAND)
            for i in range(-1, npts):
                w = w0 if i < 0 else w0 - uj + 2.0 * uj * i / (npts - 1)
                f = friction_total(w, x[k, j], t[k], p, o, o + C_EFFECTS, 1)
                if i < 0:
                    f0[k, j] = f
                    lo[k, j] = f
                    hi[k, j] = f
                    if abs(w0) >= uj:
                        break  # only where the sign of w is not resolved
                else:
                    lo[k, j] = min(lo[k, j], f)
                    hi[k, j] = max(hi[k, j], f)
    return lo, hi, f0


def band_motor_rows(sig: Signals, p: np.ndarray, r_motor: np.ndarray, inertial: np.ndarray,
                    u: float, window: int = SMOOTH_WINDOW, at: np.ndarray | None = None,
                    chain_p: bool = False) -> np.ndarray:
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
    ``chain_p``: ``p`` is :func:`mrm_cosim.plant.chain.pack`'s (an N-joint arm).
    """
    x = np.ascontiguousarray(sig.x)
    band = _friction_band_chain if chain_p else _friction_band
    lo, hi, f0 = band(x, sig.t, p, u, _BAND_POINTS)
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


def model_torque(sig: Signals, arm: ArmParams | Arm, effects: Effects | None = None
                 ) -> np.ndarray:
    """Flexspline torque the model infers from the measured torsion (N x n)."""
    p, x = _model_state(sig, arm, effects)
    trans = chain.transmission if isinstance(arm, Arm) else transmission
    return np.array([[trans(xk, p, j, 0.0)[0] for j in range(sig.n)] for xk in x])


def noise_residual(data: dict[str, np.ndarray], arm: ArmParams | Arm,
                   effects: Effects | None = None, idx: np.ndarray | None = None, seed: int = 0,
                   realizations: int = 1, speed_band: float = 0.0) -> list[np.ndarray]:
    """Samples of the residuals that sensor noise alone causes, one array per realization.

    Derived from each joint's sensor specification, not measured: the smoothed encoder
    signals are quantized again with the joint's encoder steps ``2 pi / N_m`` and
    ``2 pi / N_l`` (with a random offset of their own, so that the pattern is a new one) and a
    current with the joint's noise ``sigma_i`` and ADC step ``lsb_i`` is drawn; the
    difference between the residuals of these pseudo-measurements and of their noise-free
    originals is a sample of pure sensor noise through the whole residual pipeline
    (docs/model.md section 5). Each array is N x 3n, or len(idx) x 3n at the samples ``idx``.
    ``speed_band`` is passed to :func:`residuals`.
    """
    rng = np.random.default_rng(seed)
    sig = estimate_signals(data)
    n = sig.n
    mods = modules(arm)
    clean = dict(data)
    for j, m in enumerate(mods, start=1):
        for stem, col in (("q_meas", j - 1), ("theta_meas", n + j - 1)):
            clean[f"{stem}_{j}"] = sig.x[:, col]
        tc = np.clip(np.asarray(data[f"tau_cmd_{j}"], float), -m.tau_max, m.tau_max)
        clean[f"current_{j}"] = tc / m.K_t
    at = idx if idx is not None and speed_band > 0 else None
    r_clean = residuals(estimate_signals(clean), arm, effects, speed_band=speed_band, at=at)
    out = []
    for _ in range(max(1, int(realizations))):
        noisy = dict(data)
        for j, m in enumerate(mods, start=1):
            steps = {"theta_meas": 2 * np.pi / m.N_m, "q_meas": 2 * np.pi / m.N_l}
            for stem, col in (("q_meas", j - 1), ("theta_meas", n + j - 1)):
                x = sig.x[:, col]
                d = steps[stem]
                off = rng.uniform(-0.5, 0.5) * d
                noisy[f"{stem}_{j}"] = d * np.round((x + off) / d) - off
            tc = clean[f"current_{j}"]
            noise = rng.standard_normal(len(tc)) * m.sigma_i
            noisy[f"current_{j}"] = m.lsb_i * np.round((tc + noise) / m.lsb_i)
        r_noisy = residuals(estimate_signals(noisy), arm, effects, speed_band=speed_band, at=at)
        dr = r_noisy - r_clean
        if idx is not None and at is None:
            dr = dr[idx]
        out.append(dr)
    return out


def noise_level(data: dict[str, np.ndarray], arm: ArmParams | Arm,
                effects: Effects | None = None, idx: np.ndarray | None = None, seed: int = 0,
                realizations: int = 1, speed_band: float = 0.0) -> np.ndarray:
    """Per-channel standard deviation of the residuals that sensor noise alone causes
    (:func:`noise_residual`, derived from each joint's sensor specification).

    Unlike a scale taken from the residuals themselves, it does not grow with a missing effect
    (a periodic one, cogging or kinematic error, varies as fast as the noise does).

    One offset gives a rough level: the quantization error of a slow signal is set by the
    offset (on nominal data one realization gave 0.6-1.6 times the link rows' true noise
    variance); ``realizations`` > 1 averages the variance over that many offsets and draws.
    """
    drs = noise_residual(data, arm, effects, idx, seed, realizations, speed_band)
    var = sum(dr.var(axis=0) for dr in drs)
    s = np.sqrt(var / len(drs))
    s[s == 0] = 1.0
    return s
