"""Cost of one FMI call through the FMU's native shim against pythonfmu's binary alone.

The shim (``mrm_cosim.fmi.native``) looks every call's instance up in its registry and checks
the call's outcome for an error; this measures what that costs on the hot path: ``fmi2GetReal``
of every Real output and ``fmi2DoStep`` of 1 ms, called through ctypes (as the master's python
engine does) on an initialized ``TrajectoryGenerator`` (the cheapest FMU, so the shim's share is
largest). Each variant runs in its own process, alternated ``--repeat`` times; the best of five
loops of ``--calls`` calls is kept per process, in thread CPU time (a loaded machine's
preemption is not counted).

Usage: ``python benchmarks/fmi_call_cost.py [--calls N] [--repeat R] [--fmu-dir DIR ...]``
(default: the TrajectoryGenerator built twice into a temporary folder, with and without the
shim).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
IDENT = "TrajectoryGenerator"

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
do, get = f["fmi2DoStep"], f["fmi2GetReal"]
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"
        and v.type == "Real"]
vr, buf = (ctypes.c_uint * len(outs))(*outs), (ctypes.c_double * len(outs))()
t_sim = 0.0
def best(call):
    global t_sim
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
print(json.dumps({"getReal": best(lambda: get(c, vr, len(outs), buf)), "doStep": best(step)}))
"""


def _build(out: Path, shim: bool) -> Path:
    r = subprocess.run([sys.executable, "-c", (
        "import sys; from mrm_cosim.fmi.build import build_fmu; "
        "build_fmu('trajectory_generator.py', __import__('pathlib').Path(sys.argv[1]), "
        "native_shim=sys.argv[2] == '1')"), str(out), "1" if shim else "0"],
        capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--fmu-dir", action="append", type=Path, default=[],
                    help=f"a folder with {IDENT}.fmu (twice or more to compare builds)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        dirs = a.fmu_dir or [_build(Path(tmp) / "shim", True), _build(Path(tmp) / "bare", False)]
        got: dict[Path, list[dict]] = {d: [] for d in dirs}
        for k in range(a.repeat):
            for d in dirs if k % 2 == 0 else dirs[::-1]:
                r = subprocess.run([sys.executable, "-c", CALLS, str(d / f"{IDENT}.fmu"),
                                    str(a.calls)], capture_output=True, text=True)
                line = [x for x in r.stdout.splitlines() if x.startswith("{")]
                if r.returncode != 0 or not line:
                    raise SystemExit(f"{d}: {r.stderr[-2000:]}")
                got[d].append(json.loads(line[-1]))
        print(f"{IDENT}, best of 5 x {a.calls} calls per process, {a.repeat} processes each "
              "(thread CPU time, us per call: median [min, max])")
        for d, runs in got.items():
            cells = []
            for call in ("getReal", "doStep"):
                us = [r[call] * 1e6 for r in runs]
                cells.append(f"{call} {statistics.median(us):.2f} [{min(us):.2f}, {max(us):.2f}]")
            print(f"  {d.name:>12}: " + "   ".join(cells))


if __name__ == "__main__":
    main()
