"""Cost of one FMI call through the FMU's native shim, with and without its value buffer, against
pythonfmu's binary alone.

The shim (``mrm_cosim.fmi.native``) looks every call's instance up in its registry and checks
the call's outcome for an error; it answers ``fmi2GetReal``/``fmi2SetReal`` of the Real ports
from its value buffer and calls the slave's step directly (docs/native_hosts.md, "The value
buffer"). This measures the hot path: ``fmi2GetReal`` of every Real output, ``fmi2SetReal`` of
every Real input (if any) and ``fmi2DoStep`` of 1 ms, called through ctypes (as the master's
python engine does) on an initialized FMU: ``TrajectoryGenerator`` (the cheapest, no inputs) and
``RarkfEstimator`` (3 inputs, 2 Real outputs) by default. Variants: ``shim`` (the buffer
served, and the core's native step called by the shim where the FMU has one: the estimator and
the controller), ``shim-python`` (the buffer served, ``MRM_COSIM_NATIVE_STEP=0``: every step
enters Python), ``shim-nobuf`` (the same FMU with ``MRM_COSIM_SHIM_BUFFER=0``: every call through
pythonfmu, as before the buffer) and ``bare`` (pythonfmu's binary alone). Each variant runs in
its own process, alternated ``--repeat`` times; the best of five loops of ``--calls`` calls is
kept per process, in thread CPU time (a loaded machine's preemption is not counted).

Usage: ``python benchmarks/fmi_call_cost.py [--calls N] [--repeat R] [--fmu NAME ...]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = {"TrajectoryGenerator": "trajectory_generator.py",
           "RarkfEstimator": "rarkf_estimator.py",
           "DecentralizedController": "decentralized_controller.py",
           "MRMPlant": "mrm_plant.py"}

CALLS = """
import ctypes, json, sys, time
import fmpy
from fmpy.fmi2 import FMU2Slave
path, n = sys.argv[1], int(sys.argv[2])
md = fmpy.read_model_description(path)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cost")
s.instantiate(loggingOn=True)
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
f, c = s._functions, s.component
do, get, put = f["fmi2DoStep"], f["fmi2GetReal"], f["fmi2SetReal"]
def vrs(causality):
    return [v.valueReference for v in md.modelVariables if v.causality == causality
            and v.type == "Real"]
outs, ins = vrs("output"), vrs("input")
vr, buf = (ctypes.c_uint * len(outs))(*outs), (ctypes.c_double * len(outs))()
vr_in = (ctypes.c_uint * max(len(ins), 1))(*ins)
buf_in = (ctypes.c_double * max(len(ins), 1))(*[0.0] * max(len(ins), 1))
t_sim = 0.0
def best(call):
    b = float("inf")
    for _ in range(5):
        t = time.thread_time()
        for _ in range(n):
            call()
        b = min(b, (time.thread_time() - t) / n)
    return b
def step():
    global t_sim
    do(c, t_sim, 1e-3, 1)
    t_sim += 1e-3
for _ in range(200):
    step()
got = {"getReal": best(lambda: get(c, vr, len(outs), buf)), "doStep": best(step)}
if ins:
    got["setReal"] = best(lambda: put(c, vr_in, len(ins), buf_in))
print(json.dumps(got))
"""


def _build(script: str, out: Path, shim: bool) -> Path:
    r = subprocess.run([sys.executable, "-c", (
        "import sys; from mrm_cosim.fmi.build import build_fmu; "
        "build_fmu(sys.argv[3], __import__('pathlib').Path(sys.argv[1]), "
        "native_shim=sys.argv[2] == '1')"), str(out), "1" if shim else "0", script],
        capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--fmu", action="append", choices=sorted(SCRIPTS), default=None,
                    help="FMU to measure (repeat; default TrajectoryGenerator, RarkfEstimator)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for ident in a.fmu or ["TrajectoryGenerator", "RarkfEstimator"]:
            shim = _build(SCRIPTS[ident], Path(tmp) / ident / "shim", True) / f"{ident}.fmu"
            bare = _build(SCRIPTS[ident], Path(tmp) / ident / "bare", False) / f"{ident}.fmu"
            variants = {"shim": (shim, "1", "1"), "shim-python": (shim, "1", "0"),
                        "shim-nobuf": (shim, "0", "1"), "bare": (bare, "1", "1")}
            got: dict[str, list[dict]] = {k: [] for k in variants}
            for k in range(a.repeat):
                for name in list(variants) if k % 2 == 0 else list(variants)[::-1]:
                    fmu, buffer, native = variants[name]
                    env = {**os.environ, "MRM_COSIM_SHIM_BUFFER": buffer,
                           "MRM_COSIM_NATIVE_STEP": native}
                    r = subprocess.run([sys.executable, "-c", CALLS, str(fmu), str(a.calls)],
                                       capture_output=True, text=True, env=env)
                    line = [x for x in r.stdout.splitlines() if x.startswith("{")]
                    if r.returncode != 0 or not line:
                        raise SystemExit(f"{ident} {name}: {r.stderr[-2000:]}")
                    got[name].append(json.loads(line[-1]))
            print(f"{ident}, best of 5 x {a.calls} calls per process, {a.repeat} processes each "
                  "(thread CPU time, us per call: median [min, max])")
            for name, runs in got.items():
                cells = []
                for call in ("getReal", "setReal", "doStep"):
                    if call not in runs[0]:
                        continue
                    us = [r[call] * 1e6 for r in runs]
                    cells.append(f"{call} {statistics.median(us):.2f} "
                                 f"[{min(us):.2f}, {max(us):.2f}]")
                print(f"  {name:>12}: " + "   ".join(cells))


if __name__ == "__main__":
    main()
