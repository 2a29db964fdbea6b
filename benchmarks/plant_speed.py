"""Plant speed: real-time factor of the core and of the MRMPlant FMU, 80 s at 1 kHz.

Run: ``make bench`` or ``.venv/bin/python benchmarks/plant_speed.py [--seconds 80]``.
Prints wall times and real-time factors (simulated seconds per wall second). The torque is a
sum of sinusoids, so the arm moves and reverses as in the paper's experiment.

The last rows are the floor: ``NullPlant``, a pythonfmu slave with MRMPlant's ports whose
``do_step`` does nothing, under the same two hosts. What a host loop costs with no physics at
all bounds any pythonfmu FMU's real-time factor there.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np

from mrm_cosim.fmi.build import build_fmu
from mrm_cosim.plant import simulate_open_loop
from mrm_cosim.plant.dynamics import N_COARSE, N_SUB
from mrm_cosim.plant.stepper import PlantStepper


def torque(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    return np.column_stack([0.03 * np.sin(2 * np.pi * 0.5 * t) + 0.02 * np.sin(7.1 * t),
                            0.01 * np.sin(2 * np.pi * 0.7 * t)])


def _slave_loop(fmu: str, tau: np.ndarray, n: int) -> float:
    """What a lean master does per step: two inputs, one doStep, four outputs."""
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
    t0 = time.perf_counter()
    for k in range(n):
        s.setReal(ins, [tau[k, 0], tau[k, 1]])
        s.doStep(k * 1e-3, 1e-3)
        s.getReal(outs)
    wall = time.perf_counter() - t0
    s.terminate()
    s.freeInstance()
    return wall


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


def _fmpy_rows(fmu: str, name: str, s: float, n: int, tau: np.ndarray) -> list:
    inp = np.zeros(n + 1, dtype=[("time", float), ("tau_cmd_1", float), ("tau_cmd_2", float)])
    inp["time"] = np.arange(n + 1) * 1e-3
    inp["tau_cmd_1"], inp["tau_cmd_2"] = tau[:, 0], tau[:, 1]
    rows = []
    for label, outputs in ((f"{name} under fmpy.simulate_fmu, 4 outputs recorded",
                            ["q_1", "q_2", "tau_f_1", "tau_f_2"]),
                           (f"{name} under fmpy.simulate_fmu, all 16 outputs", None)):
        t0 = time.perf_counter()
        fmpy.simulate_fmu(fmu, stop_time=s, step_size=1e-3, output_interval=1e-3, input=inp,
                          output=outputs)
        rows.append((label, time.perf_counter() - t0))
    rows.append((f"{name} under fmpy FMU2Slave: set 2, doStep, get 4", _slave_loop(fmu, tau, n)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=80.0)
    s = ap.parse_args().seconds
    n = int(round(s * 1000))
    tau = torque(n + 1)
    simulate_open_loop(tau[:10])  # compile or load the numba cache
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
    with tempfile.TemporaryDirectory() as d:
        from pythonfmu.builder import FmuBuilder

        fmu = str(build_fmu("mrm_plant.py", Path(d)))
        rows += _fmpy_rows(fmu, "FMU", s, n, tau)
        src = Path(d) / "null_plant.py"
        src.write_text(NULL_SLAVE)
        null = str(FmuBuilder.build_FMU(src, dest=d))
        rows += _fmpy_rows(null, "floor: NullPlant", s, n, tau)
    print(f"plant speed, {s:g} s simulated at h_s = 1 ms, RK4 with {N_SUB} sub-steps near zero"
          f" motor speed and {N_COARSE} elsewhere")
    print(f"{'what':62s} {'wall s':>8s} {'x real time':>12s} {'us/step':>8s}")
    for label, wall in rows:
        print(f"{label:62s} {wall:8.2f} {s / wall:12.1f} {wall / n * 1e6:8.1f}")


if __name__ == "__main__":
    main()
