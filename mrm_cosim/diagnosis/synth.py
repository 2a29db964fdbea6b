"""Synthetic measurement files from the plant, with hidden effects (``mrm-cosim synth``).

The arm tracks a sum of sinusoids on both joints under a motor-side PD controller with gravity
feed-forward (as the reference experiment ``tests/data/reference_nominal.csv.gz`` was made),
so that the data hold
velocity reversals, a range of positions and torques and many motor revolutions. The effects are
set from one relative ``amplitude`` (1 = the medium level of :data:`MEDIUM`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mrm_cosim.params import EFFECT_NAMES, IDX, ArmParams, Effects, pack
from mrm_cosim.plant.dynamics import link_terms
from mrm_cosim.plant.effects import BY_NAME, EFFECTS
from mrm_cosim.plant.stepper import PlantStepper

#: effect name -> (field stem -> value at amplitude 1, per joint), from the effect definitions
#: (``plant/effects.py``, their :class:`~mrm_cosim.plant.effects.Level`). Fields not listed keep
#: their defaults. The level is chosen so that a medium effect moves the residuals several times
#: above the sensor noise and a small one (amplitude 0.5) still does.
MEDIUM: dict[str, dict[str, float]] = {
    e.name: {p.stem: p.level.value for p in e.params if p.level is not None} for e in EFFECTS}


def effect_values(effect: str, amplitude: float = 1.0, n: int = 2
                  ) -> tuple[dict[str, float], float]:
    """Effect fields ``{stem}_{i}`` (every joint i = 1..n, the same level) and payload mass for
    ``effect`` at ``amplitude``."""
    if effect != "none" and effect not in EFFECT_NAMES:
        raise ValueError(f"unknown effect {effect!r}; known: none, {', '.join(EFFECT_NAMES)}")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be a positive number, got {amplitude!r}")
    fields: dict[str, float] = {}
    m_p = 0.0
    if effect == "none":
        return fields, m_p
    for p in BY_NAME[effect].params:
        lev = p.level
        if lev is None:
            continue
        val = lev.value * amplitude if lev.scales else lev.value
        if lev.relative:
            val = 1.0 + val
        val = max(val, lev.lo)
        if p.arm_field:
            m_p = val
            continue
        for j in range(1, n + 1):
            fields[f"{p.stem}_{j}"] = val
    return fields, m_p


def trajectory(t: np.ndarray, seed: int) -> np.ndarray:
    """Desired link angles (N x 2): sums of three sinusoids per joint, ramped in over 1 s."""
    rng = np.random.default_rng(seed + 1000)
    q = np.zeros((len(t), 2))
    ramp = np.clip(t / 1.0, 0, 1) ** 2 * (3 - 2 * np.clip(t / 1.0, 0, 1))
    for j, amp in enumerate((0.7, 0.8)):
        freqs = rng.uniform(0.08, 0.6, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        amps = amp * rng.dirichlet(np.ones(3))
        for a, f, ph in zip(amps, freqs, phases, strict=True):
            q[:, j] += a * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph))
        q[:, j] += (0.3 if j == 0 else -0.2) * np.sin(2 * np.pi * 0.013 * t)  # slow drift of
        # the working point so that positions cover a range
    return q * ramp[:, None]


def synthesize(effects: list[str] | None = None, amplitude: float = 1.0, seed: int = 0,
               duration: float = 60.0, arm: ArmParams | None = None,
               extra: dict[str, float] | None = None, stepper=None,
               reference: str | None = None, nominal: ArmParams | None = None,
               payload_change: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """Run the closed-loop experiment; returns the measurement columns plus the true signals.

    ``stepper`` (optional) builds the plant from ``(arm, effects)`` instead of
    :class:`~mrm_cosim.plant.stepper.PlantStepper` (``advance`` and ``outputs`` as there): the
    alternative-form data of :mod:`~mrm_cosim.diagnosis.alien` are made this way.
    ``reference`` (optional) is an excitation kind of :func:`mrm_cosim.trajectory.excitation`
    (seeded with ``seed``) instead of this module's sums of sinusoids; ``nominal`` is the arm
    whose gravity the controller feeds forward (default: the reference arm, ``ArmParams()``);
    ``payload_change = (t_c, m_p)`` sets the payload mass to ``m_p`` kg at ``t_c`` s (the
    controller is not told).
    """
    arm = (arm or ArmParams()).replace(seed=float(seed))
    fields: dict[str, float] = {}
    m_p = arm.m_p
    for e in effects or []:
        f, mp = effect_values(e, amplitude)
        fields.update(f)
        m_p = max(m_p, mp)
    fields.update(extra or {})
    arm = arm.replace(m_p=m_p).validate()
    eff = Effects(**fields).validate()
    st = PlantStepper(arm, eff, np.zeros(10)) if stepper is None else stepper(arm, eff)
    n = int(round(duration / arm.h_s)) + 1
    t = np.arange(n) * arm.h_s
    if reference is None:
        qd = trajectory(t, seed)
    else:
        from mrm_cosim.trajectory import excitation

        qd = excitation(reference, t, seed)
    # the controller knows only the nominal model
    nominal = pack(ArmParams() if nominal is None else nominal)
    k_change = n if payload_change is None else int(round(payload_change[0] / arm.h_s))
    g = arm.gamma
    kp, kd = 400.0, 12.0  # link-side PD on theta/gamma, Nm/rad and Nm s/rad
    cols = {k: np.empty(n) for k in ("tau_cmd_1", "tau_cmd_2", "current_1", "current_2",
                                      "theta_meas_1", "theta_meas_2", "q_meas_1", "q_meas_2",
                                      "q_1", "q_2", "tau_f_1", "tau_f_2", "theta_1", "theta_2",
                                      "tau_sensor_1", "tau_sensor_2")}
    out = st.outputs()
    th_prev = np.array([out["theta_meas_1"], out["theta_meas_2"]])
    w_f = np.zeros(2)
    alpha = math.exp(-2 * math.pi * 150.0 * arm.h_s)  # speed filter at 150 Hz
    cur = np.zeros(2)
    for k in range(n):
        if k == k_change:  # a payload picked up (or dropped) mid-run
            st.p[IDX["m_p"]] = float(payload_change[1])
        th = np.array([out["theta_meas_1"], out["theta_meas_2"]])
        w_raw = (th - th_prev) / arm.h_s / g
        w_f = alpha * w_f + (1 - alpha) * w_raw
        th_prev = th
        *_, g1, g2 = link_terms(qd[k, 1], 0.0, 0.0, qd[k, 0], nominal)
        qd_dot = (qd[min(k + 1, n - 1)] - qd[max(k - 1, 0)]) / (2 * arm.h_s)
        u = kp * (qd[k] - th / g) + kd * (qd_dot - w_f) + np.array([g1, g2])
        tau = np.clip(u / g, -arm.tau_max, arm.tau_max)
        for j in (0, 1):
            i = j + 1
            cols[f"tau_cmd_{i}"][k] = tau[j]
            cols[f"theta_meas_{i}"][k] = out[f"theta_meas_{i}"]
            cols[f"q_meas_{i}"][k] = out[f"q_meas_{i}"]
            cols[f"q_{i}"][k] = out[f"q_{i}"]
            cols[f"theta_{i}"][k] = out[f"theta_{i}"]
            cols[f"tau_f_{i}"][k] = out[f"tau_f_{i}"]
            cols[f"tau_sensor_{i}"][k] = out[f"tau_sensor_{i}"]
        msg = st.advance(float(tau[0]), float(tau[1]), t[k], arm.h_s)
        if msg is not None:
            raise RuntimeError(msg)
        out = st.outputs()
        cur[:] = out["current_1"], out["current_2"]
        cols["current_1"][k], cols["current_2"][k] = cur
    data = {"time": t, "q_ref_1": qd[:, 0], "q_ref_2": qd[:, 1]}
    data.update(cols)
    return data


MEASURED = ("time", "q_ref_1", "q_ref_2", "tau_cmd_1", "tau_cmd_2", "current_1", "current_2",
            "theta_meas_1", "theta_meas_2", "q_meas_1", "q_meas_2")
TRUE = ("q_1", "q_2", "theta_1", "theta_2", "tau_f_1", "tau_f_2")


def write_measurements(path: str | Path, data: dict[str, np.ndarray],
                       include_true: bool = False) -> Path:
    """Write a measurement file (``.csv`` or ``.csv.gz``), atomically."""
    import gzip

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(MEASURED) + (list(TRUE) if include_true else [])
    arr = np.column_stack([data[c] for c in names])
    lines = [",".join(names)]
    lines += [",".join(repr(float(v)) for v in row) for row in arr]
    text = "\n".join(lines) + "\n"
    from mrm_cosim.paths import atomic_write

    if path.name.endswith(".gz"):
        return atomic_write(path, gzip.compress(text.encode(), compresslevel=6, mtime=0))
    return atomic_write(path, text)
