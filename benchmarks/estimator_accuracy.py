"""Accuracy and speed of every torque estimator on the reference experiment.

Prints, per joint, the RMS error vs the true ``tau_f`` of every method with its default
parameters, the best-tuned second-order low-pass (grid over omega, zeta, tuned per data set and
per joint), the ratios of the issue's targets, and the median per-step time of
``TorqueEstimator.step`` for each method. ``--closed-loop SECONDS`` also evaluates the paper's
closed-loop scenario (``mrm_cosim.monolithic.run_closed_loop(SECONDS)``, RARKF with the default
parameters in the loop; every method then runs offline over its recorded samples).
``--fmu-timing`` times one ``fmi2DoStep`` of the estimator FMU (the < 50 us target of issue
12). The defaults are not tuned on these data sets: they are chosen on the training set of
``benchmarks/estimator_crossval.py --set train --tune``.

Usage: ``python benchmarks/estimator_accuracy.py [--closed-loop 80] [--fmu-timing] [--data PATH]``
"""

from __future__ import annotations

import argparse
import gzip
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


def fmu_step_time(method: int, d, n: int = 3000) -> float:
    """Median wall time of one ``fmi2DoStep`` of the estimator FMU (built into a temporary
    folder), fed the reference experiment's joint-1 samples, through fmpy."""
    import tempfile

    import fmpy
    from fmpy.fmi2 import FMU2Slave

    from mrm_cosim.fmi.build import build_fmu

    with tempfile.TemporaryDirectory() as tmp:
        path = str(build_fmu("rarkf_estimator.py", Path(tmp)))
        md = fmpy.read_model_description(path)
        s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
        vr = {v.name: v.valueReference for v in md.modelVariables}
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setInteger([vr["method"]], [method])
        s.exitInitializationMode()
        ins = [vr[c] for c in ("theta_meas", "q_meas", "current")]
        cols = [d[c][:n].tolist() for c in ("theta_meas_1", "q_meas_1", "current_1")]
        t = np.empty(n)
        clock = time.perf_counter
        for k in range(n):
            s.setReal(ins, [cols[0][k], cols[1][k], cols[2][k]])
            t0 = clock()
            s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
            t[k] = clock() - t0
        s.terminate()
        s.freeInstance()
    return float(np.median(t))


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
    ap.add_argument("--fmu-timing", action="store_true",
                    help="also time one fmi2DoStep of the estimator FMU (methods 4, 5)")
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
        f"defaults: T_adapt={p.T_adapt:g} s "
        f"nis_target5={p.nis_target5:g} f {p.f_min:g}..{p.f_max:g} Hz (start {p.f_init:g}) "
        f"rho={p.rho:g} sigma_tau={p.sigma_tau:g} beta_min={p.beta_min:g} | low-pass "
        f"f={p.omega / 2 / math.pi:g} Hz zeta={p.zeta:g} | A_ke={p.A_ke:g} ke_adapt={p.ke_adapt}"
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
    if args.fmu_timing:
        for m in (4, 5):
            print(f"median fmi2DoStep, estimator FMU, method {m}: "
                  f"{fmu_step_time(m, datasets['reference']) * 1e6:.1f} us")


if __name__ == "__main__":
    main()
