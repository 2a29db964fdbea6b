"""Speed of the co-simulation of the paper scenario (scenarios/paper_2dof.toml, 80 s).

Prints wall time and real-time factor (simulated s per wall s) of:

* our master (fmpy FMU2Slave, compiled stepping engine), Jacobi and Gauss-Seidel, recording as
  the scenario says, and Jacobi with the python (ctypes) engine; both algorithms again with the
  FMUs' value buffer declined (``MRM_COSIM_SHIM_BUFFER=0``, every FMI call through pythonfmu), in
  the same rounds (a paired comparison);
* libcosim (libcosimpy) on the exported SSP, one ``simulate_until`` (nothing recorded);
* ecos (ecospy) on the same SSP, one ``step(n)``, if installed;
* the monolithic runner (``mrm_cosim.monolithic.run_closed_loop``, no FMI), if available;

and the FMI overhead = master wall / monolithic wall. Each host runs in its own process.
Targets (the issue): RTF >= 10, not slower than libcosim, overhead <= 2x monolithic.

Usage: ``python benchmarks/cosim_speed.py [--stop-time T] [--fmu-dir DIR] [--repeat N]`` (FMUs
are built into a temporary folder unless ``--fmu-dir`` is given; each runner runs N times,
interleaved, and its best wall time is shown).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from plant_speed import machine_ms  # noqa: E402 - this folder is on sys.path as a script

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper_2dof.toml"

MASTER = """
import json, sys
from mrm_cosim.cosim import Master, load_scenario
sc = load_scenario(sys.argv[1], fmu_dir=sys.argv[2])
m = Master(sc, algorithm=sys.argv[3], stop_time=float(sys.argv[4]), engine=sys.argv[5])
r = m.run()
print(json.dumps({"wall": r.wall_time, "sim": r.sim_time, "stopped": r.stopped}), flush=True)
"""

MONO = """
import json, sys, time
from mrm_cosim.monolithic import run_closed_loop
run_closed_loop(0.05)  # numba caches, imports
t = time.perf_counter()
r = run_closed_loop(float(sys.argv[1]))
print(json.dumps({"wall": time.perf_counter() - t, "sim": float(sys.argv[1])}), flush=True)
"""


def _run(args: list[str], env: dict[str, str] | None = None) -> dict | None:
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=3600,
                       env=None if env is None else {**os.environ, **env})
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    if r.returncode != 0 or not lines:
        print(f"  failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
        return None
    return json.loads(lines[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop-time", type=float, default=80.0)
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--repeat", type=int, default=3, help="rounds; the best wall time is shown")
    a = ap.parse_args()
    stop = a.stop_time
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = a.fmu_dir
        if fmu_dir is None:
            from mrm_cosim.fmi.build import build_all

            fmu_dir = str(Path(tmp) / "fmus")
            build_all(fmu_dir)
        from mrm_cosim.cosim import load_scenario
        from mrm_cosim.cosim.ssp import export_ssp

        sc = load_scenario(SCENARIO, fmu_dir=fmu_dir)
        ssp = export_ssp(sc, Path(tmp) / "paper_2dof.ssp", stop_time=stop)
        jobs: list[tuple[str, list[str]]] = [
            (f"master {alg}", ["-c", MASTER, str(SCENARIO), fmu_dir, alg, str(stop), "compiled"])
            for alg in ("jacobi", "gauss-seidel")
        ]
        jobs.append(("master jacobi, python", ["-c", MASTER, str(SCENARIO), fmu_dir, "jacobi",
                                               str(stop), "python"]))
        # the same FMUs with the native shim's value buffer declined: every fmi2GetReal,
        # fmi2SetReal and fmi2DoStep through pythonfmu (docs/native_hosts.md, "The value buffer")
        nobuf = {"MRM_COSIM_SHIM_BUFFER": "0"}
        jobs += [(f"master {alg}, no buffer", ["-c", MASTER, str(SCENARIO), fmu_dir, alg,
                                               str(stop), "compiled"])
                 for alg in ("jacobi", "gauss-seidel")]
        envs = {f"master {alg}, no buffer": nobuf for alg in ("jacobi", "gauss-seidel")}
        jobs.append(("libcosim (SSP)", ["-m", "mrm_cosim.cosim.hosts", "libcosim", str(ssp),
                                        "--no-record", "--stop-time", str(stop)]))
        try:
            import ecospy  # noqa: F401

            jobs.append(("ecos (SSP)", ["-m", "mrm_cosim.cosim.hosts", "ecos", str(ssp),
                                        "--no-record", "--stop-time", str(stop)]))
        except ImportError:
            print("ecos: ecospy not installed, skipped")
        jobs.append(("monolithic (no FMI)", ["-c", MONO, str(stop)]))
        # rounds interleave the runners so that machine noise hits them alike; best of rounds
        best: dict[str, dict | None] = {name: None for name, _ in jobs}
        speed = machine_ms()
        for k in range(a.repeat):
            for name, args in jobs:
                print(f"round {k + 1}/{a.repeat}: {name} ...", flush=True)
                r = _run(args, envs.get(name))
                if r is not None and (best[name] is None or r["wall"] < best[name]["wall"]):
                    best[name] = r
        rows = list(best.items())
    print(f"\npaper_2dof, {stop:g} s simulated, 1 ms communication step, 6 FMU instances; "
          f"best of {a.repeat} rounds")
    print(f"{'runner':24s} {'wall (s)':>10s} {'x real time':>12s}")
    walls = {}
    for name, r in rows:
        if r is None:
            print(f"{name:24s} {'failed':>10s}")
            continue
        sim = r.get("sim") or r.get("sim_time") or stop
        walls[name] = r["wall"]
        print(f"{name:24s} {r['wall']:10.2f} {sim / r['wall']:12.1f}")
    if "master jacobi" in walls and "monolithic (no FMI)" in walls:
        print(f"FMI overhead (master jacobi / monolithic): "
              f"{walls['master jacobi'] / walls['monolithic (no FMI)']:.2f}x")
    if "master jacobi" in walls and "libcosim (SSP)" in walls:
        print(f"master jacobi vs libcosim: "
              f"{walls['libcosim (SSP)'] / walls['master jacobi']:.2f}x faster")
    print(f"machine speed: reference workload {speed:.2f} ms before, {machine_ms():.2f} ms after"
          " (2.3 ms at the quickest seen on the 2-core workplace machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
