"""The paper's experiment (CCDC 2022, Section 4), in process, and its Figs. 1-8.

Closed loop of :func:`mrm_cosim.monolithic.run_closed_loop` with its default reference (0.5 rad,
0.5 Hz sinusoids on both joints, 1 s smooth start, from hanging rest), the RARKF (method 4)
feeding the controller. Prints:

(a) the RMS error against the true ``tau_f`` of every estimator method 0-5, per joint, each run
    OFFLINE over the same recorded encoder and current samples of the closed-loop run (so the
    methods see identical data; method 4 reproduces the loop's own ``tau_hat``), and the
    best-tuned second-order low-pass over a small grid of natural frequency x damping;
(b) the link tracking errors ``q - q_d`` (RMS and max after 2 s) of the robust law (41) and of
    the PD baseline;
(c) both again with the controller's and estimator's model off by -20 % stiffness and +30 %
    friction (the plant keeps the reference values);

then writes Figs. 1-8 of the nominal robust run as PNG files (:func:`paper_figures`).

Usage: ``python benchmarks/paper_experiment.py [--seconds 80] [--out docs/figures]``
"""

from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from mrm_cosim.estimator import METHODS, EstimatorParams, estimate
from mrm_cosim.monolithic import nominal_arm, run_closed_loop, tracking_errors
from mrm_cosim.params import ArmParams
from mrm_cosim.results import lowpass_offline, paper_figures

ME = {"stiffness": -0.2, "friction": 0.3}
OUT = Path(__file__).resolve().parents[1] / "docs" / "figures"
LP_F = (
    1.0,
    2.0,
    3.0,
    5.0,
    7.0,
    10.0,
    15.0,
    20.0,
    30.0,
    50.0,
    100.0,
    150.0,
    200.0,
    300.0,
)  # natural frequency, Hz
LP_ZETA = (0.5, 0.707, 1.0, 2.0, 5.0, 12.0, 30.0)
CASES = {
    "robust": {},
    "pd": {"controller_kind": "pd"},
    "robust_me": {"model_error": ME},
    "pd_me": {"controller_kind": "pd", "model_error": ME},
}


def f_3db(f_n: float, zeta: float) -> float:
    """-3 dB frequency of ``omega^2 / (s^2 + 2 zeta omega s + omega^2)``, same unit as f_n."""
    a = 1.0 - 2.0 * zeta * zeta
    return f_n * math.sqrt(a + math.sqrt(a * a + 1.0))


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def _run(args: tuple[str, dict, float]) -> tuple[str, dict[str, np.ndarray], float]:
    name, kw, seconds = args
    t0 = time.perf_counter()
    res = run_closed_loop(seconds, estimator_method=4, **kw)
    return name, res, time.perf_counter() - t0


def estimator_table(res: dict[str, np.ndarray], params: EstimatorParams) -> None:
    """(a): every method offline on the recorded signals, plus the best low-pass of the grid."""
    h = float(params.h_s)
    rows: dict[str, list[float]] = {f"{m} {n}": [] for m, n in METHODS.items()}
    best_lp, same = [], []
    for j in (1, 2):
        cols = tuple(res[f"{c}_{j}"] for c in ("theta_meas", "q_meas", "current"))
        tf = res[f"tau_f_{j}"]
        tm = None
        for m, n in METHODS.items():
            tau_hat, tm, _ = estimate(m, *cols, params)
            rows[f"{m} {n}"].append(rms(tau_hat - tf))
            if m == 4:
                same.append(float(np.max(np.abs(tau_hat - res[f"tau_hat_{j}"]))))
        grid = [
            (rms(lowpass_offline(tm, h, params.replace(omega=2 * math.pi * f, zeta=z)) - tf), f, z)
            for f in LP_F
            for z in LP_ZETA
        ]
        best_lp.append(min(grid))
    print(f"  {'RMS error vs true tau_f [N.m]':<34}{'joint 1':>9}{'joint 2':>9}")
    for k, (a, b) in rows.items():
        print(f"  {k:<34}{a:>9.4f}{b:>9.4f}")
    print(f"  {'best-tuned low-pass (grid)':<34}{best_lp[0][0]:>9.4f}{best_lp[1][0]:>9.4f}")
    for j, (_, f, z) in zip((1, 2), best_lp, strict=True):
        print(
            f"    joint {j} best low-pass: f_n = {f:g} Hz, zeta = {z:g} (-3 dB at"
            f" {f_3db(f, z):.3g} Hz); grid f_n {LP_F[0]:g}..{LP_F[-1]:g} Hz x"
            f" zeta {LP_ZETA[0]:g}..{LP_ZETA[-1]:g}"
        )
    r4 = rows["4 rarkf"]
    print(
        f"    RARKF / best low-pass: {r4[0] / best_lp[0][0]:.3f} / {r4[1] / best_lp[1][0]:.3f};"
        f" offline method 4 vs the loop's tau_hat: max |diff| {max(same):.1e} N.m"
    )


def tracking_table(runs: dict[str, dict[str, np.ndarray]], keys: tuple[str, str]) -> None:
    print(
        f"  {'link error after 2 s [rad]':<34}{'rms_1':>10}{'max_1':>10}{'rms_2':>10}{'max_2':>10}"
    )
    for k, label in zip(keys, ("robust law (41)", "PD baseline"), strict=True):
        e = tracking_errors(runs[k], 2.0)
        flag = "  DIVERGED" if bool(runs[k]["diverged"]) else ""
        print(
            f"  {label:<34}{e['rms_1']:>10.2e}{e['max_1']:>10.2e}{e['rms_2']:>10.2e}"
            f"{e['max_2']:>10.2e}{flag}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=80.0, help="run length (s), default 80")
    ap.add_argument("--out", type=Path, default=OUT, help=f"figure directory (default {OUT})")
    ap.add_argument("--workers", type=int, default=2, help="parallel closed-loop runs")
    args = ap.parse_args()
    arm = ArmParams()
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max(1, args.workers)) as ex:
        jobs = [(k, kw, args.seconds) for k, kw in CASES.items()]
        out = list(ex.map(_run, jobs))
    runs = {k: r for k, r, _ in out}
    walls = ", ".join(f"{k} {w:.0f} s" for k, _, w in out)
    print(
        f"Paper experiment, in process: {args.seconds:g} s at {1 / arm.h_s:g} Hz, 0.5 rad 0.5 Hz"
        f" sinusoids, RARKF (method 4) in the loop\n(closed-loop runs: {walls})\n"
    )
    print(
        "(a) torque estimators offline on the robust run's recorded encoders/current, nominal model"
    )
    estimator_table(runs["robust"], EstimatorParams.from_arm(arm))
    print("\n(b) tracking, nominal model")
    tracking_table(runs, ("robust", "pd"))
    print(
        "\n(c) model in controller and estimator off: stiffness -20 %, friction +30 %"
        " (plant unchanged)"
    )
    print("  torque estimators offline on this run's signals, with the erroneous model:")
    estimator_table(runs["robust_me"], EstimatorParams.from_arm(nominal_arm(arm, ME)))
    tracking_table(runs, ("robust_me", "pd_me"))
    files = paper_figures(runs["robust"], args.out, estimate_label="RARKF")
    size = sum(f.stat().st_size for f in files)
    print(f"\nFigs. 1-8 of the nominal robust run: {len(files)} PNG files, {size / 1e3:.0f} kB in")
    for f in files:
        print(f"  {f}")
    print(f"total wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
