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

from mrm_cosim.arm import Arm
from mrm_cosim.diagnosis.residuals import Signals, model_torque, modules, residuals
from mrm_cosim.params import ArmParams, Effects
from mrm_cosim.plant.compliance import dphi_eff


@dataclass
class Variant:
    """One shape of a candidate effect: its columns and how to read its coefficients."""

    label: str
    columns: np.ndarray  # N x 3n x m (unsmoothed), channels as residuals.channels(n)
    names: list[str]  # one per column
    shape: dict[str, float] = field(default_factory=dict)


@dataclass
class Context:
    """What every regressor builder needs, computed once per file and model (n joints)."""

    sig: Signals
    arm: ArmParams | Arm  # the 2-DOF ArmParams (with ``effects``) or an N-joint Arm
    effects: Effects
    tau: np.ndarray  # model transmitted torque, N x n
    k_eff: np.ndarray  # local stiffness d tau / d torsion, N x n
    torsion: np.ndarray  # measured torsion theta/gamma + e_ke - q, N x n
    reaction: np.ndarray  # 1/gamma + e_ke'(theta), N x n
    w: np.ndarray  # motor speed in joint units, N x n
    sgn: np.ndarray  # tanh(w / eps_w), N x n
    base_residual: np.ndarray  # unsmoothed, N x 3n

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.sig.n

    @property
    def theta(self) -> np.ndarray:
        """Estimated motor angles, N x n."""
        return self.sig.x[:, self.n:2 * self.n]

    def module(self, j: int):
        """Joint j's module (0-based): gamma, k_f0, ..., tau_max, K_t."""
        return modules(self.arm)[j]

    def effect(self, j: int, stem: str) -> float:
        """Joint j's (0-based) effect parameter ``stem`` in the model."""
        if isinstance(self.arm, Arm):
            return float(getattr(self.arm.joints[j], stem))
        return float(getattr(self.effects, f"{stem}_{j + 1}"))


def make_context(sig: Signals, arm: ArmParams | Arm, effects: Effects | None) -> Context:
    """The context of the model ``(arm, effects)`` (an :class:`~mrm_cosim.arm.Arm` carries its
    effects per joint: ``effects`` None) on the signals ``sig``."""
    effects = Effects() if effects is None else effects
    chain_model = isinstance(arm, Arm)
    tau = model_torque(sig, arm, None if chain_model else effects)
    n = sig.n
    mods = modules(arm)
    th = sig.x[:, n:2 * n]
    gamma = np.array([m.gamma for m in mods])
    a_ke = np.array([m.A_ke for m in mods])
    phi_ke = np.array([m.phi_ke for m in mods])
    e = a_ke * np.sin(2 * th + phi_ke)
    de = 2 * a_ke * np.cos(2 * th + phi_ke)
    torsion = th / gamma + e - sig.x[:, 0:n]
    ctx = Context(sig=sig, arm=arm, effects=effects, tau=tau, k_eff=np.empty_like(tau),
                  torsion=torsion, reaction=1.0 / gamma + de, w=sig.x[:, 3 * n:4 * n] / gamma,
                  sgn=np.empty_like(tau),
                  base_residual=residuals(sig, arm, None if chain_model else effects,
                                          smooth_window=None))
    for j, m in enumerate(mods):
        ctx.k_eff[:, j] = 1.0 / _dphi_arr(tau[:, j], m.gamma, m.k_f0, m.c_f, m.k_w0, m.c_w,
                                          ctx.effect(j, "stiff_scale"),
                                          ctx.effect(j, "stiff_c3"))
        ctx.sgn[:, j] = np.tanh(ctx.w[:, j] / m.eps_w)
    return ctx


@nb.njit(cache=True)
def _dphi_arr(t, gamma, k_f0, c_f, k_w0, c_w, sc, c3):
    out = np.empty_like(t)
    for i in range(t.size):
        out[i] = dphi_eff(t[i], gamma, k_f0, c_f, k_w0, c_w, sc, c3)
    return out


def _trans(ctx: Context, j: int, d_tau: np.ndarray, d_react: np.ndarray | None = None
           ) -> np.ndarray:
    """Columns for a change ``d_tau`` of joint j's transmitted torque (and of its reaction)."""
    n = ctx.n
    g = np.zeros((len(d_tau), 3 * n))
    g[:, j] = d_tau
    g[:, n + j] = -d_tau * ctx.reaction[:, j]
    if d_react is not None:
        g[:, n + j] -= ctx.tau[:, j] * d_react
    return g


def _motor(ctx: Context, j: int, col: np.ndarray) -> np.ndarray:
    """Columns for a torque ``col`` on joint j's motor row."""
    g = np.zeros((len(col), 3 * ctx.n))
    g[:, ctx.n + j] = col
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
    """``-dR/dp`` by a forward difference (exact for parameters that enter linearly).

    ``arm_changes`` are fields of the arm (``m_p``), ``eff_changes`` effect fields of joint i
    named ``{stem}_{i}`` (as :class:`~mrm_cosim.params.Effects` names them)."""
    if isinstance(ctx.arm, Arm):
        arm = ctx.arm.replace(**{k: getattr(ctx.arm, k) + v for k, v in arm_changes.items()})
        for name, v in eff_changes.items():
            stem, i = name.rsplit("_", 1)
            arm = arm.with_joint(int(i) - 1, **{stem: getattr(arm.joints[int(i) - 1], stem) + v})
        r = residuals(ctx.sig, arm, None, smooth_window=None)
    else:
        arm = ctx.arm.replace(**{k: getattr(ctx.arm, k) + v for k, v in arm_changes.items()})
        eff = ctx.effects.replace(**{k: getattr(ctx.effects, k) + v
                                     for k, v in eff_changes.items()})
        r = residuals(ctx.sig, arm, eff, smooth_window=None)
    return -(r - ctx.base_residual) / step


# --- the candidates --------------------------------------------------------------------------


def hysteresis(ctx: Context) -> list[Variant]:
    out = []
    for width in (3e-6, 1e-5, 3e-5, 1e-4, 3e-4):
        cols, names = [], []
        for j in range(ctx.n):
            z = _dahl_normalized(np.ascontiguousarray(ctx.torsion[:, j]), ctx.sig.h, width)
            cols.append(_trans(ctx, j, z))
            names.append(f"hyst_tau_{j + 1}")
        out.append(Variant(f"Dahl width {width:g} rad", _stack(cols), names, {"width": width}))
    return out


def backlash(ctx: Context) -> list[Variant]:
    out = []
    for b in (1e-5, 3e-5, 1e-4, 3e-4):
        cols, names = [], []
        for j in range(ctx.n):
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
    th = ctx.theta
    for n in HARMONICS:
        cols, names = [], []
        for j in range(ctx.n):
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

    out = []
    for level in (0.6, 0.8, 0.9, 1.1, 1.25, 1.6):
        cols, names = [], []
        for j in range(ctx.n):
            d, k = ctx.torsion[:, j], ctx.k_eff[:, j]
            ds = max(float(np.std(d)), 1e-9)
            m = ctx.module(j)
            sc, c3 = ctx.effect(j, "stiff_scale"), ctx.effect(j, "stiff_c3")
            t_s = phi_inv_np(level * d, m.gamma, m.k_f0, m.c_f, m.k_w0, m.c_w, sc, c3)
            cols.append(_trans(ctx, j, (t_s - ctx.tau[:, j]) / (level - 1.0)))
            cols.append(_trans(ctx, j, k * d * np.abs(d) / ds))
            cols.append(_trans(ctx, j, k * d**3 / ds**2))
            names += [f"stiff_level_{j + 1}", f"stiff_quad_{j + 1}", f"stiff_cubic_{j + 1}"]
        out.append(Variant(f"stiffness x{level:g} and shape", _stack(cols), names,
                           {"level": level}))
    return out


def cogging(ctx: Context) -> list[Variant]:
    out = []
    th = ctx.theta
    for n in HARMONICS:
        cols, names = [], []
        for j in range(ctx.n):
            cols.append(_motor(ctx, j, np.sin(n * th[:, j])))
            cols.append(_motor(ctx, j, np.cos(n * th[:, j])))
            names += [f"cog_sin_{j + 1}", f"cog_cos_{j + 1}"]
        out.append(Variant(f"{n} cycles per motor revolution", _stack(cols), names, {"n": n}))
    return out


def stribeck(ctx: Context) -> list[Variant]:
    out = []
    for v in (0.005, 0.01, 0.02, 0.04, 0.08):
        cols = [_motor(ctx, j, np.exp(-((ctx.w[:, j] / v) ** 2)) * ctx.sgn[:, j])
                for j in range(ctx.n)]
        out.append(Variant(f"Stribeck speed {v:g} rad/s", _stack(cols),
                           [f"strib_f_{j + 1}" for j in range(ctx.n)], {"v": v}))
    return out


def coulomb_viscous(ctx: Context) -> list[Variant]:
    cols, names = [], []
    for j in range(ctx.n):
        cols.append(_motor(ctx, j, -ctx.sgn[:, j]))
        cols.append(_motor(ctx, j, -ctx.w[:, j]))
        names += [f"fc_delta_{j + 1}", f"b_delta_{j + 1}"]
    return [Variant("Coulomb and viscous levels", _stack(cols), names)]


def position_friction(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    cols, names = [], []
    for j in range(ctx.n):
        # P0 too: the class nests a plain level change, so that re-testing after selection
        # keeps the more general effect and drops coulomb_viscous when the level varies with q
        for i, pk in enumerate([np.ones(n_s)] + _legendre(ctx.sig.x[:, j], 3)):
            cols.append(_motor(ctx, j, -ctx.sgn[:, j] * pk))
            names.append(f"pf_P{i}_{j + 1}")
        cols.append(_motor(ctx, j, -ctx.w[:, j]))
        names.append(f"pf_b_{j + 1}")
    return [Variant("friction x Legendre(q)", _stack(cols), names)]


def friction_drift(ctx: Context) -> list[Variant]:
    n_s = len(ctx.w)
    cols, names = [], []
    for j in range(ctx.n):
        for i, pk in enumerate([np.ones(n_s)] + _legendre(ctx.sig.t, 2)):  # P0: nests the level
            cols.append(_motor(ctx, j, -ctx.sgn[:, j] * pk))
            cols.append(_motor(ctx, j, -ctx.w[:, j] * pk))
            names += [f"drift_c_P{i}_{j + 1}", f"drift_b_P{i}_{j + 1}"]
    return [Variant("friction x Legendre(t)", _stack(cols), names)]


def payload(ctx: Context) -> list[Variant]:
    return [Variant("tool-point mass", _stack([_jac(ctx, {"m_p": 0.1}, {}, 0.1)]), ["m_p"])]


def inertia(ctx: Context) -> list[Variant]:
    names = ([f"link_inertia_scale_{j + 1}" for j in range(ctx.n)]
             + [f"motor_inertia_scale_{j + 1}" for j in range(ctx.n)])
    cols = [_jac(ctx, {}, {name: 0.1}, 0.1) for name in names]
    return [Variant("link and motor inertias", _stack(cols), names)]


def torque_constant(ctx: Context) -> list[Variant]:
    cols, names = [], []
    for j in range(ctx.n):
        m = ctx.module(j)
        tc = np.clip(ctx.sig.tau_cmd[:, j], -m.tau_max, m.tau_max)
        tc_raw = np.clip(ctx.sig.tau_cmd_raw[:, j], -m.tau_max, m.tau_max)
        cols.append(_motor(ctx, j, tc))  # the motor delivers kt_scale x the command
        c = np.zeros((len(tc), 3 * ctx.n))
        c[:, 2 * ctx.n + j] = tc_raw / m.K_t  # or the current reads another scale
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
