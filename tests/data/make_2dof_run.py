"""Write ``tests/data/plant_2dof_run.npz``: runs of the 2-DOF plant as it was before the N-joint
chain (``mrm_cosim.plant.dynamics``, commit 8df64ec), stored so that ``tests/test_chain.py``
checks the chain against today's plant and not against itself. Run from the repository root::

    PYTHONPATH=$PWD python tests/data/make_2dof_run.py

Two runs of 1 s from rest, driven open loop by the first 1000 commanded torques of the
reference experiment (``reference_nominal.csv.gz``): ``nominal`` (reference model) and
``effects`` (several effects on, different per joint).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from refdata import load_reference  # noqa: E402

from mrm_cosim.params import ArmParams, Effects  # noqa: E402
from mrm_cosim.plant.model import simulate_open_loop  # noqa: E402

N_SAMPLES = 1000
#: the effects run: ten of the twelve effects, different per joint
EFFECTS = dict(hyst_tau_1=0.05, hyst_k_1=3000.0, backlash_2=2e-4, ke_A_1=3e-5, ke_n_1=1.0,
               stiff_scale_2=0.8, stiff_c3_1=1e-6, cog_A_2=0.002, strib_f_1=0.001,
               fc_delta_2=0.001, b_delta_1=0.001, pf_A_2=0.0005, drift_a_1=0.3,
               drift_tau_1=0.5, link_inertia_scale_2=1.2, motor_inertia_scale_1=0.9,
               kt_scale_2=1.05)
PAYLOAD = 0.2  # kg, m_p in the effects run


def runs() -> dict[str, np.ndarray]:
    ref = load_reference()
    tau = np.column_stack([ref["tau_cmd_1"][:N_SAMPLES], ref["tau_cmd_2"][:N_SAMPLES]])
    out = {"tau_cmd": tau}
    cases = {"nominal": (ArmParams(), Effects()),
             "effects": (ArmParams(m_p=PAYLOAD), Effects(**EFFECTS))}
    for name, (arm, eff) in cases.items():
        r = simulate_open_loop(tau, arm=arm, effects=eff, seed=7)
        out[f"{name}_state"] = r["state"]
        out[f"{name}_tau_f"] = np.column_stack([r["tau_f_1"], r["tau_f_2"]])
        out[f"{name}_current"] = np.column_stack([r["current_1"], r["current_2"]])
    return out


if __name__ == "__main__":
    np.savez_compressed(HERE / "plant_2dof_run.npz", **runs())
