"""Stored runs of the 2-DOF plant as it was before the N-joint chain (``tests/data/
plant_2dof_run.npz``, made from ``mrm_cosim.plant.dynamics`` at commit 8df64ec), so that
``tests/test_chain.py`` checks the chain against today's plant, not against itself.

Each run starts from rest under a motor-side PD controller (:func:`command`) tracking a sum of
sinusoids: ``nominal`` (reference model, 1 s), ``effects`` (nine effects on, different per
joint, and a payload, 1 s) and ``backlash`` (0.3 s: the dead zone amplifies rounding
differences about ten times faster than the rest). A closed loop, because open loop the
reference arm amplifies any difference (the negative damping of its Stribeck friction): two
correct implementations that differ only in rounding (1e-16) part by 1e-12 rad within 0.35 s
and by 1e-9 within 0.6 s. Regenerate with
``PYTHONPATH=$PWD python tests/twodof_run.py`` (see ``tests/data/README.md``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FILE = Path(__file__).resolve().parent / "data" / "plant_2dof_run.npz"
N_SAMPLES = 1000
#: the effects run: nine of the twelve effects, different per joint (hyst_k is low: the run was
#: stored before the plant had a floor for the Dahl state's pole, hyst_k |v| / hyst_tau, and
#: with the default 2000 N.m/rad it diverged then, see docs/integrator.md)
EFFECTS = dict(hyst_tau_1=0.1, hyst_k_1=200.0, ke_A_1=3e-5, ke_n_1=1.0,
               stiff_scale_2=0.8, stiff_c3_1=1e-6, cog_A_2=0.002, strib_f_1=0.001,
               fc_delta_2=0.001, b_delta_1=0.001, pf_A_2=0.0005, drift_a_1=0.3,
               drift_tau_1=0.5, link_inertia_scale_2=1.2, motor_inertia_scale_1=0.9,
               kt_scale_2=1.05)
PAYLOAD = 0.2  # kg, m_p in the effects run
KP, KD, GAMMA = 0.02, 3e-4, 100.0  # N.m/rad and N.m.s/rad on the motor shaft


def command(t: float, x: np.ndarray, n: int) -> np.ndarray:
    """Motor torques of the PD law for state ``x`` (layout q, theta, q_dot, theta_dot, z)."""
    out = np.empty(n)
    for j in range(n):
        w = 2.0 * math.pi * (0.7 + 0.4 * j)
        a = 0.4 / (j + 1)
        qd, qd_dot = a * math.sin(w * t), a * w * math.cos(w * t)
        out[j] = (KP * (GAMMA * qd - x[n + j]) + KD * (GAMMA * qd_dot - x[3 * n + j]))
    return out


def closed_loop(step, x0: np.ndarray, n: int, samples: int, h: float = 1e-3) -> np.ndarray:
    """States at the ``samples + 1`` sample times: ``step(t, x, tau_cmd)`` advances ``x`` in
    place by one sample with the command of the state at its start held."""
    xs = np.empty((samples + 1, x0.size))
    x = x0.copy()
    xs[0] = x
    for k in range(samples):
        step(k * h, x, command(k * h, x, n))
        xs[k + 1] = x
    return xs


def today(arm, effects, samples: int) -> np.ndarray:
    """The run of ``mrm_cosim.plant.dynamics`` (the 2-DOF kernels)."""
    from mrm_cosim.params import pack
    from mrm_cosim.plant import dynamics as d

    p = pack(arm, effects)
    hint, ws = np.zeros(d.N_HINT), d.work_space()

    def step(t, x, tau):
        d.step_ws(t, x, d.motor_torque(tau, p), p, arm.h_s, d.N_SUB, d.N_COARSE, hint, ws)

    return closed_loop(step, np.zeros(d.N_STATE), 2, samples)


def cases():
    from mrm_cosim.params import ArmParams, Effects

    return {"nominal": (ArmParams(), Effects(), N_SAMPLES),
            "effects": (ArmParams(m_p=PAYLOAD), Effects(**EFFECTS), N_SAMPLES),
            "backlash": (ArmParams(), Effects(backlash_2=2e-4, backlash_1=5e-5), 300)}


def load() -> dict[str, np.ndarray]:
    with np.load(FILE) as f:
        return dict(f)


if __name__ == "__main__":
    np.savez_compressed(FILE, **{name: today(a, e, k) for name, (a, e, k) in cases().items()})
