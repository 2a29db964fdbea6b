"""Sub-step convergence of the N-joint chain's RK4 (``mrm_cosim.plant.chain``) on the example
arms: worst error over 50 ms windows against a fine RK4 reference, and what the floors cost.

Run: ``.venv/bin/python benchmarks/arm_convergence.py [--seconds 2] [--arm FILE ...]``
(default ``example_3joint.toml`` and ``example_6joint.toml``).

For each arm and each open-loop torque (both start from rest, hanging):

* ``sines``: ``arm_plant_speed.py``'s sum of sinusoids at 0.4 of its amplitude (a fraction of
  each module's ``tau_max``; at full amplitude the open-loop arms flail into flexspline torques
  the fine reference no longer resolves, see the printed self-check);
* ``steps``: a square wave of 4 % of each ``tau_max`` per joint (torque steps ring the
  torsional modes).

The reference is this chain at 80 sub-steps everywhere (``n_coarse = 0``); its self-check is
the largest difference from 160 sub-steps over the whole run. Each window starts from the
reference state and runs the scheme of ``(n_sub, n_coarse)`` (default ``(10, 3)``, the
plant's). Printed per row: worst ``|q|`` and ``|tau_f|`` errors over the windows (acceptance
bounds of docs/integrator.md: 2e-6 rad, 5e-3 Nm), the mean RK4 sub-steps per sample of the
scheme over the run, and the mean stiffness floor (``chain.stiff_substeps``) alone. Prints,
never fails.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from arm_plant_speed import torque  # noqa: E402 - this folder is on sys.path as a script

from mrm_cosim.arm import default_arm_path, load_arm
from mrm_cosim.plant import chain

ARMS = Path(default_arm_path()).parent
WINDOW = 50  # samples (50 ms at h_s = 1 ms)
SCHEMES = ((10, 3), (20, 0))


def torques(arm, k: int) -> dict[str, np.ndarray]:
    t = np.arange(k) * arm.h_s
    steps = np.column_stack([0.04 * j.tau_max * np.sign(np.sin(2 * np.pi * (1.3 + 0.37 * i) * t
                                                                + i))
                             for i, j in enumerate(arm.joints)])
    return {"sines": 0.4 * torque(arm, k), "steps": np.ascontiguousarray(steps)}


def substeps(arm, p: np.ndarray, tau: np.ndarray, n_sub: int, n_coarse: int
             ) -> tuple[float, float]:
    """Mean sub-steps per sample of the scheme and mean stiffness floor, over the run."""
    n = arm.n
    x = chain.initial_state(n, gamma=chain.gammas(arm))
    hint = np.zeros(4 * n)
    ws = chain.work_space(n)
    tm = np.empty(n)
    total = floor = 0
    for k in range(tau.shape[0]):
        chain.motor_torque_into(tau[k], p, tm)
        total += chain.step_ws(k * arm.h_s, x, tm, p, arm.h_s, n_sub, n_coarse, hint, ws)
        floor += chain.stiff_substeps(p, hint, arm.h_s)  # hint of the state just reached
    return total / tau.shape[0], floor / tau.shape[0]


def study(arm_file: Path, seconds: float) -> None:
    arm = load_arm(arm_file)
    n = arm.n
    p = chain.pack(arm)
    k = int(round(seconds / arm.h_s))
    x0 = chain.initial_state(n, gamma=chain.gammas(arm))
    print(f"\n{arm_file.name}: {n} joints, {seconds:g} s, windows of {WINDOW} samples")
    print(f"{'torque':6s} {'n_sub':>5s} {'n_coarse':>8s} {'q rad':>10s} {'tau_f Nm':>10s} "
          f"{'sub/sample':>10s} {'stiff floor':>11s}")
    for name, tau in torques(arm, k).items():
        xr, tr, done = chain.simulate(x0, 0.0, tau, p, 80, 0)
        x2, t2, done2 = chain.simulate(x0, 0.0, tau, p, 160, 0)
        if min(done, done2) < k:
            print(f"{name}: the reference diverged at sample {min(done, done2)}")
            continue
        print(f"{name}: reference self-check (80 vs 160 sub-steps) "
              f"{np.abs(x2[:, :n] - xr[:, :n]).max():.1e} rad, {np.abs(t2 - tr).max():.1e} Nm;"
              f" largest |tau_f| {np.abs(tr).max():.2f} Nm")
        for ns, nc in SCHEMES:
            wq = wt = 0.0
            for s in range(0, k - WINDOW, WINDOW):
                xs, tf, d = chain.simulate(xr[s].copy(), s * arm.h_s,
                                           np.ascontiguousarray(tau[s:s + WINDOW]), p, ns, nc)
                if d < WINDOW:
                    wq = wt = np.inf
                    break
                wq = max(wq, float(np.abs(xs[:, :n] - xr[s:s + WINDOW + 1, :n]).max()))
                wt = max(wt, float(np.abs(tf - tr[s:s + WINDOW + 1]).max()))
            mean, floor = substeps(arm, p, tau, ns, nc)
            print(f"{name:6s} {ns:5d} {nc:8d} {wq:10.2e} {wt:10.2e} {mean:10.1f} {floor:11.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated time (default 2)")
    ap.add_argument("--arm", action="append", default=None, type=Path,
                    help="arm file (repeat; default the 3- and 6-joint examples)")
    args = ap.parse_args()
    for f in args.arm or [ARMS / "example_3joint.toml", ARMS / "example_6joint.toml"]:
        study(f, args.seconds)


if __name__ == "__main__":
    main()
