"""Plant speed: real-time factor of the core and of the MRMPlant FMU, 80 s at 1 kHz.

Run: ``make bench`` or ``.venv/bin/python benchmarks/plant_speed.py [--seconds 80]``.
Prints wall times and real-time factors (simulated seconds per wall second). The torque is a
sum of sinusoids, so the arm moves and reverses as in the paper's experiment.

Rows: the core alone, in batch and per step; the FMU under ``fmpy.simulate_fmu``, under a lean
loop of fmpy ``FMU2Slave`` calls, and with the same FMI calls made from a compiled loop (as the
master's compiled engine makes them). Each row is the best of ``--repeat`` rounds; a reference
workload's time is printed before and after, since this machine's speed varies.

The last rows are the floor: ``NullPlant``, a pythonfmu slave with MRMPlant's ports whose
``do_step`` does nothing, under the same three hosts. What a host loop costs with no physics at
all bounds any pythonfmu FMU's real-time factor there.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import fmpy
import numba as nb
import numpy as np

from mrm_cosim.fmi.build import build_fmu
from mrm_cosim.plant import simulate_open_loop
from mrm_cosim.plant.dynamics import N_COARSE, N_SUB
from mrm_cosim.plant.stepper import PlantStepper


def torque(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    return np.column_stack([0.03 * np.sin(2 * np.pi * 0.5 * t) + 0.02 * np.sin(7.1 * t),
                            0.01 * np.sin(2 * np.pi * 0.7 * t)])


def _initialized_slave(fmu: str):
    """An fmpy ``FMU2Slave`` of ``fmu``, initialized, and the value references of the loop."""
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    ins = [vr["tau_cmd_1"], vr["tau_cmd_2"]]
    outs = [vr["q_1"], vr["q_2"], vr["tau_f_1"], vr["tau_f_2"]]
    return s, ins, outs


def _slave_loop(fmu: str, tau: np.ndarray, n: int) -> float:
    """What a lean master does per step: two inputs, one doStep, four outputs."""
    s, ins, outs = _initialized_slave(fmu)
    t0 = time.perf_counter()
    for k in range(n):
        s.setReal(ins, [tau[k, 0], tau[k, 1]])
        s.doStep(k * 1e-3, 1e-3)
        s.getReal(outs)
    wall = time.perf_counter() - t0
    s.terminate()
    s.freeInstance()
    return wall


@nb.njit
def _compiled(set_r, do, get_r, comp, vin, vout, tau, buf_in, buf_out, n, k0):
    # k0: the sample the loop starts at (the FMU refuses a step that is not at its time)
    for k in range(n):
        buf_in[0] = tau[k0 + k, 0]
        buf_in[1] = tau[k0 + k, 1]
        if set_r(comp, vin.ctypes.data, np.uintp(2), buf_in.ctypes.data) > 1:
            return k
        if do(comp, (k0 + k) * 1e-3, 1e-3, np.intc(1)) > 1:
            return k
        if get_r(comp, vout.ctypes.data, np.uintp(4), buf_out.ctypes.data) > 1:
            return k
    return n


def _compiled_loop(fmu: str, tau: np.ndarray, n: int) -> float:
    """The same FMI calls from a compiled loop, as the master's compiled engine makes them
    (``mrm_cosim.cosim.compiled``): what the FMU costs a host without Python around it."""
    from mrm_cosim.cosim.compiled import SIG_DO, SIG_IO, CFunction

    s, ins, outs = _initialized_slave(fmu)
    f = s._functions  # noqa: SLF001 - the raw ctypes functions, as the master takes them
    args = (CFunction(f["fmi2SetReal"], SIG_IO), CFunction(f["fmi2DoStep"], SIG_DO),
            CFunction(f["fmi2GetReal"], SIG_IO), np.uintp(s.component),
            np.array(ins, np.uint32), np.array(outs, np.uint32), np.ascontiguousarray(tau))
    _compiled(*args, np.zeros(2), np.zeros(4), 2, 0)  # compile
    t0 = time.perf_counter()
    done = _compiled(*args, np.zeros(2), np.zeros(4), n - 2, 2)
    wall = time.perf_counter() - t0
    if done != n - 2:
        raise RuntimeError(f"FMI call failed at step {done}")
    s.terminate()
    s.freeInstance()
    return wall * n / (n - 2)  # per step as the other rows, which time all n


NULL_SLAVE = '''
from pythonfmu import Fmi2Slave

from mrm_cosim.fmi.slave import declare, fast_get_real, fast_set_real
from mrm_cosim.plant.stepper import PlantStepper


class NullPlant(Fmi2Slave):
    get_real = fast_get_real
    set_real = fast_set_real

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare(self, PlantStepper.ports())

    def do_step(self, current_time, step_size):
        return True
'''


def _inputs(tau: np.ndarray, n: int) -> np.ndarray:
    inp = np.zeros(n + 1, dtype=[("time", float), ("tau_cmd_1", float), ("tau_cmd_2", float)])
    inp["time"] = np.arange(n + 1) * 1e-3
    inp["tau_cmd_1"], inp["tau_cmd_2"] = tau[: n + 1, 0], tau[: n + 1, 1]
    return inp


def _first_load(fmu: str, tau: np.ndarray) -> float:
    """Wall time of a 10 ms ``simulate_fmu`` run, the first in this process: it includes the
    slave module's import and numba's loading of the cached kernels, once per process."""
    t0 = time.perf_counter()
    fmpy.simulate_fmu(fmu, stop_time=0.01, step_size=1e-3, output_interval=1e-3,
                      input=_inputs(tau, 10), output=["q_1"])
    return time.perf_counter() - t0


def _fmpy_rows(fmu: str, name: str, s: float, n: int, tau: np.ndarray) -> list:
    inp = _inputs(tau, n)
    rows = []
    for label, outputs in ((f"{name} under fmpy.simulate_fmu, 4 outputs recorded",
                            ["q_1", "q_2", "tau_f_1", "tau_f_2"]),
                           (f"{name} under fmpy.simulate_fmu, all 16 outputs", None)):
        t0 = time.perf_counter()
        fmpy.simulate_fmu(fmu, stop_time=s, step_size=1e-3, output_interval=1e-3, input=inp,
                          output=outputs)
        rows.append((label, time.perf_counter() - t0))
    rows.append((f"{name} under fmpy FMU2Slave: set 2, doStep, get 4", _slave_loop(fmu, tau, n)))
    rows.append((f"{name}, fmpy-loaded, same calls from a compiled loop",
                 _compiled_loop(fmu, tau, n)))
    return rows


def _core_rows(n: int, tau: np.ndarray) -> list:
    rows = []
    t0 = time.perf_counter()
    simulate_open_loop(tau[:n])
    rows.append(("core, batch (simulate_open_loop)", time.perf_counter() - t0))
    st = PlantStepper.from_values({})
    t0 = time.perf_counter()
    for k in range(n):
        st.advance(tau[k, 0], tau[k, 1], k * 1e-3, 1e-3)
        st.out.tolist()
    rows.append(("core, per step (PlantStepper)", time.perf_counter() - t0))
    return rows


def machine_ms() -> float:
    """Best wall time (ms) of a fixed workload (``np.sin`` of 200 000 values): this machine's
    speed varies up to 2x over a day, and the rows scale with it."""
    a = np.random.default_rng(0).standard_normal(200_000)
    best = math.inf
    for _ in range(20):
        t0 = time.perf_counter()
        np.sin(a).sum()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=80.0)
    ap.add_argument("--repeat", type=int, default=3, help="rounds; the best of each is shown")
    a = ap.parse_args()
    s = a.seconds
    n = int(round(s * 1000))
    tau = torque(n + 1)
    simulate_open_loop(tau[:10])  # compile or load the numba cache
    speed = machine_ms()
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        from pythonfmu.builder import FmuBuilder

        fmu = str(build_fmu("mrm_plant.py", Path(d)))
        src = Path(d) / "null_plant.py"
        src.write_text(NULL_SLAVE)
        null = str(FmuBuilder.build_FMU(src, dest=d))
        load = _first_load(fmu, tau)
        _first_load(null, tau)
        for _ in range(a.repeat):
            rows = (_core_rows(n, tau) + _fmpy_rows(fmu, "FMU", s, n, tau)
                    + _fmpy_rows(null, "floor: NullPlant", s, n, tau))
            for label, wall in rows:
                best[label] = min(wall, best.get(label, math.inf))
    print(f"plant speed, {s:g} s simulated at h_s = 1 ms, RK4 with {N_SUB} sub-steps near zero"
          f" motor speed and {N_COARSE} elsewhere; best of {a.repeat} rounds")
    print(f"{'what':62s} {'wall s':>8s} {'x real time':>12s} {'us/step':>8s}")
    for label, wall in best.items():
        print(f"{label:62s} {wall:8.2f} {s / wall:12.1f} {wall / n * 1e6:8.1f}")
    print(f"(once per process, not in the rows: the plant FMU's first 10 ms run took {load:.2f} s,"
          " the slave's import and numba's cache load)")
    print(f"machine speed: reference workload {speed:.2f} ms before, {machine_ms():.2f} ms after"
          " (2.3 ms at the quickest seen on the 2-core workplace machine)")


if __name__ == "__main__":
    main()
