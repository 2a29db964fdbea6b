"""Synthetic measurement files from the plant, with hidden effects (``mrm-cosim synth``).

The arm (the reference 2-DOF arm, or any N-joint arm of an arm file) tracks a sum of
sinusoids on every joint under a motor-side PD controller with gravity
feed-forward (as the reference experiment ``tests/data/reference_nominal.csv.gz`` was made),
so that the data hold
velocity reversals, a range of positions and torques and many motor revolutions. The effects are
set from one relative ``amplitude`` (1 = the medium level of :data:`MEDIUM`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mrm_cosim.measurements.io import required_columns
from mrm_cosim.params import EFFECT_NAMES, IDX, ArmParams, Effects, pack
from mrm_cosim.plant.dynamics import link_terms
from mrm_cosim.plant.effects import BY_NAME, EFFECTS
from mrm_cosim.plant.model import DivergenceError
from mrm_cosim.plant.stepper import PlantStepper

#: effect name -> (field stem -> value at amplitude 1 on the reference module, per joint), from
#: the effect definitions (``plant/effects.py``, their :class:`~mrm_cosim.plant.effects.Level`;
#: another module's value is scaled by :attr:`~mrm_cosim.plant.effects.Level.per`). Fields not
#: listed keep their defaults. The level is chosen so that a medium effect moves the residuals
#: several times above the sensor noise and a small one (amplitude 0.5) still does.
MEDIUM: dict[str, dict[str, float]] = {
    e.name: {p.stem: p.level.value for p in e.params if p.level is not None} for e in EFFECTS}


def effect_values(effect: str, amplitude: float = 1.0, n: int = 2, modules=None
                  ) -> tuple[dict[str, float], float]:
    """Effect fields ``{stem}_{i}`` (every joint i = 1..n) and payload mass for ``effect`` at
    ``amplitude``.

    ``modules`` (optional, n objects with the module fields: an arm's joints) scales each
    joint's level with its module (:meth:`~mrm_cosim.plant.effects.Level.at`, against the
    reference module ``ArmParams()``); without it every joint gets the reference module's level.
    """
    if effect != "none" and effect not in EFFECT_NAMES:
        raise ValueError(f"unknown effect {effect!r}; known: none, {', '.join(EFFECT_NAMES)}")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be a positive number, got {amplitude!r}")
    if modules is not None and len(modules) != n:
        raise ValueError(f"{len(modules)} modules for {n} joints")
    fields: dict[str, float] = {}
    m_p = 0.0
    if effect == "none":
        return fields, m_p
    ref = ArmParams()
    for p in BY_NAME[effect].params:
        lev = p.level
        if lev is None:
            continue
        if p.arm_field:
            m_p = lev.at(amplitude)
            continue
        for j in range(1, n + 1):
            mod = None if modules is None else modules[j - 1]
            fields[f"{p.stem}_{j}"] = lev.at(amplitude, mod, ref)
    return fields, m_p


#: amplitude (rad) of joint 1's and of every further joint's sum of sinusoids, and of the slow
#: drift of the working point of odd and even joints
_AMPLITUDE = (0.7, 0.8)
_DRIFT = (0.3, -0.2)


def trajectory(t: np.ndarray, seed: int, n: int = 2) -> np.ndarray:
    """Desired link angles (len(t) x n): sums of three sinusoids per joint, ramped in over 1 s.

    Joint j's sinusoids are drawn after joint j-1's from one stream, so the first two joints
    of an n-joint arm follow the 2-DOF arm's trajectory of the same seed.
    """
    rng = np.random.default_rng(seed + 1000)
    q = np.zeros((len(t), n))
    ramp = np.clip(t / 1.0, 0, 1) ** 2 * (3 - 2 * np.clip(t / 1.0, 0, 1))
    for j in range(n):
        amp = _AMPLITUDE[min(j, 1)]
        freqs = rng.uniform(0.08, 0.6, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        amps = amp * rng.dirichlet(np.ones(3))
        for a, f, ph in zip(amps, freqs, phases, strict=True):
            q[:, j] += a * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph))
        q[:, j] += _DRIFT[j % 2] * np.sin(2 * np.pi * 0.013 * t)  # slow drift of
        # the working point so that positions cover a range
    return q * ramp[:, None]


#: link-side PD gains (Nm/rad, Nm s/rad) on theta/gamma for the reference module; another
#: module's are scaled by its torque capacity gamma tau_max over the reference's, so that a
#: small joint's loop saturates no sooner than the reference joint's
KP, KD = 400.0, 12.0
#: cut-off of the controller's speed filter (Hz)
SPEED_FILTER_HZ = 150.0


class _ChainPlant:
    """The N-joint plant of an arm file with the 2-DOF stepper's ``advance``/``outputs``."""

    def __init__(self, arm):
        from mrm_cosim.plant.arm_stepper import ArmStepper

        self.arm = arm
        self.st = ArmStepper(arm)

    def advance(self, tau: np.ndarray, t: float, h: float) -> str | None:
        return self.st.advance(tau, t, h)

    def outputs(self) -> dict[str, float]:
        return self.st.outputs()

    def set_payload(self, m_p: float) -> None:
        from mrm_cosim.plant import chain

        self.st.p[:] = chain.pack(self.arm.replace(m_p=float(m_p)))  # derived terms too


class _RefPlant:
    """The 2-DOF stepper (or an alternative-form plant) behind :class:`_ChainPlant`'s calls."""

    def __init__(self, st):
        self.st = st

    def advance(self, tau: np.ndarray, t: float, h: float) -> str | None:
        return self.st.advance(float(tau[0]), float(tau[1]), t, h)

    def outputs(self) -> dict[str, float]:
        return self.st.outputs()

    def set_payload(self, m_p: float) -> None:
        self.st.p[IDX["m_p"]] = float(m_p)


def _with_fields(arm, fields: dict[str, float]):
    """An :class:`mrm_cosim.arm.Arm` with effect fields ``{stem}_{i}`` set on joint i."""
    for name, v in fields.items():
        stem, i = name.rsplit("_", 1)
        arm = arm.with_joint(int(i) - 1, **{stem: float(v)})
    return arm


def synthesize(effects: list[str] | None = None, amplitude: float = 1.0, seed: int = 0,
               duration: float = 60.0, arm=None,
               extra: dict[str, float] | None = None, stepper=None,
               reference: str | None = None, nominal=None,
               payload_change: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """Run the closed-loop experiment; returns the measurement columns plus the true signals.

    ``arm`` is the true arm: :class:`~mrm_cosim.params.ArmParams` (default: the reference
    arm), run by :class:`~mrm_cosim.plant.stepper.PlantStepper`, or an N-joint
    :class:`mrm_cosim.arm.Arm` (docs/arm_file.md), run by the chain
    (:class:`~mrm_cosim.plant.arm_stepper.ArmStepper`); the effects are set on every joint.
    ``stepper`` (optional, 2-DOF only) builds the plant from ``(arm, effects)`` instead of
    :class:`~mrm_cosim.plant.stepper.PlantStepper` (``advance`` and ``outputs`` as there): the
    alternative-form data of :mod:`~mrm_cosim.diagnosis.alien` are made this way.
    ``reference`` (optional, 2-DOF only) is an excitation kind of
    :func:`mrm_cosim.trajectory.excitation` (seeded with ``seed``) instead of this module's sums
    of sinusoids; ``nominal`` is the arm whose gravity the controller feeds forward (default:
    the reference arm, ``ArmParams()``, or the N-joint ``arm`` itself without its effects and
    payload); ``payload_change = (t_c, m_p)`` sets the payload mass to ``m_p`` kg at ``t_c`` s
    (the controller is not told).
    """
    from mrm_cosim.arm import Arm

    chain_arm = isinstance(arm, Arm)
    n = arm.n if chain_arm else 2
    fields: dict[str, float] = {}
    m_p = arm.m_p if arm is not None else ArmParams().m_p
    # each joint's level scaled with its module (Level.per); the 2-DOF arm's two joints are
    # its one module
    mods = list(arm.joints) if chain_arm else [arm or ArmParams()] * 2
    for e in effects or []:
        f, mp = effect_values(e, amplitude, n, mods)
        fields.update(f)
        m_p = max(m_p, mp)
    fields.update(extra or {})
    if chain_arm:
        from mrm_cosim.plant import chain

        if stepper is not None or reference is not None:
            raise ValueError("stepper and reference are for the 2-DOF arm only")
        nom_arm = arm if nominal is None else nominal
        arm = _with_fields(arm, fields).replace(m_p=m_p, seed=float(seed)).validate()
        plant = _ChainPlant(arm)
        p_nom = chain.pack(nom_arm)
        x_nom = np.zeros(5 * n)

        def gravity(qd: np.ndarray) -> np.ndarray:
            x_nom[:n] = qd
            return chain.mass_and_bias(x_nom, p_nom)[1]  # at rest: the bias is gravity

        modules = list(arm.joints)
    else:
        arm = (arm or ArmParams()).replace(seed=float(seed))
        arm = arm.replace(m_p=m_p).validate()
        eff = Effects(**fields).validate()
        plant = _RefPlant(PlantStepper(arm, eff, np.zeros(10)) if stepper is None
                          else stepper(arm, eff))
        # the controller knows only the nominal model
        p_nom = pack(ArmParams() if nominal is None else nominal)

        def gravity(qd: np.ndarray) -> np.ndarray:
            *_, g1, g2 = link_terms(qd[1], 0.0, 0.0, qd[0], p_nom)
            return np.array([g1, g2])

        modules = [arm, arm]
    h = arm.h_s
    nt = int(round(duration / h)) + 1
    t = np.arange(nt) * h
    if reference is None:
        qd = trajectory(t, seed, n)
    else:
        from mrm_cosim.trajectory import excitation

        qd = excitation(reference, t, seed)
    k_change = nt if payload_change is None else int(round(payload_change[0] / h))
    ref = ArmParams()
    g = np.array([m.gamma for m in modules])
    tau_max = np.array([m.tau_max for m in modules])
    capacity = g * tau_max / (ref.gamma * ref.tau_max)
    kp, kd = KP * capacity, KD * capacity
    stems = ("tau_cmd", "current", "theta_meas", "q_meas", "q", "tau_f", "theta", "tau_sensor")
    cols = {f"{s}_{i}": np.empty(nt) for s in stems for i in range(1, n + 1)}
    sensed = ("theta_meas", "q_meas", "q", "theta", "tau_f", "tau_sensor")
    out = plant.outputs()
    th_prev = np.array([out[f"theta_meas_{i}"] for i in range(1, n + 1)])
    w_f = np.zeros(n)
    alpha = math.exp(-2 * math.pi * SPEED_FILTER_HZ * h)
    for k in range(nt):
        if k == k_change:  # a payload picked up (or dropped) mid-run
            plant.set_payload(payload_change[1])
        th = np.array([out[f"theta_meas_{i}"] for i in range(1, n + 1)])
        w_raw = (th - th_prev) / h / g
        w_f = alpha * w_f + (1 - alpha) * w_raw
        th_prev = th
        qd_dot = (qd[min(k + 1, nt - 1)] - qd[max(k - 1, 0)]) / (2 * h)
        u = kp * (qd[k] - th / g) + kd * (qd_dot - w_f) + gravity(qd[k])
        tau = np.clip(u / g, -tau_max, tau_max)
        for j in range(n):
            i = j + 1
            cols[f"tau_cmd_{i}"][k] = tau[j]
            for stem in sensed:
                cols[f"{stem}_{i}"][k] = out[f"{stem}_{i}"]
        msg = plant.advance(tau, t[k], h)
        if msg is not None:
            raise DivergenceError(msg)
        out = plant.outputs()
        for i in range(1, n + 1):
            cols[f"current_{i}"][k] = out[f"current_{i}"]
    data = {"time": t}
    data.update({f"q_ref_{j + 1}": qd[:, j] for j in range(n)})
    data.update(cols)
    return data


def joints_of(data: dict[str, np.ndarray]) -> int:
    """The joint count of a measurement dict (its ``q_ref_i`` columns)."""
    n = 0
    while f"q_ref_{n + 1}" in data:
        n += 1
    return n


def true_columns(n: int) -> tuple[str, ...]:
    """The true signals ``--with-truth`` adds for an n-joint arm."""
    return tuple(f"{s}_{i}" for s in ("q", "theta", "tau_f") for i in range(1, n + 1))


MEASURED = required_columns(2)
TRUE = true_columns(2)


def write_measurements(path: str | Path, data: dict[str, np.ndarray],
                       include_true: bool = False) -> Path:
    """Write a measurement file (``.csv`` or ``.csv.gz``), atomically."""
    import gzip

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = joints_of(data)
    names = list(required_columns(n)) + (list(true_columns(n)) if include_true else [])
    arr = np.column_stack([data[c] for c in names])
    lines = [",".join(names)]
    lines += [",".join(repr(float(v)) for v in row) for row in arr]
    text = "\n".join(lines) + "\n"
    from mrm_cosim.paths import atomic_write

    if path.name.endswith(".gz"):
        return atomic_write(path, gzip.compress(text.encode(), compresslevel=6, mtime=0))
    return atomic_write(path, text)
