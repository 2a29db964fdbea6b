"""The paper's closed loop generated from an arm file (``mrm-cosim scenario``): tracking and
speed for the 3- and 6-joint example arms, and the reference arm's scenario against
``scenarios/paper_2dof.toml``.

Run: ``.venv/bin/python benchmarks/arm_closed_loop.py [--seconds 10] [--arm FILE ...]``.
For each arm (default ``example_3joint.toml`` and ``example_6joint.toml``) it builds the FMUs
(``mrm-cosim build --arm``), writes the scenario (:func:`mrm_cosim.cosim.generate.write_scenario`)
in both stepping orders, runs it with the project's master and prints, per joint, the largest
``|q_i - q_d_i|`` after 2 s and the largest command as a fraction of ``tau_max``, and the
real-time factor of the whole loop (every FMU instance: 2 N + 2), in wall time and in the
loop's thread CPU time (what it would reach with a core of its own: on a machine shared with
other work the wall time counts the waits for a core). Then the scenario generated
from ``reference_2dof.toml`` (Jacobi, as the paper's) and ``scenarios/paper_2dof.toml`` run
the same time and the largest difference of their recorded columns is printed (equal results
expected: the N-joint plant equals the 2-DOF one to 1e-12). Targets (issue 13): tracking
<= 5e-4 rad on every joint after 2 s; the 6-joint loop at >= 5x real time. The machine's
speed is printed before and after (the reference workload of ``benchmarks/plant_speed.py``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from plant_speed import machine_ms  # noqa: E402 - this folder is on sys.path as a script

from mrm_cosim.arm import default_arm_path, load_arm
from mrm_cosim.cosim import Master, load_scenario
from mrm_cosim.cosim.generate import load_ratios, sizing_notes, write_scenario
from mrm_cosim.fmi.build import build_all

ARMS = Path(default_arm_path()).parent
REPO = Path(__file__).resolve().parents[1]
TRACK_TARGET = 5e-4
SPEED_TARGET = 5.0
SETTLE = 2.0
def run_arm(arm_file: Path, seconds: float, work: Path) -> None:
    arm = load_arm(arm_file)
    fmus = work / arm_file.stem
    build_all(fmus, arm_file=arm_file)
    ratios = ", ".join(f"{r:.2f}" for r in load_ratios(arm))
    print(f"\n{arm_file.name}: {arm.n} joints, {2 * arm.n + 2} FMU instances; load / rotor "
          f"inertia per joint {ratios}")
    for note in sizing_notes(arm):
        print(f"  note: {note}")
    for alg in ("gauss-seidel", "jacobi"):
        p = write_scenario(arm_file, work / f"{arm_file.stem}_{alg}.toml", fmu_dir=fmus,
                           stop_time=seconds, algorithm=alg)
        sc = load_scenario(p)
        res = Master(sc).run()
        c, t = res.columns, res.time
        after = t >= SETTLE
        worst = 0.0
        cells = []
        for i, jt in enumerate(arm.joints, 1):
            e = np.abs(c[f"plant.q_{i}"] - c[f"trajectory.q_d_{i}"])[after]
            u = np.abs(c[f"controller_{i}.tau_cmd"]).max() / jt.tau_max
            worst = max(worst, float(e.max()) if np.all(np.isfinite(e)) else np.inf)
            cells.append(f"{e.max():.2e} ({100 * u:.0f} %)")
        met = worst <= TRACK_TARGET
        speed = "" if arm.n != 6 else (
            f"; target >= {SPEED_TARGET:g}x: {'met' if res.rtf >= SPEED_TARGET else 'MISSED'}")
        print(f"  {alg:12s} max |q - q_d| after {SETTLE:g} s per joint (peak command / "
              f"tau_max): {', '.join(cells)}")
        print(f"  {'':12s} tracking target {TRACK_TARGET:g} rad: {'met' if met else 'MISSED'}; "
              f"{res.rtf:.2f}x real time ({res.wall_time:.2f} s wall for {seconds:g} s)"
              f"{speed}; in thread CPU time {res.rtf_cpu:.2f}x "
              f"({1e6 * res.cpu_time * sc.step / res.sim_time:.0f} us per "
              f"{1e3 * sc.step:g} ms step)"
              + (f"; stopped: {res.stopped}" if res.stopped else ""))


def paper_equality(seconds: float, work: Path) -> None:
    ref = default_arm_path()
    arm_fmus, fmus = work / "reference_arm", work / "reference_2dof"
    build_all(arm_fmus, arm_file=ref)
    build_all(fmus)
    gen = load_scenario(write_scenario(ref, work / "gen_2dof.toml", fmu_dir=arm_fmus,
                                       stop_time=seconds, algorithm="jacobi"))
    paper = load_scenario(REPO / "scenarios/paper_2dof.toml", fmu_dir=fmus)
    a, b = Master(gen).run(), Master(paper, stop_time=seconds).run()
    diff = max(float(np.abs(a.columns[k] - v).max()) for k, v in b.columns.items())
    after = a.time >= SETTLE
    track = [float(np.abs(r.columns[f"plant.q_{i}"] - r.columns[f"trajectory.q_d_{i}"])[
        after].max()) for r in (a, b) for i in (1, 2)]
    print(f"\nreference_2dof.toml (generated, Jacobi) vs scenarios/paper_2dof.toml, {seconds:g} s: "
          f"largest difference of the {len(b.columns)} recorded columns {diff:.3g}; tracking "
          f"after {SETTLE:g} s {track[0]:.3e} / {track[1]:.3e} vs {track[2]:.3e} / "
          f"{track[3]:.3e} rad; {a.rtf:.2f}x vs {b.rtf:.2f}x real time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time (default 10)")
    ap.add_argument("--arm", action="append", default=None, type=Path,
                    help="arm file (repeat; default the 3- and 6-joint examples)")
    ap.add_argument("--no-paper", action="store_true", help="skip the 2-DOF comparison")
    args = ap.parse_args()
    speed = machine_ms()
    with tempfile.TemporaryDirectory() as tmp:
        arms = args.arm or [ARMS / "example_3joint.toml", ARMS / "example_6joint.toml"]
        for arm_file in arms:
            run_arm(arm_file, args.seconds, Path(tmp))
        if not args.no_paper:
            paper_equality(args.seconds, Path(tmp))
    print(f"\nmachine speed: reference workload {speed:.2f} ms before, {machine_ms():.2f} ms "
          "after")


if __name__ == "__main__":
    main()
