"""MRMPlant built from an arm file (mrm-cosim build --arm): ports for N joints, the arm file's
defaults, fmpy validation and simulation, equality with the in-process core, refusals."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from mrm_cosim.arm import load_arm
from mrm_cosim.cli import main
from mrm_cosim.fmi.build import build_plant_for_arm
from mrm_cosim.plant.arm_stepper import ArmStepper, arm_values
from mrm_cosim.ports import plant_outputs

ARM_FILE = Path(__file__).resolve().parents[1] / "mrm_cosim/data/arms/example_3joint.toml"


@pytest.fixture(scope="module")
def arm_fmu(tmp_path_factory) -> str:
    return str(build_plant_for_arm(ARM_FILE, tmp_path_factory.mktemp("arm_fmu")))


def test_validates_and_carries_the_arm_file(arm_fmu):
    assert Path(arm_fmu).name == "MRMPlant.fmu"
    assert validate_fmu(arm_fmu) == []
    with zipfile.ZipFile(arm_fmu) as z:
        assert z.read("resources/arm.toml").decode() == ARM_FILE.read_text()


def test_ports_for_three_joints_with_the_arm_files_defaults(arm_fmu):
    md = fmpy.read_model_description(arm_fmu)
    v = {x.name: x for x in md.modelVariables}
    arm = load_arm(ARM_FILE)
    for stem in ("tau_cmd",):
        assert [f"{stem}_{i}" in v for i in (1, 2, 3, 4)] == [True, True, True, False]
    for stem in ("theta_meas", "q_meas", "current", "tau_sensor", "q", "q_dot", "theta",
                 "tau_f"):
        for i in (1, 2, 3):
            assert v[f"{stem}_{i}"].causality == "output"
        assert f"{stem}_4" not in v
    for stem in ("q0", "q_dot0", "theta0", "theta_dot0"):
        assert all(v[f"{stem}_{i}"].causality == "parameter" for i in (1, 2, 3))
    for name, value in arm_values(arm).items():
        assert float(v[name].start) == value, name
    assert float(v["gamma_3"].start) == 50.0 and float(v["gamma_1"].start) == 100.0
    assert float(v["m_p"].start) == 0.05 and v["q_3"].unit == "rad"
    assert v["k_f0_3"].unit == "N.m/rad"


def test_simulate_fmu_steps_the_three_joint_arm(arm_fmu):
    r = fmpy.simulate_fmu(arm_fmu, stop_time=0.2, output_interval=1e-3,
                          start_values={"q0_2": 0.3, "theta0_2": 30.0},
                          output=["q_1", "q_2", "q_3", "tau_f_3", "current_3"])
    assert len(r) == 201
    for name in ("q_1", "q_2", "q_3", "tau_f_3"):
        assert np.all(np.isfinite(r[name]))
    assert r["q_2"][0] == 0.3 and abs(r["q_2"][-1] - 0.3) > 1e-3  # it falls under gravity
    assert np.abs(r["q_3"]).max() > 1e-4  # the wrist is dragged along


def _slave(path, start):
    md = fmpy.read_model_description(path)
    d = fmpy.extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="arm")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for k, val in start.items():
        s.setReal([vr[k]], [float(val)])
    s.exitInitializationMode()
    return s, vr


def test_fmu_equals_the_in_process_core(arm_fmu):
    """300 steps of 1 ms and 20 of 5 ms under a PD law on the outputs: every output within
    1e-12 of ArmStepper's (the same kernels: in practice identical), with a changed parameter."""
    start = {"q0_1": 0.2, "theta0_1": 20.0, "q_dot0_3": 0.5, "theta_dot0_3": 25.0,
             "fc_delta_3": 0.001, "cog_A_2": 0.002, "link_inertia_scale_1": 1.1}
    s, vr = _slave(arm_fmu, start)
    core = ArmStepper.from_values(start, load_arm(ARM_FILE))
    gamma = [j.gamma for j in core.arm.joints]
    outs = [p.name for p in plant_outputs(3)]
    ins = [vr[f"tau_cmd_{i}"] for i in (1, 2, 3)]
    worst, t = 0.0, 0.0
    try:
        for h in [1e-3] * 300 + [5e-3] * 20:
            o = core.outputs()
            cmd = [0.02 * (gamma[i] * 0.2 * math.sin(2 * t) - o[f"theta_meas_{i + 1}"])
                   - 3e-4 * gamma[i] * o[f"q_dot_{i + 1}"] for i in range(3)]
            s.setReal(ins, cmd)
            s.doStep(currentCommunicationPoint=t, communicationStepSize=h)  # raises on error
            assert core.advance(np.array(cmd), t, h) is None
            t += h
            got = s.getReal([vr[n] for n in outs])
            worst = max(worst, max(abs(a - b) for a, b in zip(got, core.out.tolist(),
                                                                strict=True)))
        assert np.abs(core.out[:3]).max() > 0.1  # it moved
    finally:
        s.terminate()
        s.freeInstance()
    assert worst <= 1e-12, worst


def test_build_without_arm_is_todays_two_dof_plant(fmu_dir):
    md = fmpy.read_model_description(str(fmu_dir / "MRMPlant.fmu"))
    names = {v.name for v in md.modelVariables}
    assert "m1" in names and "tau_cmd_3" not in names and "gamma_1" not in names
    with zipfile.ZipFile(fmu_dir / "MRMPlant.fmu") as z:
        assert "resources/arm.toml" not in z.namelist()


def test_cli_refuses_a_bad_arm_file_before_building(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[joint]]\ngamma = -1\n")
    out = tmp_path / "fmus"
    assert main(["build", "--arm", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.toml" in err
    assert "gamma = -1.0 is outside" in err and "1 [[joint]] tables but 0 [[link]]" in err
    assert not any(out.glob("*.fmu"))



@pytest.mark.parametrize("model", ["MRMPlant", "TrajectoryGenerator", "RarkfEstimator",
                                   "DecentralizedController"])
def test_cli_refuses_to_build_onto_the_arm_file(model, tmp_path, capsys):
    # hostile6: build --arm OUT/MRMPlant.fmu --out OUT overwrote the arm file with the plant,
    # then read it back for the trajectory generator (a traceback)
    out = tmp_path / "fmus"
    out.mkdir()
    arm = out / f"{model}.fmu"
    arm.write_text(ARM_FILE.read_text())
    assert main(["build", "--arm", str(arm), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"is the input file {arm}" in err, err
    assert arm.read_text() == ARM_FILE.read_text() and list(out.iterdir()) == [arm]

@pytest.mark.parametrize("n", [1, 3, 7])
def test_stepper_and_batch_paths_give_the_same_data(n):
    """ArmStepper (the FMU's core) and simulate_arm (the batch path) on 1, 3 and 7 joints:
    the same states, torques, encoders and noisy currents (one noise stream, N draws a
    sample), sample for sample."""
    from mrm_cosim.arm import Arm, Joint, Link
    from mrm_cosim.plant.arm_stepper import simulate_arm

    links = tuple(Link(m=1.0 / (i + 1), l=0.3 / (1 + 0.3 * i), lc=0.12 / (1 + 0.3 * i),
                       I=0.005 / (i + 1) ** 2, m_a=0.4 / (i + 1) if i < n - 1 else 0.0)
                  for i in range(n))
    joints = tuple(Joint(gamma=100.0 if i < 3 else 50.0) for i in range(n))
    arm = Arm(joints=joints, links=links, seed=4).validate()
    k = 200
    rng = np.random.default_rng(n)
    tau = 0.05 * np.sin(np.outer(np.arange(k) * 1e-3, rng.uniform(5, 15, n)))
    batch = simulate_arm(tau, arm)
    st = ArmStepper(arm)
    names = ArmStepper.output_names(n)
    for row in range(k - 1):
        assert st.advance(tau[row], row * 1e-3, 1e-3) is None
        out = dict(zip(names, st.out.tolist(), strict=True))
        for i in range(1, n + 1):
            for col in ("q", "theta", "q_dot", "tau_f", "theta_meas", "q_meas", "tau_sensor"):
                assert out[f"{col}_{i}"] == batch[f"{col}_{i}"][row + 1], (col, i, row)
            assert out[f"current_{i}"] == batch[f"current_{i}"][row], (i, row)
    assert np.abs(batch[f"q_{n}"]).max() > 1e-4
