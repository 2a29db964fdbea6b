"""Every effect of the vocabulary as regressors of the force residuals (``residuals.py``).

A missing effect adds ``dF`` to the true ``F`` of ``A(q) x_ddot = F``, so the residual of the
model is ``R = dF`` plus noise. Each candidate gives a few *variants* (a nonlinear shape
parameter on a grid: a width, a speed, a harmonic number); each variant is a set of columns
``G`` (N x 6 x m) with ``R ~ G beta``. The columns describe the class of physics broadly, not the
plant's own formula only:

* transmission effects (``hysteresis``, ``backlash``, ``kinematic_error``, ``stiffness``) change
  the transmitted torque by ``d_tau``: ``+d_tau`` on the link row, ``-d_tau (1/gamma + e_ke')``
  on the motor row;
* motor effects (``cogging``, friction classes, ``torque_constant``) only the motor rows (the
  torque constant also the current rows, for a drive that regulates torque);
* link effects (``payload``, link ``inertia``) only the link rows; columns come from the
  derivative of the residual with respect to the parameter (exact: they are linear).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from mrm_cosim.diagnosis.residuals import Signals, model_torque, residuals
from mrm_cosim.params import ArmParams, Effects
from mrm_cosim.plant.compliance import dphi_eff


@dataclass
class Variant:
    """One shape of a candidate effect: its columns and how to read its coefficients."""

    label: str
    columns: np.ndarray  # N x 6 x m (unsmoothed)
    names: list[str]  # one per column
    shape: dict[str, float] = field(default_factory=dict)


@dataclass
class Context:
    """What every regressor builder needs, computed once per file and model."""

    sig: Signals
    arm: ArmParams
    effects: Effects
    tau: np.ndarray  # model transmitted torque, N x 2
    k_eff: np.ndarray  # local stiffness d tau / d torsion, N x 2
    torsion: np.ndarray  # measured torsion theta/gamma + e_ke - q, N x 2
    reaction: np.ndarray  # 1/gamma + e_ke'(theta), N x 2
    w: np.ndarray  # motor speed in joint units, N x 2
    sgn: np.ndarray  # tanh(w / eps_w), N x 2
    base_residual: np.ndarray  # unsmoothed, N x 6


def make_context(sig: Signals, arm: ArmParams, effects: Effects) -> Context:
    tau = model_torque(sig, arm, effects)
    th = sig.x[:, 2:4]
    e = arm.A_ke * np.sin(2 * th + arm.phi_ke)
    de = 2 * arm.A_ke * np.cos(2 * th + arm.phi_ke)
    torsion = th / arm.gamma + e - sig.x[:, 0:2]
    k_eff = np.empty_like(tau)
    for j in range(2):
        sc = getattr(effects, f"stiff_scale_{j + 1}")
        c3 = getattr(effects, f"stiff_c3_{j + 1}")
        k_eff[:, j] = 1.0 / _dphi_arr(tau[:, j], arm.gamma, arm.k_f0, arm.c_f, arm.k_w0, arm.c_w,
                                      sc, c3)
    w = sig.x[:, 6:8] / arm.gamma
    return Context(sig=sig, arm=arm, effects=effects, tau=tau, k_eff=k_eff, torsion=torsion,
                   reaction=1.0 / arm.gamma + de, w=w, sgn=np.tanh(w / arm.eps_w),
                   base_residual=residuals(sig, arm, effects, smooth_window=None))


@nb.njit(cache=True)
def _dphi_arr(t, gamma, k_f0, c_f, k_w0, c_w, sc, c3):
    out = np.empty_like(t)
    for i in range(t.size):
        out[i] = dphi_eff(t[i], gamma, k_f0, c_f, k_w0, c_w, sc, c3)
    return out


def _trans(ctx: Context, j: int, d_tau: np.ndarray, d_react: np.ndarray | None = None
           ) -> np.ndarray:
    """Columns for a change ``d_tau`` of joint j's transmitted torque (and of its reaction)."""
    g = np.zeros((len(d_tau), 6))
    g[:, j] = d_tau
    g[:, 2 + j] = -d_tau * ctx.reaction[:, j]
    if d_react is not None:
        g[:, 2 + j] -= ctx.tau[:, j] * d_react
    return g


def _motor(n: int, j: int, col: np.ndarray) -> np.ndarray:
    g = np.zeros((n, 6))
    g[:, 2 + j] = col
    return g


def _stack(cols: list[np.ndarray]) -> np.ndarray:
    return np.stack(cols, axis=2)


@nb.njit(cache=True)
def _dahl_normalized(torsion: np.ndarray, h: float, width: float) -> np.ndarray:
    """Normalized Dahl state (-1..1) along a torsion path: dz = (dd - |dd| z) / width."""
    n = torsion.size
    z = np.zeros(n)
    zj = 0.0
    for k in range(1, n):
        dd = torsion[k] - torsion[k - 1]
        lam = abs(dd) / width
        target = 1.0 if dd > 0 else -1.0
        zj = target + (zj - target) * np.exp(-lam)
        z[k] = zj
    return z


def _legendre(x: np.ndarray, order: int) -> list[np.ndarray]:
    lo, hi = float(np.min(x)), float(np.max(x))
    u = (2 * (x - lo) / (hi - lo) - 1) if hi > lo else np.zeros_like(x)
    out = [u]
    if order >= 2:
        out.append(1.5 * u**2 - 0.5)
    if order >= 3:
        out.append(2.5 * u**3 - 1.5 * u)
    return out


def _jac(ctx: Context, arm_changes: dict[str, float], eff_changes: dict[str, float],
         step: float) -> np.ndarray:
    """``-dR/dp`` by a forward difference (exact for parameters that enter linearly)."""
    arm = ctx.arm.replace(**{k: getattr(ctx.arm, k) + v for k, v in arm_changes.items()})
    eff = ctx.effects.replace(**{k: getattr(ctx.effects, k) + v for k, v in eff_changes.items()})
    r = residuals(ctx.sig, arm, eff, smooth_window=None)
    return -(r - ctx.base_residual) / step


# --- the candidates --------------------------------------------------------------------------


def hysteresis(ctx: Context) -> list[Variant]:
    out = []
    for width in (3e-6, 1e-5, 3e-5, 1e-4, 3e-4):
        cols, names = [], []
        for j in range(2):
            z = _dahl_normalized(np.ascontiguousarray(ctx.torsion[:, j]), ctx.sig.h, width)
            cols.append(_trans(ctx, j, z))
            names.append(f"hyst_tau_{j + 1}")
        out.append(Variant(f"Dahl width {width:g} rad", _stack(cols), names, {"width": width}))
    return out


def backlash(ctx: Context) -> list[Variant]:
    out = []
    for b in (1e-5, 3e-5, 1e-4, 3e-4):
        cols, names = [], []
        for j in range(2):
            d = ctx.torsion[:, j]
            cols.append(_trans(ctx, j, -ctx.k_eff[:, j] * np.clip(d, -b, b)))
            names.append(f"backlash_{j + 1}")  # coefficient ~ 1 when the half-width is b
        out.append(Variant(f"dead zone {b:g} rad", _stack(cols), names, {"width": b}))
    return out


#: harmonics of the motor angle tried for the periodic classes (kinematic error on the
#: transmission, cogging on the motor): every order up to ``compare``'s 40, so that a harmonic
#: the plant's own forms do not use (5 or 7 per revolution, say) is not taken for another class
HARMONICS = tuple(range(1, 41))


def kinematic_error(ctx: Context) -> list[Variant]:
    out = []
    th = ctx.sig.x[:, 2:4]
    for n in HARMONICS:
        cols, names = [], []
        for j in range(2):
            s, c = np.sin(n * th[:, j]), np.cos(n * th[:, j])
            k = ctx.k_eff[:, j]
            cols.append(_trans(ctx, j, k * s, n * c))
            cols.append(_trans(ctx, j, k * c, -n * s))
            names += [f"ke_sin_{j + 1}", f"ke_cos_{j + 1}"]
        out.append(Variant(f"{n} cycles per motor revolution", _stack(cols), names, {"n": n}))
    return out


def stiffness(ctx: Context) -> list[Variant]:
    """A stiffness level ``s`` (exact, ``tau = phi^-1(s dtheta) - phi^-1(dtheta)``, on a grid)
    plus two shape terms (odd quadratic and cubic in the torsion)."""
    from mrm_cosim.plant.compliance import phi_inv_np

    arm = ctx.arm
    out = []
    for level in (0.6, 0.8, 0.9, 1.1, 1.25, 1.6):
        cols, names = [], []
        for j in range(2):
            d, k = ctx.torsion[:, j], ctx.k_eff[:, j]
            ds = max(float(np.std(d)), 1e-9)
            sc = getattr(ctx.effects, f"stiff_scale_{j + 1}")
            c3 = getattr(ctx.effects, f"stiff_c3_{j + 1}")
            t_s = phi_inv_np(level * d, arm.gamma, arm.k_f0, arm.c_f, arm.k_w0, arm.c_w, sc, c3)
            cols.append(_trans(ctx, j, (t_s - ctx.tau[:, j]) / (level - 1.0)))
            cols.append(_trans(ctx, j, k * d * np.abs(d) / ds))
            cols.append(_trans(ctx, j, k * d**3 / ds**2))
            names += [f"stiff_level_{j + 1}", f"stiff_quad_{j + 1}", f"stiff_cubic_{j + 1}"]
        out.append(Variant(f"stiffness x{level:g} and shape", _stack(cols), names,
                           {"level": level}))
    return out


def cogging(ctx: Context) -> list[Variant]:
    out = []
    th = ctx.sig.x[:, 2:4]
    n_s = len(th)
    for n in HARMONICS:
        cols, names = [], []
        for j in range(2):
            cols.append(_motor(n_s, j, np.sin(n * th[:, j])))
            cols.append(_motor(n_s, j, np.cos(n * th[:, j])))
            names += [f"cog_sin_{j + 1}", f"cog_cos_{j + 1}"]
        out.append(Variant(f"{n} cycles per motor revolution", _stack(cols), names, {"n": n}))
    return out


def stribeck(ctx: Context) -> list[Variant]:
    out = []
    n_s = len(ctx.w)
    for v in (0.005, 0.01, 0.02, 0.04, 0.08):
        cols = [_motor(n_s, j, np.exp(-((ctx.w[:, j] / v) ** 2)) * ctx.sgn[:, j])
                for j in range(2)]
        out.append(Variant(f"Stribeck speed {v:g} rad/s", _stack(cols),
                           ["strib_f_1", "strib_f_2"], {"v": v}))
    return out


def coulomb_viscous(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    cols, names = [], []
    for j in range(2):
        cols.append(_motor(n_s, j, -ctx.sgn[:, j]))
        cols.append(_motor(n_s, j, -ctx.w[:, j]))
        names += [f"fc_delta_{j + 1}", f"b_delta_{j + 1}"]
    return [Variant("Coulomb and viscous levels", _stack(cols), names)]


def position_friction(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    cols, names = [], []
    for j in range(2):
        # P0 too: the class nests a plain level change, so that re-testing after selection
        # keeps the more general effect and drops coulomb_viscous when the level varies with q
        for i, pk in enumerate([np.ones(n_s)] + _legendre(ctx.sig.x[:, j], 3)):
            cols.append(_motor(n_s, j, -ctx.sgn[:, j] * pk))
            names.append(f"pf_P{i}_{j + 1}")
        cols.append(_motor(n_s, j, -ctx.w[:, j]))
        names.append(f"pf_b_{j + 1}")
    return [Variant("friction x Legendre(q)", _stack(cols), names)]


def friction_drift(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    cols, names = [], []
    for j in range(2):
        for i, pk in enumerate([np.ones(n_s)] + _legendre(ctx.sig.t, 2)):  # P0: nests the level
            cols.append(_motor(n_s, j, -ctx.sgn[:, j] * pk))
            cols.append(_motor(n_s, j, -ctx.w[:, j] * pk))
            names += [f"drift_c_P{i}_{j + 1}", f"drift_b_P{i}_{j + 1}"]
    return [Variant("friction x Legendre(t)", _stack(cols), names)]


def payload(ctx: Context) -> list[Variant]:
    return [Variant("tool-point mass", _stack([_jac(ctx, {"m_p": 0.1}, {}, 0.1)]), ["m_p"])]


def inertia(ctx: Context) -> list[Variant]:
    cols = [
        _jac(ctx, {}, {"link_inertia_scale_1": 0.1}, 0.1),
        _jac(ctx, {}, {"link_inertia_scale_2": 0.1}, 0.1),
        _jac(ctx, {}, {"motor_inertia_scale_1": 0.1}, 0.1),
        _jac(ctx, {}, {"motor_inertia_scale_2": 0.1}, 0.1),
    ]
    return [Variant("link and motor inertias", _stack(cols),
                    ["link_inertia_scale_1", "link_inertia_scale_2", "motor_inertia_scale_1",
                     "motor_inertia_scale_2"])]


def torque_constant(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    arm = ctx.arm
    tc = np.clip(ctx.sig.tau_cmd, -arm.tau_max, arm.tau_max)
    tc_raw = np.clip(ctx.sig.tau_cmd_raw, -arm.tau_max, arm.tau_max)
    cols, names = [], []
    for j in range(2):
        g = _motor(n_s, j, tc[:, j])  # the motor delivers kt_scale x the command
        cols.append(g)
        c = np.zeros((n_s, 6))
        c[:, 4 + j] = tc_raw[:, j] / arm.K_t  # or the current reads another scale
        cols.append(c)
        names += [f"kt_torque_{j + 1}", f"kt_current_{j + 1}"]
    return [Variant("torque per command and current per torque", _stack(cols), names)]


CANDIDATES: dict[str, Callable[[Context], list[Variant]]] = {
    "hysteresis": hysteresis,
    "backlash": backlash,
    "kinematic_error": kinematic_error,
    "stiffness": stiffness,
    "cogging": cogging,
    "stribeck": stribeck,
    "coulomb_viscous": coulomb_viscous,
    "position_friction": position_friction,
    "friction_drift": friction_drift,
    "payload": payload,
    "inertia": inertia,
    "torque_constant": torque_constant,
}
