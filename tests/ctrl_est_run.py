"""Stored outputs of the controller law and the torque estimators on recorded inputs
(``tests/data/ctrl_est_ref.npz``), so that a new implementation of either (issue 13: the
compiled kernels) is checked against the plain-Python one it replaced, not against itself.

The inputs are those of a closed loop: 1.5 s of the paper's 2-DOF experiment
(:func:`mrm_cosim.monolithic.run_closed_loop`, RARKF, robust law), recorded per joint
(``theta_meas``, ``q_meas``, ``current``, ``q_d``, ``q_d_dot``, ``q_d_ddot``, and the RARKF's
``tau_hat``). Stored, not re-simulated, so that a change of the plant does not move them. On
those inputs, per joint:

* every estimator method (:data:`ESTIMATORS`: 0-5, RARKF without its robust branch, method 5
  with and without the ripple's on-line fit), outputs ``tau_hat`` and ``mode`` (``tau_meas``,
  the same for all, once);
* the controller in :data:`CONTROLLERS` (robust law with each feedback, PD baseline, the
  delay-robust set, the friction compensators (43)-(44) on, and a low torque limit that clips),
  fed the recorded ``tau_hat``, outputs ``tau_cmd``, ``r`` and, for the three feedbacks
  (which alone set it), ``q_fb``.

Regenerate (only when a change of the law or the estimator is meant, and say so in the commit)::

    PYTHONPATH=$PWD NUMBA_CACHE_DIR=/tmp/numba python tests/ctrl_est_run.py

``tests/test_kernel_reference.py`` checks today's code against the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

FILE = Path(__file__).resolve().parent / "data" / "ctrl_est_ref.npz"
SECONDS = 1.5

#: name -> EstimatorParams changes (from the reference arm's data sheet)
ESTIMATORS: dict[str, dict[str, Any]] = {
    "m0": dict(method=0),
    "m1": dict(method=1),
    "m2": dict(method=2),
    "m3": dict(method=3),
    "m4": dict(method=4),
    "m4_norobust": dict(method=4, robust=0),
    "m5": dict(method=5),
    "m5_adapt": dict(method=5, ke_adapt=1),
}

#: name -> ControllerParams changes (nominal model of the reference arm, joint set per joint)
CONTROLLERS: dict[str, dict[str, Any]] = {
    "corrected": dict(),
    "link": dict(feedback=0),
    "motor": dict(feedback=1),
    "pd": dict(kind=1, feedback=1),
    "delay_robust": dict(k_r=0.02, k_i=0.0),
    "friction": dict(k_p=0.003, rho_p1=1e-4, rho_p2=0.001, rho_p3=5e-4, rho_p4=1e-6,
                     rho_D2=5e-4),
    "clipped": dict(tau_max=0.012),
}


#: the controllers whose ``q_fb`` is stored (the others share one of these feedbacks)
FEEDBACKS = ("corrected", "link", "motor")


def inputs() -> dict[str, np.ndarray]:
    """Record the closed loop's sensors, references and RARKF estimate (per joint ``_1, _2``)."""
    from mrm_cosim.monolithic import run_closed_loop
    from mrm_cosim.trajectory import SinusoidTrajectory

    res = run_closed_loop(SECONDS, estimator_method=4)
    assert not bool(res["diverged"])
    traj = SinusoidTrajectory(None)
    out = {"time": res["time"]}
    for i in (1, 2):
        for s in ("theta_meas", "q_meas", "current", "q_d", "q_d_dot", "tau_hat"):
            out[f"{s}_{i}"] = np.asarray(res[f"{s}_{i}"], dtype=float)
        out[f"q_d_ddot_{i}"] = np.array([traj.joint(i, t)[2] for t in res["time"]])
    return out


def estimator_params(i: int, changes: dict[str, Any]):
    from mrm_cosim.estimator import EstimatorParams
    from mrm_cosim.params import ArmParams

    return EstimatorParams.from_arm(ArmParams(), **changes)


def controller_params(i: int, changes: dict[str, Any]):
    from mrm_cosim.monolithic import controller_params_for
    from mrm_cosim.params import ArmParams

    # the stored runs predate the feed-forward's second low-pass (f_tau_ff, session 8): they
    # hold the law with tau_lp fed forward, f_tau_ff = 0
    base = controller_params_for(ArmParams(), i).replace(f_tau_ff=0.0)
    return base.replace(**changes).validate()


def run_estimator(inp: dict[str, np.ndarray], i: int, changes: dict[str, Any]):
    """``(tau_hat, tau_meas, mode)`` of one estimator over joint ``i``'s recorded inputs."""
    from mrm_cosim.estimator import estimate

    return estimate(None, inp[f"theta_meas_{i}"], inp[f"q_meas_{i}"], inp[f"current_{i}"],
                    estimator_params(i, changes))


def run_controller(inp: dict[str, np.ndarray], i: int, changes: dict[str, Any]):
    """``(tau_cmd, r, q_fb)`` of one controller over joint ``i``'s recorded inputs."""
    from mrm_cosim.controller import JointController

    c = JointController(controller_params(i, changes))
    n = len(inp["time"])
    out = np.empty((3, n))
    cols = [inp[f"{s}_{i}"].tolist() for s in
            ("theta_meas", "q_meas", "tau_hat", "q_d", "q_d_dot", "q_d_ddot")]
    for k in range(n):
        out[0, k] = c.step(*(col[k] for col in cols))
        out[1, k] = c.r
        out[2, k] = c.q_fb
    return out


def main() -> None:
    inp = inputs()
    data = dict(inp)
    for i in (1, 2):
        for name, ch in ESTIMATORS.items():
            th, tm, mode = run_estimator(inp, i, ch)
            data[f"est_{name}_{i}"] = th
            data[f"mode_{name}_{i}"] = mode.astype(np.int8)
            data[f"tau_meas_{i}"] = tm
        for name, ch in CONTROLLERS.items():
            out = run_controller(inp, i, ch)
            data[f"ctrl_{name}_{i}"] = out if name in FEEDBACKS else out[:2]
    np.savez_compressed(FILE, **data)
    print(f"wrote {FILE} ({len(data)} arrays, {len(inp['time'])} samples)")


if __name__ == "__main__":
    main()
