"""Cross-validation of the torque estimators on synthetic runs they were not tuned on (issue 12).

Every run is made here with the project's plant: the closed loop of
:func:`mrm_cosim.diagnosis.synth.synthesize` (link-side PD with the arm's own gravity
feed-forward) tracking an excitation of :func:`mrm_cosim.trajectory.excitation`
(``sines_slow``, ``sines_fast``, ``point_to_point``, ``chirp``, ``low_torque``,
``payload_change``: a 1 kg payload picked up at half time, the controller not told). Each
estimator is given only the arm's data-sheet values (``EstimatorParams.from_arm``: compliance,
kinematic error, encoders, current noise, K_t, sample period), never the truth; its output is
compared with the true flexspline torque ``tau_f`` over the whole run.

Sets (disjoint arms and seeds):

* TRAINING: arms C and D below, seeds 101..103. The few constants of ``EstimatorParams``
  (adaptation time constant, method 5's NIS target, robust-branch floor) were chosen on this
  set only.
* TEST: arm A = the reference arm (``ArmParams()``, ``reference_mrm2.toml``) and arm B (gamma 120,
  stiffer flexspline, 8192-count motor encoder, 0.5 ms), seeds 1..3.

Baseline per case and joint: the best 2nd-order Butterworth low-pass (``scipy.signal.butter``,
causal, started at rest on the first measurement), its cutoff chosen WITH the truth on the grid
2, 3, ..., 50 Hz (the issue's definition); the table also gives the project's wider over-damped
grid (``benchmarks/estimator_accuracy.py``: f 1..200 Hz x zeta 0.5..50). Printed: RMS error of
RARKF (method 4) and method 5, their ratios to the best Butterworth, the medians and the worst
case on a line of its own.

Usage::

    python benchmarks/estimator_crossval.py [--set test|train] [--duration 10] [--seeds 3]
        [--kinds sines_slow,chirp] [--jobs 2] [--write docs/estimator_crossval.md] [--tune]
        [--first-seed 4]

``--first-seed N`` runs the set's arms on seeds ``N, N+1, ...`` instead: fresh runs that no
choice has seen, to check that the test set's figures are not a property of its three seeds.

``--set train --tune`` evaluates the grid of :data:`TUNE_GRID` on the training set (the
defaults of ``EstimatorParams`` are its best median with a bounded worst case).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from mrm_cosim.diagnosis.synth import synthesize
from mrm_cosim.estimator import EstimatorParams, estimate, lowpass_design
from mrm_cosim.params import ArmParams
from mrm_cosim.trajectory import EXCITATIONS

REF = ArmParams()
#: test arms: the reference and one of other gear ratio, stiffness, encoders and sample rate
TEST_ARMS: dict[str, ArmParams] = {
    "A": REF,
    "B": REF.replace(
        gamma=120.0, k_f0=4000.0, k_w0=0.7, A_ke=6.0e-5, phi_ke=0.4, N_m=8192.0, h_s=0.0005,
        K_t=0.045,
    ),
}
#: training arms, different from both test arms in every data-sheet value
TRAIN_ARMS: dict[str, ArmParams] = {
    "C": REF.replace(
        gamma=80.0, k_f0=1800.0, c_f=0.3, k_w0=0.4, N_m=4000.0, N_l=65536.0, h_s=0.002,
        K_t=0.05, sigma_i=0.03, lsb_i=0.004, A_ke=1.2e-4, phi_ke=0.7,
    ),
    "D": REF.replace(
        gamma=160.0, k_f0=6000.0, c_f=0.2, k_w0=0.8, N_m=32768.0, N_l=262144.0, h_s=0.0005,
        K_t=0.03, sigma_i=0.01, lsb_i=0.001, A_ke=5e-5, phi_ke=-1.0,
    ),
}
TEST_SEEDS = (1, 2, 3)
TRAIN_SEEDS = (101, 102, 103)
#: the largest seed (the synthetic runs' ``seed`` parameter is below 2**53)
SEED_MAX = 2**53 - 1
PAYLOAD = 1.0  # kg, picked up at half time in the payload_change runs
BUTTER_F = tuple(float(f) for f in range(2, 51))  # Hz, the issue's grid
WIDE_F = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0, 70.0, 100.0, 150.0,
          200.0)
WIDE_ZETA = (0.5, 0.707, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0, 50.0)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def best_butterworth(tm: np.ndarray, tf: np.ndarray, h: float) -> tuple[float, float]:
    """(RMS error, cutoff Hz) of the best causal 2nd-order Butterworth on the grid."""
    best = (math.inf, 0.0)
    for f in BUTTER_F:
        if f >= 0.5 / h:
            continue
        b, a = butter(2, f, fs=1.0 / h)
        y = lfilter(b, a, tm, zi=lfilter_zi(b, a) * tm[0])[0]
        best = min(best, (rms(y - tf), f))
    return best


def best_wide(tm: np.ndarray, tf: np.ndarray, h: float) -> float:
    """RMS error of the best method-1 low-pass (ZOH) on the wider over-damped grid."""
    best = math.inf
    for f in WIDE_F:
        for z in WIDE_ZETA:
            if 2 * math.pi * f * h >= math.pi:
                continue
            b0, b1, b2, a1, a2 = lowpass_design(2 * math.pi * f, z, h)
            b, a = [b0, b1, b2], [1.0, a1, a2]
            best = min(best, rms(lfilter(b, a, tm, zi=lfilter_zi(b, a) * tm[0])[0] - tf))
    return best


def run_case(case: tuple[str, str, ArmParams, int, float]) -> list[dict]:
    """Make one run and evaluate both joints."""
    arm_name, kind, arm, seed, duration = case
    pc = (0.5 * duration, PAYLOAD) if kind == "payload_change" else None
    d = synthesize(None, seed=seed, duration=duration, arm=arm, reference=kind, nominal=arm,
                   payload_change=pc)
    p = EstimatorParams.from_arm(arm)
    rows = []
    for j in (1, 2):
        args = [d[f"{c}_{j}"] for c in ("theta_meas", "q_meas", "current")]
        tf = d[f"tau_f_{j}"]
        m4, tm, mode = estimate(4, *args, p)
        m5 = estimate(5, *args, p)[0]
        lp, fc = best_butterworth(tm, tf, arm.h_s)
        rows.append({
            "arm": arm_name, "kind": kind, "seed": seed, "joint": j, "tau_rms": rms(tf),
            "lpf": lp, "fc": fc, "wide": best_wide(tm, tf, arm.h_s),
            "m4": rms(m4 - tf), "m5": rms(m5 - tf), "robust": float(np.mean(mode)),
        })
    return rows


#: the training grid behind the defaults (``--set train --tune``); one entry per method
TUNE_GRID: dict[int, dict[str, tuple[float, ...]]] = {
    4: {"beta_min": (2.0, 3.0, 4.0), "T_adapt": (0.03, 0.05, 0.1)},
    5: {"nis_target5": (0.8, 1.0, 1.25), "beta_min": (3.0, 6.0, 9.0)},
}


def tune_case(case: tuple[str, str, ArmParams, int, float]) -> list[tuple]:
    """Every grid point of :data:`TUNE_GRID` on one run: (method, changes, joint, ratio)."""
    import itertools

    arm_name, kind, arm, seed, duration = case
    pc = (0.5 * duration, PAYLOAD) if kind == "payload_change" else None
    d = synthesize(None, seed=seed, duration=duration, arm=arm, reference=kind, nominal=arm,
                   payload_change=pc)
    out = []
    for j in (1, 2):
        args = [d[f"{c}_{j}"] for c in ("theta_meas", "q_meas", "current")]
        tf = d[f"tau_f_{j}"]
        tm = estimate(0, *args, EstimatorParams.from_arm(arm))[1]
        lp = best_butterworth(tm, tf, arm.h_s)[0]
        for m, grid in TUNE_GRID.items():
            for vals in itertools.product(*grid.values()):
                kw = dict(zip(grid, vals, strict=True))
                p = EstimatorParams.from_arm(arm, **kw)
                out.append((m, tuple(kw.items()), j, rms(estimate(m, *args, p)[0] - tf) / lp))
    return out


def tune(cases: list, jobs: int) -> None:
    res: dict[tuple, list[float]] = {}
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            parts = list(ex.map(tune_case, cases))
    else:
        parts = [tune_case(c) for c in cases]
    for part in parts:
        for m, kw, _, r in part:
            res.setdefault((m, kw), []).append(r)
    print("\ntraining grid (ratio to the best Butterworth over every case and joint):")
    for (m, kw), r in sorted(res.items(), key=lambda t: (t[0][0], np.median(t[1]))):
        print(f"  method {m} {dict(kw)}: median {np.median(r):.3f}, max {max(r):.3f}")


def check_args(args: argparse.Namespace) -> str | None:
    """The first problem of the command line, before any run (None: none)."""
    if args.seeds < 1:
        return f"--seeds {args.seeds}: must be at least 1"
    if not (math.isfinite(args.duration) and args.duration >= 1.0):
        return f"--duration {args.duration:g}: must be a finite number of seconds >= 1"
    if args.first_seed is not None:
        last = args.first_seed + args.seeds - 1
        if args.first_seed < 0 or last > SEED_MAX:
            return (f"--first-seed {args.first_seed} with --seeds {args.seeds}: the seeds must "
                    f"lie in [0, {SEED_MAX}]")
        used = sorted(set(range(args.first_seed, last + 1)) & set(TEST_SEEDS + TRAIN_SEEDS))
        if used:
            return (f"--first-seed {args.first_seed} with --seeds {args.seeds}: seed(s) "
                    f"{', '.join(map(str, used))} belong to the test or training set, not fresh")
    if args.write is not None:
        existed = args.write.exists()
        try:  # opened for appending: nothing of an existing file is lost before the end
            with open(args.write, "a"):
                pass
        except OSError as e:
            return f"--write {args.write}: cannot be written ({e.strerror})"
        if not existed:
            args.write.unlink()
    return None


def table(rows: list[dict]) -> list[str]:
    out = [
        "| arm | excitation | seed | joint | tau_f RMS | best Butterworth (fc) | wide grid "
        "| RARKF | RARKF / BW | method 5 | m5 / BW |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['arm']} | {r['kind']} | {r['seed']} | {r['joint']} | {r['tau_rms']:.3f} "
            f"| {r['lpf']:.4f} ({r['fc']:g} Hz) | {r['wide']:.4f} | {r['m4']:.4f} "
            f"| {r['m4'] / r['lpf']:.3f} | {r['m5']:.4f} | {r['m5'] / r['lpf']:.3f} |"
        )
    return out


def summary(rows: list[dict]) -> list[str]:
    out = []
    for key, name, lim, target in (
        ("m4", "RARKF (method 4)", 1.0, "<= 1.0 each, median <= 0.85"),
        ("m5", "method 5", 0.4, "<= 0.4 each (moonshot 0.3)"),
    ):
        r = np.array([x[key] / x["lpf"] for x in rows])
        rw = np.array([x[key] / x["wide"] for x in rows])
        out.append(f"- {name} / best Butterworth: median {np.median(r):.3f}, "
                   f"max {r.max():.3f}, cases above {lim:g}: {int(np.sum(r > lim))}"
                   f" of {len(r)} (target {target}); / wide grid: median {np.median(rw):.3f}, "
                   f"max {rw.max():.3f}")
        for j in (1, 2):
            rj = np.array([x[key] / x["lpf"] for x in rows if x["joint"] == j])
            out.append(f"  - joint {j}: median {np.median(rj):.3f}, max {rj.max():.3f}")
        above = [x for x in rows if x[key] / x["lpf"] > lim]
        if above:
            out.append(f"  - above {lim:g}: " + "; ".join(
                f"{x['arm']} {x['kind']} seed {x['seed']} joint {x['joint']} "
                f"{x[key] / x['lpf']:.3f} (best Butterworth at {x['fc']:g} Hz)" for x in above))
        w = rows[int(np.argmax(r))]
        out.append(f"- **worst {name}**: arm {w['arm']}, {w['kind']}, seed {w['seed']}, joint "
                   f"{w['joint']}: {w[key]:.4f} Nm = {r.max():.3f} x best Butterworth "
                   f"({w['lpf']:.4f} Nm at {w['fc']:g} Hz)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("test", "train"), default="test")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per (arm, excitation)")
    ap.add_argument("--first-seed", type=int, default=None,
                    help="take the seeds from this one on instead of the set's (fresh runs of "
                         "the set's arms that no choice has seen: a check, not a set to tune on)")
    ap.add_argument("--kinds", default=",".join(EXCITATIONS))
    ap.add_argument("--arms", default=None, help="comma-separated arm names (default: the set's)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--write", type=Path, default=None, help="also write the table (Markdown)")
    ap.add_argument("--tune", action="store_true",
                    help="instead, evaluate the grid behind the defaults (use with --set train)")
    args = ap.parse_args(argv)
    arms = TEST_ARMS if args.set == "test" else TRAIN_ARMS
    if args.arms:
        arms = {k: arms[k] for k in args.arms.split(",")}
    problem = check_args(args)
    if problem:
        print(f"estimator_crossval: {problem}", file=sys.stderr)
        return 2
    if args.first_seed is None:
        seeds = (TEST_SEEDS if args.set == "test" else TRAIN_SEEDS)[: args.seeds]
    else:
        seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    kinds = [k for k in args.kinds.split(",") if k]
    bad = sorted(set(kinds) - set(EXCITATIONS))
    if bad:
        print(f"unknown excitation(s) {bad}; known: {', '.join(EXCITATIONS)}", file=sys.stderr)
        return 2
    cases = [(a, k, arm, s, args.duration) for a, arm in arms.items() for k in kinds
             for s in seeds]
    if args.tune:
        tune(cases, args.jobs)
        return 0
    t0 = time.perf_counter()
    rows: list[dict] = []
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            for r in ex.map(run_case, cases):
                rows += r
    else:
        for c in cases:
            rows += run_case(c)
    wall = time.perf_counter() - t0
    cmd = ("python benchmarks/estimator_crossval.py " + " ".join(argv if argv is not None
                                                                 else sys.argv[1:])).strip()
    which = (f"{args.set.upper()} set" if args.first_seed is None else
             f"{args.set.upper()} set's arms on fresh seeds {seeds[0]}..{seeds[-1]}")
    head = [
        f"{which}: {len(cases)} runs ({len(arms)} arms x {len(kinds)} excitations x "
        f"{len(seeds)} seeds) of {args.duration:g} s, {len(rows)} joint cases, {wall:.0f} s wall.",
        "RMS errors vs the true tau_f (N.m) over the whole run; BW = best 2nd-order Butterworth "
        "(cutoff 2..50 Hz chosen with the truth per case and joint); wide grid = best "
        "over-damped low-pass, f 1..200 Hz x zeta 0.5..50.",
        "",
    ]
    lines = head + table(rows) + [""] + summary(rows)
    print("\n".join(lines))
    if args.write:
        arm_lines = [f"- arm {k}: " + ", ".join(
            f"{n} = {getattr(v, n):g}" for n in ("gamma", "k_f0", "c_f", "k_w0", "A_ke", "phi_ke",
                                                 "N_m", "N_l", "h_s", "K_t", "sigma_i", "lsb_i"))
            for k, v in arms.items()]
        doc = ["# Torque estimator cross-validation (issue 12)", "",
               "Made by `" + cmd + "` (`benchmarks/estimator_crossval.py`; its docstring "
               "describes the runs, the sets and the baseline). The estimators' constants were "
               "chosen on the training set (`--set train`: arms C, D, seeds 101..103) and the "
               "paper scenario's tracking (`T_adapt`, see `mrm_cosim/estimator/params.py`); "
               f"this is the {args.set} set"
               + ("." if args.first_seed is None else
                  f"'s arms on seeds {seeds[0]}..{seeds[-1]}, which no choice has seen.")
               , "", *arm_lines, "", *lines, ""]
        args.write.write_text("\n".join(doc))
        print(f"\nwrote {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
