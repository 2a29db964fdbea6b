"""Accuracy and speed of every torque estimator on the reference experiment.

Prints, per joint, the RMS error vs the true ``tau_f`` of every method with its default
parameters, the best-tuned second-order low-pass (grid over omega, zeta, tuned per data set and
per joint), the ratios of the issue's targets, and the median per-step time of
``TorqueEstimator.step`` for each method. ``--closed-loop SECONDS`` also evaluates the paper's
closed-loop scenario (``mrm_cosim.monolithic.run_closed_loop(SECONDS)``, RARKF with the default
parameters in the loop; every method then runs offline over its recorded samples). ``--tune``
repeats the grid searches behind the defaults of ``EstimatorParams`` (documented in its module
docstring) on every data set evaluated.

Usage: ``python benchmarks/estimator_accuracy.py [--closed-loop 80] [--tune] [--data PATH]``
"""

from __future__ import annotations

import argparse
import gzip
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from mrm_cosim.estimator import METHODS, EstimatorParams, TorqueEstimator, estimate, lowpass_design

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from refdata import REFERENCE as DATA  # noqa: E402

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


def _joints(d) -> dict[int, tuple[np.ndarray, ...]]:
    return {
        j: tuple(
            np.asarray(d[f"{c}_{j}"], dtype=float)
            for c in ("theta_meas", "q_meas", "current", "tau_f")
        )
        for j in (1, 2)
    }


def tune(datasets: dict[str, dict], h: float) -> None:
    """Grid searches behind the defaults; objective: the worst ratio to the best low-pass over
    every (data set, joint)."""
    sets = {(name, j): v for name, d in datasets.items() for j, v in _joints(d).items()}
    print(
        "\nTuning on "
        + ", ".join(datasets)
        + " (objective: the worst (data set, joint) ratio to its own best-tuned low-pass)"
    )
    tm = {k: estimate(0, *v[:3])[1] for k, v in sets.items()}
    best = {}
    for k, v in sets.items():
        best[k] = min(
            rms(lowpass(tm[k], 2 * math.pi * f, z, h) - v[3]) for f in LP_F for z in LP_ZETA
        )
    for m, names, values in (
        (
            4,
            ("W", "V", "rho", "sigma"),
            (
                (1e-8, 1e-7, 1e-6, 1e-5),
                (0.02, 0.026, 0.032, 0.04),
                (0.0, 0.3, 1.0, 10.0, 100.0),
                (0.0, 2.0, 2.5, 3.0),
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
            r = {k: rms(estimate(m, *v[:3], **kw)[0] - v[3]) / best[k] for k, v in sets.items()}
            res.append((max(r.values()), kw, r))
        res.sort(key=lambda t: t[0])
        for worst, kw, r in res[:5]:
            ratios = " ".join(f"{n}{j} {x:.3f}" for (n, j), x in r.items())
            print(f"  method {m}: {kw}: worst {worst:.3f} ({ratios})")


def evaluate(d, label: str, timing: bool) -> dict[int, dict[str, float]]:
    """Print the table of every method and the best-tuned low-pass for one data set."""
    p = EstimatorParams()
    h = p.h_s
    table: dict[int, dict[str, float]] = {}
    lp_best = {}
    for j, (th, q, cur, tf) in _joints(d).items():
        row = {}
        for m, name in METHODS.items():
            tau_hat, tm, mode = estimate(m, th, q, cur)
            row[name] = rms(tau_hat - tf)
            row[f"{name}_robust"] = float(np.mean(mode))
        grid = [(rms(lowpass(tm, 2 * math.pi * f, z, h) - tf), f, z) for f in LP_F for z in LP_ZETA]
        lp_best[j] = min(grid)
        table[j] = row
    w = 26
    print(f"\n{label}: {len(d['theta_meas_1'])} samples at {1 / h:g} Hz")
    print(
        f"{'RMS error vs true tau_f [Nm]':<{w}}{'joint 1':>10}{'joint 2':>10}"
        f"{'robust (j1/j2)':>17}" + (f"{'step time':>12}" if timing else "")
    )
    for m, name in METHODS.items():
        rob = (
            f"{table[1][name + '_robust']:.2f}/{table[2][name + '_robust']:.2f}"
            if m in (3, 4, 5)
            else ""
        )
        tcol = f"{step_time(m, d) * 1e6:>9.2f} us" if timing else ""
        print(f"{f'{m} {name}':<{w}}{table[1][name]:>10.4f}{table[2][name]:>10.4f}{rob:>17}{tcol}")
    print(f"{'best-tuned low-pass':<{w}}{lp_best[1][0]:>10.4f}{lp_best[2][0]:>10.4f}")
    for j in (1, 2):
        print(
            f"  joint {j} best low-pass: f = {lp_best[j][1]:g} Hz "
            f"(omega = {2 * math.pi * lp_best[j][1]:.1f} rad/s), zeta = {lp_best[j][2]:g}"
            f"  (grid f {LP_F[0]:g}..{LP_F[-1]:g} Hz x zeta {LP_ZETA[0]:g}..{LP_ZETA[-1]:g})"
        )
    print("ratios to the best-tuned low-pass (targets: rarkf <= 1, < kalman; rarkf_ke <= 0.5):")
    ok = True
    for j in (1, 2):
        b = lp_best[j][0]
        r = {k: table[j][k] / b for k in ("rarkf", "kalman", "rarkf_ke")}
        passed = r["rarkf"] <= 1.0 and r["rarkf"] < r["kalman"] and r["rarkf_ke"] <= 0.5
        ok &= passed
        print(
            f"  joint {j}: rarkf {r['rarkf']:.3f}, kalman {r['kalman']:.3f},"
            f" rarkf_ke {r['rarkf_ke']:.3f}  {'ok' if passed else 'FAIL'}"
        )
    table[0] = {"ok": float(ok)}
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--tune", action="store_true", help="repeat the tuning grids (minutes)")
    ap.add_argument(
        "--closed-loop",
        type=float,
        metavar="SECONDS",
        default=0.0,
        help="also evaluate on the paper's closed-loop run of this length (RARKF in the loop)",
    )
    args = ap.parse_args()
    with gzip.open(args.data, "rt") as f:
        d = np.genfromtxt(f, delimiter=",", names=True)
    datasets: dict[str, dict] = {"reference": {n: d[n] for n in d.dtype.names}}
    p = EstimatorParams()
    print(
        f"defaults: W={p.W:g} V={p.V:g} rho={p.rho:g} sigma={p.sigma:g} | low-pass "
        f"f={p.omega / 2 / math.pi:g} Hz zeta={p.zeta:g} | method 5: W5={p.W5:g} V5={p.V5:g}"
        f" rho5={p.rho5:g} sigma5={p.sigma5:g} A_ke={p.A_ke:g} ke_adapt={p.ke_adapt}"
    )
    evaluate(datasets["reference"], f"Reference experiment {args.data.name}", timing=True)
    if args.closed_loop > 0:
        from mrm_cosim.monolithic import run_closed_loop

        t0 = time.perf_counter()
        res = run_closed_loop(args.closed_loop)
        dt = time.perf_counter() - t0
        if bool(res["diverged"]):
            raise SystemExit("the closed-loop run diverged")
        datasets["closed_loop"] = res
        evaluate(
            res,
            f"Paper closed loop run_closed_loop({args.closed_loop:g}) ({dt:.1f} s), methods "
            "run offline on its recorded samples (method 4 = the loop's own tau_hat)",
            timing=False,
        )
    if args.tune:
        tune(datasets, p.h_s)


if __name__ == "__main__":
    main()
