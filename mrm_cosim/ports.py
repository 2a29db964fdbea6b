"""Every component's ports, declared once: name, causality, type, unit, description.

The FMU adapters in ``fmus/`` register exactly these variables; the co-simulation master wires by
these names; the SSP export takes the connectors from them. Parameters of the plant come from the
dataclasses of :mod:`mrm_cosim.params` (their field metadata has unit and description).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Port:
    name: str
    causality: str  # "input" | "output" | "parameter"
    unit: str
    description: str
    type: str = "Real"  # "Real" | "Integer"
    start: float = 0.0


def _joints(stem: str, causality: str, unit: str, desc: str, n: int = 2) -> list[Port]:
    return [Port(f"{stem}_{j}", causality, unit, f"{desc}, joint {j}") for j in range(1, n + 1)]


def plant_inputs(n: int) -> list[Port]:
    """The plant's inputs for ``n`` joints (``tau_cmd_1 .. tau_cmd_n``)."""
    return _joints("tau_cmd", "input", "N.m",
                   "commanded motor torque (motor shaft), held over the step", n)


def plant_outputs(n: int) -> list[Port]:
    """The plant's outputs for ``n`` joints, grouped by signal, joint 1 first in each group."""
    return (
        _joints("theta_meas", "output", "rad", "motor encoder, quantized motor-shaft angle", n)
        + _joints("q_meas", "output", "rad", "link encoder, quantized link angle", n)
        + _joints("current", "output", "A", "measured motor current during the last step", n)
        + _joints("tau_sensor", "output", "N.m", "ideal joint-torque sensor (link side)", n)
        + _joints("q", "output", "rad", "true link angle", n)
        + _joints("q_dot", "output", "rad/s", "true link speed", n)
        + _joints("theta", "output", "rad", "true motor-shaft angle", n)
        + _joints("tau_f", "output", "N.m", "true flexspline torque (link side)", n)
    )


def plant_state_params(n: int) -> list[Port]:
    """The plant's initial-state parameters for ``n`` joints."""
    return (
        _joints("q0", "parameter", "rad", "initial link angle", n)
        + _joints("q_dot0", "parameter", "rad/s", "initial link speed", n)
        + _joints("theta0", "parameter", "rad", "initial motor-shaft angle", n)
        + _joints("theta_dot0", "parameter", "rad/s", "initial motor-shaft speed", n)
    )


# the 2-DOF plant of docs/model.md (MRMPlant without an arm file)
PLANT_INPUTS: list[Port] = plant_inputs(2)
PLANT_OUTPUTS: list[Port] = plant_outputs(2)
PLANT_STATE_PARAMS: list[Port] = plant_state_params(2)
#: the most RK4 sub-steps per sample ``n_sub`` and ``n_coarse`` may be set to (the plants, the
#: scenario check and the sweep check take it from here)
N_SUB_MAX = 10000
#: the longest communication step of an FMU with a sample period, in sample periods: 100 s of
#: model time at the default 1 ms (docs/fmu_errors.md); the scenario check and the sweep's plan
#: check refuse longer steps before a run
MAX_SAMPLES_PER_STEP = 100_000
PLANT_INT_PARAMS: list[Port] = [
    Port("n_sub", "parameter", "1", "RK4 sub-steps per sample period h_s", "Integer", 10),
    Port("n_coarse", "parameter", "1",
         "RK4 sub-steps in samples where no motor nears zero speed (0: always n_sub)",
         "Integer", 3),
]

# Torque estimator (one instance per joint; parameters from mrm_cosim.estimator.EstimatorParams)
ESTIMATOR_INPUTS: list[Port] = [
    Port("theta_meas", "input", "rad", "motor encoder, quantized motor-shaft angle"),
    Port("q_meas", "input", "rad", "link encoder, quantized link angle"),
    Port("current", "input", "A", "measured motor current"),
]
ESTIMATOR_OUTPUTS: list[Port] = [
    Port("tau_hat", "output", "N.m", "estimated flexspline torque (link side)"),
    Port("tau_meas", "output", "N.m", "torque from the encoders, eq. (13), unfiltered"),
    Port("robust_mode", "output", "1", "1 if the AREKF/RARKF took its robust branch, else 0",
         "Integer"),
]

# --- decentralized joint controller (one FMU instance per joint), docs/model.md section 7 ---
CONTROLLER_INPUTS: list[Port] = [
    Port("theta_meas", "input", "rad", "motor encoder of this joint (motor shaft)"),
    Port("q_meas", "input", "rad", "link encoder of this joint"),
    Port("tau_hat", "input", "N.m", "estimated flexspline torque of this joint (link side)"),
    Port("q_d", "input", "rad", "desired link angle"),
    Port("q_d_dot", "input", "rad/s", "desired link speed"),
    Port("q_d_ddot", "input", "rad/s2", "desired link acceleration"),
]
CONTROLLER_OUTPUTS: list[Port] = [
    Port("tau_cmd", "output", "N.m", "motor torque command (motor shaft), held over the step"),
    Port("r", "output", "rad/s", "filtered tracking error r = e_dot + lambda e (fed-back angle)"),
    Port("q_fb", "output", "rad", "fed-back joint angle"),
]

# --- trajectory generator: sums of sinusoids with a smooth start (mrm_cosim.trajectory) ---
def trajectory_outputs(n: int) -> list[Port]:
    """The trajectory generator's outputs for ``n`` joints, grouped by signal."""
    return (
        _joints("q_d", "output", "rad", "desired link angle", n)
        + _joints("q_d_dot", "output", "rad/s", "desired link speed", n)
        + _joints("q_d_ddot", "output", "rad/s2", "desired link acceleration", n)
    )


# the 2-DOF TrajectoryGenerator (built without an arm file)
TRAJECTORY_OUTPUTS: list[Port] = trajectory_outputs(2)
