"""Accuracy and speed of every torque estimator on the reference experiment.

Prints, per joint, the RMS error vs the true ``tau_f`` of every method with its default
parameters, the best-tuned second-order low-pass (grid over omega, zeta), and the median
per-step time of ``TorqueEstimator.step`` for each method. ``--tune`` also repeats the grid
searches behind the defaults of ``EstimatorParams`` (documented in its module docstring).

Usage: ``python benchmarks/estimator_accuracy.py [--tune] [--data PATH]``
"""

from __future__ import annotations

import argparse
import gzip
import itertools
import math
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from mrm_cosim.estimator import METHODS, EstimatorParams, TorqueEstimator, estimate, lowpass_design

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference_nominal.csv.gz"
LP_F = (
    1.0,
    1.5,
    2.0,
    3.0,
    4.0,
    5.0,
    7.0,
    10.0,
    15.0,
    20.0,
    30.0,
    50.0,
    70.0,
    100.0,
    150.0,
    200.0,
)  # Hz
# up to strongly over-damped: the best low-pass here tends to the first-order limit
LP_ZETA = (0.5, 0.707, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0, 50.0)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def lowpass(tm: np.ndarray, omega: float, zeta: float, h: float) -> np.ndarray:
    """The method-1 filter (same ZOH design and start at rest) run with scipy, for grids."""
    b0, b1, b2, a1, a2 = lowpass_design(omega, zeta, h)
    b, a = [b0, b1, b2], [1.0, a1, a2]
    return lfilter(b, a, tm, zi=lfilter_zi(b, a) * tm[0])[0]


def step_time(method: int, d: np.ndarray, n: int = 5000) -> float:
    est = TorqueEstimator(method=method)
    th, q, i = (d[c][:n].tolist() for c in ("theta_meas_1", "q_meas_1", "current_1"))
    step = est.step
    for k in range(200):
        step(th[k], q[k], i[k])
    t = np.empty(n)
    clock = time.perf_counter
    for k in range(n):
        t0 = clock()
        step(th[k], q[k], i[k])
        t[k] = clock() - t0
    return float(np.median(t))


def tune(d: np.ndarray, h: float) -> None:
    joints = {
        j: tuple(d[f"{c}_{j}"] for c in ("theta_meas", "q_meas", "current", "tau_f"))
        for j in (1, 2)
    }
    print("\nTuning (objective: the worse joint's ratio to that joint's best-tuned low-pass)")
    tm = {j: estimate(0, *joints[j][:3])[1] for j in (1, 2)}
    grid = {
        (f, z): [rms(lowpass(tm[j], 2 * math.pi * f, z, h) - joints[j][3]) for j in (1, 2)]
        for f in LP_F
        for z in LP_ZETA
    }
    best = [min(v[k] for v in grid.values()) for k in (0, 1)]
    key = min(grid, key=lambda g: max(grid[g][0] / best[0], grid[g][1] / best[1]))
    print(
        f"  low-pass one setting for both joints: f = {key[0]} Hz, zeta = {key[1]}: "
        f"RMS {grid[key][0]:.4f} / {grid[key][1]:.4f} Nm"
    )
    for m, names, values in (
        (
            4,
            ("W", "V", "rho", "sigma"),
            (
                (3e-7, 1e-6, 3e-6, 1e-5),
                (1e-2, 2e-2, 3e-2),
                (10.0, 30.0, 100.0, 300.0),
                (1.0, 2.0, 3.0),
            ),
        ),
        (
            5,
            ("W5", "V5", "rho5", "sigma5"),
            ((3e-5, 1e-4, 3e-4), (5e-4, 1e-3, 2e-3), (3.0, 10.0, 30.0), (1.0, 2.0, 5.0)),
        ),
    ):
        res = []
        for vals in itertools.product(*values):
            kw = dict(zip(names, vals, strict=True))
            r = [rms(estimate(m, *joints[j][:3], **kw)[0] - joints[j][3]) for j in (1, 2)]
            res.append((max(r[0] / best[0], r[1] / best[1]), kw, r))
        res.sort(key=lambda t: t[0])
        for worst, kw, r in res[:3]:
            print(f"  method {m}: {kw}: RMS {r[0]:.4f} / {r[1]:.4f} Nm (ratio {worst:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--tune", action="store_true", help="repeat the tuning grids (minutes)")
    args = ap.parse_args()
    with gzip.open(args.data, "rt") as f:
        d = np.genfromtxt(f, delimiter=",", names=True)
    p = EstimatorParams()
    h = p.h_s
    print(f"Reference experiment {args.data.name}: {len(d)} samples at {1 / h:g} Hz\n")
    print(
        f"defaults: W={p.W:g} V={p.V:g} rho={p.rho:g} sigma={p.sigma:g} | low-pass "
        f"f={p.omega / 2 / math.pi:g} Hz zeta={p.zeta:g} | method 5: W5={p.W5:g} V5={p.V5:g}"
        f" rho5={p.rho5:g} sigma5={p.sigma5:g} A_ke={p.A_ke:g} ke_adapt={p.ke_adapt}\n"
    )
    table: dict[int, dict[str, float]] = {}
    lp_best = {}
    for j in (1, 2):
        cols = tuple(d[f"{c}_{j}"] for c in ("theta_meas", "q_meas", "current"))
        tf = d[f"tau_f_{j}"]
        row = {}
        for m, name in METHODS.items():
            tau_hat, tm, mode = estimate(m, *cols)
            row[name] = rms(tau_hat - tf)
            row[f"{name}_robust"] = float(np.mean(mode))
        grid = [(rms(lowpass(tm, 2 * math.pi * f, z, h) - tf), f, z) for f in LP_F for z in LP_ZETA]
        lp_best[j] = min(grid)
        table[j] = row
    w = 26
    print(
        f"{'RMS error vs true tau_f [Nm]':<{w}}{'joint 1':>10}{'joint 2':>10}"
        f"{'robust (j1/j2)':>17}{'step time':>12}"
    )
    for m, name in METHODS.items():
        t = step_time(m, d)
        rob = (
            f"{table[1][name + '_robust']:.2f}/{table[2][name + '_robust']:.2f}"
            if m in (3, 4, 5)
            else ""
        )
        print(
            f"{f'{m} {name}':<{w}}{table[1][name]:>10.4f}{table[2][name]:>10.4f}{rob:>17}"
            f"{t * 1e6:>9.2f} us"
        )
    print(f"{'best-tuned low-pass':<{w}}{lp_best[1][0]:>10.4f}{lp_best[2][0]:>10.4f}")
    for j in (1, 2):
        print(
            f"  joint {j} best low-pass: f = {lp_best[j][1]:g} Hz "
            f"(omega = {2 * math.pi * lp_best[j][1]:.1f} rad/s), zeta = {lp_best[j][2]:g}"
            f"  (grid f {LP_F[0]:g}..{LP_F[-1]:g} Hz x zeta {LP_ZETA[0]:g}..{LP_ZETA[-1]:g})"
        )
    print("\nratios to the best-tuned low-pass (target: method 5 <= 0.5, RARKF <= 1):")
    for j in (1, 2):
        b = lp_best[j][0]
        print(
            f"  joint {j}: rarkf {table[j]['rarkf'] / b:.3f}, kalman {table[j]['kalman'] / b:.3f},"
            f" rarkf_ke {table[j]['rarkf_ke'] / b:.3f}"
        )
    if args.tune:
        tune(d, h)


if __name__ == "__main__":
    main()
