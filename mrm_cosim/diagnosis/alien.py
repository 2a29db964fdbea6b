"""Synthetic data with effects in *other forms* than the plant's own (for robustness checks).

The vocabulary's words are classes of physics (docs/measurements.md section 4): data may come from a
form that the tools do not implement. This module makes such data with the same arm, sensors and
closed loop as :mod:`~mrm_cosim.diagnosis.synth`, but with the effect written differently: Bouc-Wen
or Maxwell-slip hysteresis instead of Dahl, a hard or a soft dead zone instead of the smooth one,
Stribeck excesses of exponential or Lorentzian shape, cogging with several harmonics, a friction
bump or step in the joint position, friction drifting linearly or as a sigmoid in time, ...

The plant is not modified: the alternative terms are added to the plant's own right-hand side
(:func:`mrm_cosim.plant.dynamics.rhs`, with the plant's effects off) as extra generalized forces
``dF`` of ``A(q) x_ddot = F`` (docs/model.md section 4, solved for the accelerations the same way),
with extra states for the memory of the hysteresis forms. Forms that only change parameters of the
plant (a payload off the tool point, a wave-generator stiffness) use :class:`ArmParams`; a current
sensor with another scale changes the current column. Integration: RK4, 10 sub-steps per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import _index as K
from mrm_cosim.plant.compliance import phi_inv
from mrm_cosim.plant.dynamics import link_terms, motor_torque, rhs, transmission
from mrm_cosim.plant.effects import friction_total

#: extra states: up to four Maxwell-slip elements per joint
N_EXTRA = 8
NX = 10 + N_EXTRA

# form codes (numba sees them as constants)
F_NONE = 0
F_BOUC_WEN = 1  # a: A (Nm/rad), beta, gamma, n
F_MAXWELL = 2  # a: k_1..k_4 (Nm/rad), F_1..F_4 (Nm)
F_DEADZONE = 3  # a: B (rad), rho (stiffness fraction inside)
F_KE = 4  # a: (A, n, phi) x 2 harmonics
F_STIFF_CUBIC = 5  # a: k3 (Nm/rad^3)
F_COG = 6  # a: (A, n) x 3 harmonics
F_STRIB_EXP = 7  # a: f (Nm), v (rad/s): f exp(-|w|/v) sgn
F_STRIB_LORENTZ = 8  # a: f, v: f / (1 + (w/v)^2) sgn
F_PF_BUMP = 9  # a: A (Nm), q0_1, q0_2, sigma (rad): A exp(-((q-q0)/sigma)^2) sgn
F_PF_STEP = 10  # a: A, q0_1, q0_2, sigma: A (1 + tanh((q-q0)/sigma)) sgn
F_DRIFT_LIN = 11  # a: slope (1/s): all friction x (1 + slope t)
F_DRIFT_SIGMOID = 12  # a: size, t0 (s), width (s): x (1 + size / (1 + exp(-(t-t0)/width)))
F_KT_SAT = 13  # a: s: tau_m x (1 - s |tau_m| / tau_max)
F_CV = 14  # a: fc (Nm), v0 (rad/s), b2 (Nm s^2/rad^2): fc 2/pi atan(w/v0) + b2 w |w|


@nb.njit(cache=True)
def _alien_rhs(t, x, tau_m, p, form, a, dx, hint):
    gamma = p[K.P_gamma]
    x10 = x[:10].copy()
    if form == F_BOUC_WEN:
        x10[8] = x[10]
        x10[9] = x[11]
    elif form == F_MAXWELL:
        for j in range(2):
            x10[8 + j] = x[10 + 4 * j] + x[11 + 4 * j] + x[12 + 4 * j] + x[13 + 4 * j]
    else:
        x10[8] = 0.0
        x10[9] = 0.0
    tm = tau_m.copy()
    if form == F_KT_SAT:
        for j in range(2):
            tm[j] = tau_m[j] * (1.0 - a[0] * abs(tau_m[j]) / p[K.P_tau_max])
    d10 = np.empty(10)
    rhs(t, x10, tm, p, d10, hint)
    df = np.zeros(4)
    for j in range(2):
        tau_f, d, de, _ = transmission(x10, p, j, 0.0)
        react = 1.0 / gamma + de
        z = x10[8 + j]
        th = x[2 + j]
        w = x[6 + j] / gamma
        sg = math.tanh(w / p[K.P_eps_w])
        new_tau = tau_f
        new_react = react
        if form == F_DEADZONE:
            b = a[0]
            if abs(d) < b:
                dz = a[1] * d
                slope = a[1]
            else:
                dz = d - (1.0 - a[1]) * b * (1.0 if d > 0 else -1.0)
                slope = 1.0
            new_tau = phi_inv(dz, gamma, p[K.P_k_f0], p[K.P_c_f], p[K.P_k_w0], p[K.P_c_w],
                              1.0, 0.0, 0.0) * slope + z
        elif form == F_KE:
            e2 = 0.0
            de2 = 0.0
            for i in range(2):
                amp, n, ph = a[3 * i], a[3 * i + 1], a[3 * i + 2]
                e2 += amp * math.sin(n * th + ph)
                de2 += amp * n * math.cos(n * th + ph)
            new_tau = phi_inv(d + e2, gamma, p[K.P_k_f0], p[K.P_c_f], p[K.P_k_w0], p[K.P_c_w],
                              1.0, 0.0, 0.0) + z
            new_react = react + de2
        elif form == F_STIFF_CUBIC:
            new_tau = tau_f + a[0] * d * d * d
        if new_tau != tau_f or new_react != react:
            df[j] += new_tau - tau_f
            df[2 + j] -= new_tau * new_react - tau_f * react
        if form == F_COG:
            for i in range(3):
                df[2 + j] += a[2 * i] * math.sin(a[2 * i + 1] * th + 0.7 * j)
        elif form == F_STRIB_EXP:
            df[2 + j] -= a[0] * math.exp(-abs(w) / a[1]) * sg
        elif form == F_STRIB_LORENTZ:
            df[2 + j] -= a[0] / (1.0 + (w / a[1]) ** 2) * sg
        elif form == F_PF_BUMP:
            df[2 + j] -= a[0] * math.exp(-(((x[j] - a[1 + j]) / a[3]) ** 2)) * sg
        elif form == F_PF_STEP:
            df[2 + j] -= a[0] * (1.0 + math.tanh((x[j] - a[1 + j]) / a[3])) * sg
        elif form == F_CV:
            df[2 + j] -= a[0] * 2.0 / math.pi * math.atan(w / a[1]) + a[2] * w * abs(w)
        elif form == F_DRIFT_LIN or form == F_DRIFT_SIGMOID:
            # the plant's friction with its effects (all off here: the form is the drift)
            fr = friction_total(w, x[j], t, p, K.P_gamma, K.P_EFFECTS + j, K.EFFECT_STRIDE)
            if form == F_DRIFT_LIN:
                m = a[0] * t
            else:
                m = a[0] / (1.0 + math.exp(-(t - a[1]) / a[2]))
            df[2 + j] -= fr * m
        # memory states of the hysteresis forms: driven by the torsion rate
        v = x[6 + j] * react - x[4 + j]
        if form == F_BOUC_WEN:
            zz = x[10 + j]
            az = abs(zz)
            dx[10 + j] = (a[0] * v - a[1] * abs(v) * az ** (a[3] - 1.0) * zz
                          - a[2] * v * az ** a[3])
        elif form == F_MAXWELL:
            for i in range(4):
                zi = x[10 + 4 * j + i]
                if zi * v > 0.0 and abs(zi) >= a[4 + i]:
                    dx[10 + 4 * j + i] = 0.0
                else:
                    dx[10 + 4 * j + i] = a[i] * v
    m11, m12, m22, _, _, _, _ = link_terms(x[1], x[4], x[5], x[0], p)
    im1 = p[K.P_I_m] * p[K.P_motor_inertia_scale_1]
    im2 = p[K.P_I_m] * p[K.P_motor_inertia_scale_2]
    b1 = df[0] - df[3]
    b2 = df[1]
    det = m11 * m22 - m12 * m12
    q1dd = (m22 * b1 - m12 * b2) / det
    q2dd = (m11 * b2 - m12 * b1) / det
    for i in range(10):
        dx[i] = d10[i]
    dx[8] = 0.0
    dx[9] = 0.0
    dx[4] += q1dd
    dx[5] += q2dd
    dx[6] += df[2] / im1
    dx[7] += df[3] / im2 - q1dd
    if form != F_BOUC_WEN and form != F_MAXWELL:
        for i in range(10, NX):
            dx[i] = 0.0
    elif form == F_BOUC_WEN:
        for i in range(12, NX):
            dx[i] = 0.0


@nb.njit(cache=True)
def _alien_sample(t, x, tau_m, p, form, a, h, n_sub):
    """One sample period of RK4 with the torque held; ``x`` (NX floats) in place."""
    dt = h / n_sub
    k1 = np.empty(NX)
    k2 = np.empty(NX)
    k3 = np.empty(NX)
    k4 = np.empty(NX)
    xt = np.empty(NX)
    hint = np.zeros(2)
    for s in range(n_sub):
        ts = t + s * dt
        _alien_rhs(ts, x, tau_m, p, form, a, k1, hint)
        for i in range(NX):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        _alien_rhs(ts + 0.5 * dt, xt, tau_m, p, form, a, k2, hint)
        for i in range(NX):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        _alien_rhs(ts + 0.5 * dt, xt, tau_m, p, form, a, k3, hint)
        for i in range(NX):
            xt[i] = x[i] + dt * k3[i]
        _alien_rhs(ts + dt, xt, tau_m, p, form, a, k4, hint)
        for i in range(NX):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if form == F_MAXWELL:  # the slip elements saturate at their slip force
            for j in range(2):
                for i in range(4):
                    f = a[4 + i]
                    x[10 + 4 * j + i] = min(max(x[10 + 4 * j + i], -f), f)
    for i in range(NX):
        if not math.isfinite(x[i]):
            return False
    return True


class AlienStepper:
    """The interface of :class:`~mrm_cosim.plant.stepper.PlantStepper` that ``synthesize``
    uses (``advance``, ``outputs``), for the plant plus an alternative-form effect."""

    def __init__(self, arm: ArmParams, effects: Effects, form: int, a: np.ndarray,
                 current_scale: float = 1.0, n_sub: int = 10) -> None:
        self.arm = arm
        self.p = pack(arm, effects)
        self.form = int(form)
        self.a = np.zeros(12)
        self.a[:len(a)] = a
        self.x = np.zeros(NX)
        self.n_sub = n_sub
        self.current_scale = current_scale
        self.rng = np.random.default_rng(int(arm.seed) + 7919)
        self.current = np.zeros(2)

    def advance(self, tau_cmd_1: float, tau_cmd_2: float, t: float, h: float) -> str | None:
        cmd = np.array([tau_cmd_1, tau_cmd_2])
        tm = motor_torque(cmd, self.p)
        if not _alien_sample(t, self.x, tm, self.p, self.form, self.a, h, self.n_sub):
            return f"alien plant diverged at t = {t:.6g} s"
        arm = self.arm
        c = np.clip(cmd, -arm.tau_max, arm.tau_max) / arm.K_t * self.current_scale
        n = self.rng.standard_normal(2) * arm.sigma_i
        self.current = arm.lsb_i * np.round((c + n) / arm.lsb_i)
        return None

    def outputs(self) -> dict[str, float]:
        arm = self.arm
        dm, dl = 2 * math.pi / arm.N_m, 2 * math.pi / arm.N_l
        x10 = self.x[:10].copy()
        out: dict[str, float] = {}
        for j in range(2):
            i = j + 1
            tf = transmission(x10, self.p, j, 0.0)[0]  # the plant's law (true columns only)
            out[f"theta_meas_{i}"] = dm * round(self.x[2 + j] / dm)
            out[f"q_meas_{i}"] = dl * round(self.x[j] / dl)
            out[f"q_{i}"] = float(self.x[j])
            out[f"theta_{i}"] = float(self.x[2 + j])
            out[f"tau_f_{i}"] = tf
            out[f"tau_sensor_{i}"] = tf
            out[f"current_{i}"] = float(self.current[j])
        return out


@dataclass
class Form:
    """One alternative form of an effect class, at the medium level."""

    name: str
    effect: str  # the vocabulary word it belongs to
    form: int = F_NONE
    a: list[float] = field(default_factory=list)
    arm: dict[str, float] = field(default_factory=dict)  # ArmParams changes
    current_scale: float = 1.0
    note: str = ""


def _payload_off_tip(m: float, r: float) -> dict[str, float]:
    """Link-2 parameters with a point mass ``m`` at ``r`` (m from joint 2) along the link."""
    a = ArmParams()
    m2 = a.m2 + m
    lc2 = (a.m2 * a.lc2 + m * r) / m2
    i2 = a.I2 + a.m2 * (a.lc2 - lc2) ** 2 + m * (r - lc2) ** 2
    return {"m2": m2, "lc2": lc2, "I2": i2}


FORMS: list[Form] = [
    Form("none", "none", note="the alien integrator with no effect (false alarms)"),
    Form("bouc_wen", "hysteresis", F_BOUC_WEN, [3000.0, 3000.0 / 0.25**2 / 2,
                                                 3000.0 / 0.25**2 / 2, 2.0],
         note="Bouc-Wen n=2, loop half-height 0.25 Nm"),
    Form("maxwell_slip", "hysteresis", F_MAXWELL, [6000.0, 3000.0, 1500.0, 750.0,
                                                   0.06, 0.06, 0.06, 0.06],
         note="4 elasto-plastic elements, 0.24 Nm"),
    Form("hard_deadzone", "backlash", F_DEADZONE, [1.0e-4, 0.0],
         note="sharp dead zone +-1e-4 rad"),
    Form("soft_zone", "backlash", F_DEADZONE, [1.5e-4, 0.2],
         note="20 % stiffness within +-1.5e-4 rad"),
    Form("ke_two_harmonics", "kinematic_error", F_KE, [5e-5, 1.0, 0.3, 4e-5, 3.0, 1.1],
         note="1 and 3 per motor revolution"),
    Form("ke_n5", "kinematic_error", F_KE, [8e-5, 5.0, 0.4], note="5 per motor revolution"),
    Form("stiff_cubic", "stiffness", F_STIFF_CUBIC, [2.0e9],
         note="stiffening cubic 2e9 Nm/rad^3"),
    Form("wave_generator", "stiffness", arm={"k_w0": 0.5 * 0.7},
         note="wave-generator stiffness -30 %"),
    Form("cog_6_12_18", "cogging", F_COG, [0.0012, 6.0, 0.0008, 12.0, 0.0006, 18.0],
         note="harmonics 6, 12, 18"),
    Form("cog_7_14", "cogging", F_COG, [0.0015, 7.0, 0.001, 14.0],
         note="harmonics 7 and 14 (off the grid)"),
    Form("strib_exp1", "stribeck", F_STRIB_EXP, [0.003, 0.03],
         note="exp(-|w|/0.03), 3e-3 Nm"),
    Form("strib_lorentz", "stribeck", F_STRIB_LORENTZ, [0.003, 0.03],
         note="1/(1+(w/0.03)^2), 3e-3 Nm"),
    Form("coulomb_atan", "coulomb_viscous", F_CV, [0.002, 0.01, 0.0],
         note="+2e-3 Nm Coulomb with an atan sign law"),
    Form("viscous_quadratic", "coulomb_viscous", F_CV, [0.0, 0.01, 0.004],
         note="quadratic drag 4e-3 w|w|"),
    Form("pf_bump", "position_friction", F_PF_BUMP, [0.004, 0.2, -0.1, 0.25],
         note="Gaussian bump in q, 4e-3 Nm"),
    Form("pf_step", "position_friction", F_PF_STEP, [0.002, 0.1, -0.1, 0.15],
         note="tanh step in q, 0-4e-3 Nm"),
    Form("drift_linear", "friction_drift", F_DRIFT_LIN, [-0.35 / 60.0],
         note="friction x (1 - 0.35 t / 60 s)"),
    Form("drift_sigmoid", "friction_drift", F_DRIFT_SIGMOID, [-0.35, 25.0, 4.0],
         note="friction x (1 - 0.35 sigmoid((t - 25 s) / 4 s))"),
    Form("payload_offset", "payload", arm=_payload_off_tip(0.3, 0.18),
         note="0.3 kg at 0.18 m on link 2 (not the tool point)"),
    Form("payload_beyond", "payload", arm=_payload_off_tip(0.2, 0.32),
         note="0.2 kg at 0.32 m, beyond the tool point"),
    Form("motor_inertia_only", "inertia", arm={}, note="motor inertias +40 %"),
    Form("link2_inertia_only", "inertia", arm={"I2": 0.0026 * 1.8},
         note="link-2 inertia about its centre +80 %"),
    Form("kt_saturating", "torque_constant", F_KT_SAT, [0.25],
         note="torque constant falling by 25 % at full torque"),
    Form("current_sensor_scale", "torque_constant", current_scale=1.0 / 0.88,
         note="current reads cmd / (0.88 K_t)"),
]
_EFFECTS = {"motor_inertia_only": {"motor_inertia_scale_1": 1.4, "motor_inertia_scale_2": 1.4}}


def form(name: str) -> Form:
    for f in FORMS:
        if f.name == name:
            return f
    raise ValueError(f"unknown alien form {name!r}; known: {', '.join(f.name for f in FORMS)}")


def synthesize_alien(name: str, seed: int = 0, duration: float = 60.0,
                     amplitude: float = 1.0) -> dict[str, np.ndarray]:
    """Closed-loop data (as :func:`~mrm_cosim.diagnosis.synth.synthesize`) with the form
    ``name`` of :data:`FORMS`; ``amplitude`` scales the form's size parameter."""
    from mrm_cosim.diagnosis.synth import synthesize

    f = form(name)
    a = np.array(f.a, dtype=float)
    if len(a) and amplitude != 1.0:
        a = _scaled(f, a, amplitude)
    eff = Effects(**_EFFECTS.get(name, {}))
    arm = ArmParams().replace(**f.arm)

    def make(arm_s: ArmParams, _eff: Effects) -> AlienStepper:
        return AlienStepper(arm_s, eff, f.form, a, f.current_scale)

    return synthesize(None, seed=seed, duration=duration, arm=arm, stepper=make)


def _scaled(f: Form, a: np.ndarray, s: float) -> np.ndarray:
    a = a.copy()
    if f.form in (F_BOUC_WEN,):
        a[1:3] /= s ** a[3]
    elif f.form == F_MAXWELL:
        a[4:8] *= s
    elif f.form == F_CV:
        a[0] *= s
        a[2] *= s
    elif f.form in (F_DEADZONE, F_STIFF_CUBIC, F_STRIB_EXP, F_STRIB_LORENTZ, F_PF_BUMP,
                    F_PF_STEP, F_DRIFT_LIN, F_DRIFT_SIGMOID, F_KT_SAT):
        a[0] *= s
    elif f.form == F_KE:
        a[0::3] *= s
    elif f.form == F_COG:
        a[0::2] *= s
    return a
