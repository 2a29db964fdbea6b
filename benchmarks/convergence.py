"""Sub-step convergence study of the plant's RK4 (how N_SUB, N_COARSE and OMEGA_DT were chosen).

Two trajectories, 50 ms windows, worst error over all windows and the core's cost per sample:

1. the reference experiment (tests/data, closed loop): the plant starts from its recorded
   true state at many samples, is driven by the recorded tau_cmd, and is compared with the
   recorded true q_i and tau_f_i (an independent implementation, RK4 with 20 sub-steps);
2. an open-loop swing under the sinusoidal torque of ``plant_speed.py``, which rings joint 1 up
   to 14 Nm (the hardened flexspline beyond tau_L) and sticks joint 2: windows against this
   plant at RK4 with 80 sub-steps everywhere.

The sub-step floor of ``dynamics.stiff_substeps`` (omega dt <= OMEGA_DT) applies to every row.
"""

from __future__ import annotations

import gzip
import sys
import time
from pathlib import Path

import numpy as np
from plant_speed import torque

from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import simulate_open_loop
from mrm_cosim.plant.dynamics import simulate
from mrm_cosim.plant.model import initial_state

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from refdata import REFERENCE as DATA  # noqa: E402


def main() -> None:
    with gzip.open(DATA, "rt") as f:
        d = np.genfromtxt(f, delimiter=",", names=True)
    tau = np.column_stack([d["tau_cmd_1"], d["tau_cmd_2"]])
    starts = range(0, len(tau) - 51, 61)
    print(f"{len(starts)} windows of 50 ms; worst |error| against the reference's true signals")
    print("n_sub sub-steps per sample; n_coarse where no motor nears zero speed (0: never)")
    print(f"{'n_sub':>5s} {'n_coarse':>8s} {'q rad':>10s} {'tau_f Nm':>10s} {'us/sample':>10s}")
    for ns, nc in ((4, 0), (5, 0), (8, 0), (10, 0), (20, 0), (10, 4), (10, 3), (10, 2), (8, 3),
                   (8, 2), (6, 2), (5, 2)):
        wq = wt = 0.0
        simulate_open_loop(tau[:5], n_sub=ns, n_coarse=nc)
        t0 = time.perf_counter()
        for k in starts:
            x0 = initial_state(q0=(d["q_1"][k], d["q_2"][k]),
                               q_dot0=(d["q_dot_1"][k], d["q_dot_2"][k]),
                               theta0=(d["theta_1"][k], d["theta_2"][k]),
                               theta_dot0=(d["theta_dot_1"][k], d["theta_dot_2"][k]))
            o = simulate_open_loop(tau[k:k + 51], x0=x0, t0=d["time"][k], n_sub=ns,
                                   n_coarse=nc)
            for j in (1, 2):
                wq = max(wq, np.abs(o[f"q_{j}"] - d[f"q_{j}"][k:k + 51]).max())
                wt = max(wt, np.abs(o[f"tau_f_{j}"] - d[f"tau_f_{j}"][k:k + 51]).max())
        us = (time.perf_counter() - t0) / (len(starts) * 51) * 1e6
        print(f"{ns:5d} {nc:8d} {wq:10.2e} {wt:10.2e} {us:10.1f}")
    swing()


def swing(seconds: float = 20.0) -> None:
    """Table 2: the ringing open-loop swing against RK4 at 80 sub-steps."""
    arm = ArmParams()
    p = pack(arm, Effects())
    n = int(seconds * 1000)
    tau = torque(n + 1)[:n]
    xt, tt, _ = simulate(initial_state(gamma=arm.gamma), 0.0, tau, p, 80, 0)
    starts = range(0, n - 51, 97)
    print(f"\nopen-loop swing ({seconds:g} s of plant_speed.py's torque), {len(starts)} windows of "
          "50 ms against RK4 with 80 sub-steps")
    print(f"{'n_sub':>5s} {'n_coarse':>8s} {'q rad':>10s} {'tau_f Nm':>10s} {'us/sample':>10s}")
    for ns, nc in ((5, 0), (10, 0), (20, 0), (10, 3), (10, 2), (8, 3)):
        wq = wt = 0.0
        t0 = time.perf_counter()
        for k in starts:
            xs, tf, _ = simulate(xt[k].copy(), k * 1e-3, tau[k:k + 50], p, ns, nc)
            wq = max(wq, np.abs(xs[:, :2] - xt[k:k + 51, :2]).max())
            wt = max(wt, np.abs(tf - tt[k:k + 51]).max())
        us = (time.perf_counter() - t0) / (len(starts) * 50) * 1e6
        print(f"{ns:5d} {nc:8d} {wq:10.2e} {wt:10.2e} {us:10.1f}")


if __name__ == "__main__":
    main()
