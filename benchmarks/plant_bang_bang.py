"""The 2-DOF plant under commands that slam its motors through zero every sample: cost and
accuracy of the fast-reversal floor and its cap (docs/integrator.md, "Fast reversals").

Run: ``.venv/bin/python benchmarks/plant_bang_bang.py [--samples 500]``. For each motor torque
limit and switching period, both joints get ``+-tau_max`` (opposite signs) switched every
``period`` samples from rest; printed are the wall time per 1000 samples (best of 2) with the
default sub-steps, and the largest link-angle difference to the same run at ``n_sub = 1280``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mrm_cosim.params import ArmParams
from mrm_cosim.plant.model import simulate_open_loop

CASES = ((0.12, 1), (0.12, 2), (1.2, 1), (12.0, 1))  # (tau_max N.m, period in samples)


def run(tau_max: float, n: int, period: int, n_sub: int, reps: int) -> tuple[float, dict]:
    arm = ArmParams(tau_max=tau_max)
    k = np.arange(n)
    sq = np.where((k // period) % 2 == 0, 1.0, -1.0) * tau_max
    tau = np.stack([sq, -sq], axis=1)
    best, res = np.inf, {}
    for _ in range(reps):
        t0 = time.perf_counter()
        res = simulate_open_loop(tau, arm, n_sub=n_sub)
        best = min(best, time.perf_counter() - t0)
    return best, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=500, help="samples per run (default 500)")
    n = ap.parse_args().samples
    if n < 2:
        ap.error(f"--samples {n}: must be at least 2")
    run(0.12, 2, 1, 10, 1)  # compile first
    for tau_max, period in CASES:
        t, r = run(tau_max, n, period, 10, 2)
        _, fine = run(tau_max, n, period, 1280, 1)
        err = max(float(np.abs(r[f"q_{i}"] - fine[f"q_{i}"]).max()) for i in (1, 2))
        print(f"tau_max {tau_max:g} N.m, switched every {period} sample(s): "
              f"{1e3 * t * 1000 / n:.1f} ms per 1000 samples; largest q difference to "
              f"n_sub = 1280: {err:.2e} rad")


if __name__ == "__main__":
    main()
