"""In-process closed loop, no FMI: plant -> estimator -> controller -> plant.

:func:`run_closed_loop` is the reference against which the co-simulations are compared. Timing
follows docs/measurements.md section 2: the sensors are sampled at ``t_k``; each joint's
estimator turns them into ``tau_hat_k``; each joint's controller computes ``tau_cmd_k`` from its
own signals at ``t_k``; the plant holds ``tau_cmd_(k - d)`` over ``[t_k, t_k+1]``,
``d = delay_samples`` (``d = 0``: the computation is taken as instantaneous; a Jacobi
co-simulation adds ``d >= 1``).

Estimator: ``mrm_cosim.estimator`` (docs/model.md section 6), selected by ``estimator_method``
(its ``METHODS``: 0 unfiltered eq. (13) ... 5 RARKF on the kinematic-error-compensated torsion).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from mrm_cosim.controller import (
    FEEDBACK_NAMES,
    KIND_NAMES,
    ControllerParams,
    JointController,
)
from mrm_cosim.estimator import EstimatorParams, TorqueEstimator
from mrm_cosim.params import ArmParams, Effects, ParameterError
from mrm_cosim.plant.dynamics import N_SUB
from mrm_cosim.plant.model import initial_state
from mrm_cosim.plant.stepper import PlantStepper
from mrm_cosim.trajectory import SinusoidTrajectory, TrajectoryParams


def nominal_arm(arm: ArmParams, model_error: dict[str, float] | None) -> ArmParams:
    """The model the controller and estimator believe in.

    ``model_error`` maps ``"stiffness"`` (relative change of ``k_f0`` and ``k_w0``),
    ``"friction"`` (of ``f_c, f_s, b``) and ``"inertia"`` (of ``I_m``) to a relative error, e.g.
    ``{"stiffness": -0.2, "friction": 0.3}``: the nominal stiffness 20 % low, friction 30 % high.
    """
    if not model_error:
        return arm
    known = {"stiffness", "friction", "inertia"}
    bad = sorted(set(model_error) - known)
    if bad:
        raise ParameterError(f"unknown model_error key(s) {bad}; known: {sorted(known)}")
    s = 1.0 + model_error.get("stiffness", 0.0)
    f = 1.0 + model_error.get("friction", 0.0)
    m = 1.0 + model_error.get("inertia", 0.0)
    if min(s, f, m) <= 0.0:
        raise ParameterError(f"model_error {model_error} makes a nominal value non-positive")
    return arm.replace(
        k_f0=arm.k_f0 * s,
        k_w0=arm.k_w0 * s,
        f_c=arm.f_c * f,
        f_s=arm.f_s * f,
        b=arm.b * f,
        I_m=arm.I_m * m,
    )


def controller_params_for(
    arm: ArmParams, joint: int, base: ControllerParams | None = None, **changes: Any
) -> ControllerParams:
    """``base`` (default :class:`ControllerParams()`) with the nominal model taken from ``arm``
    and the joint number set."""
    base = base or ControllerParams()
    nominal = {
        k: getattr(arm, k)
        for k in (
            "gamma",
            "I_m",
            "f_c",
            "f_s",
            "f_tau",
            "b",
            "k_f0",
            "c_f",
            "k_w0",
            "c_w",
            "A_ke",
            "phi_ke",
            "tau_max",
        )
    }
    nominal["h"] = arm.h_s
    return replace(base, joint=joint, **nominal, **changes).validate()


def make_estimator(method: int, arm: ArmParams, joint: int) -> TorqueEstimator:
    """The torque estimator of joint ``joint`` (docs/model.md section 6) with ``arm``'s
    nominal model; ``method`` is one of ``mrm_cosim.estimator``'s ``METHODS`` (ParameterError
    otherwise). Both joints share one module, so ``joint`` does not change it."""
    return TorqueEstimator(EstimatorParams.from_arm(arm, method=int(method)))


def run_closed_loop(
    stop_time: float = 10.0,
    *,
    trajectory: TrajectoryParams | None = None,
    estimator_method: int = 4,
    controller_kind: str = "robust",
    feedback: str | None = None,
    controller_params: ControllerParams | Sequence[ControllerParams] | None = None,
    model_error: dict[str, float] | None = None,
    delay_samples: int = 0,
    arm: ArmParams | None = None,
    effects: Effects | None = None,
    n_sub: int = N_SUB,
    stop_on_divergence: bool = True,
) -> dict[str, np.ndarray]:
    """Simulate the closed loop of docs/model.md sections 5-7 from hanging rest.

    Parameters
    ----------
    stop_time
        Duration (s); ``round(stop_time / h_s)`` samples.
    trajectory
        Reference (default: the paper's 0.5 rad sinusoids, see :mod:`mrm_cosim.trajectory`).
    estimator_method
        Method number of ``mrm_cosim.estimator`` (0 unfiltered, 1 low-pass, 2 Kalman,
        3 AREKF, 4 RARKF, 5 RARKF with the kinematic error compensated).
    controller_kind
        ``"robust"`` (paper's law (41)) or ``"pd"`` (baseline on ``theta / gamma``).
    feedback
        ``"link"``, ``"motor"`` or ``"corrected"``; None: the kind's default.
    controller_params
        One :class:`ControllerParams` for both joints, or one per joint; its nominal model values
        are replaced by those of ``arm`` (with ``model_error``) and its ``joint`` set.
    model_error
        Relative errors of the controller's and the estimator's nominal model, see
        :func:`nominal_arm`; the plant keeps ``arm``.
    delay_samples
        Loop delay ``d``: the plant holds the command computed ``d`` samples earlier.
    arm, effects
        Plant parameters (default reference) and effects (default none).

    Returns
    -------
    dict of arrays
        ``time``; per joint ``i``: ``q_i, q_dot_i, theta_i, q_d_i, q_d_dot_i, tau_f_i,
        tau_hat_i, tau_meas_i, tau_cmd_i`` (applied over the step), ``tau_calc_i`` (computed at
        that sample), ``r_i, q_fb_i, robust_mode_i, current_i, theta_meas_i, q_meas_i``;
        ``diverged`` (0-d, True if the run stopped early, arrays then truncated).
    """
    arm = (arm or ArmParams()).validate()
    effects = (effects or Effects()).validate()
    if controller_kind not in KIND_NAMES:
        raise ParameterError(
            f"controller_kind {controller_kind!r} is not one of {sorted(KIND_NAMES)}"
        )
    if feedback is not None and feedback not in FEEDBACK_NAMES:
        raise ParameterError(f"feedback {feedback!r} is not one of {sorted(FEEDBACK_NAMES)}")
    d = int(delay_samples)
    if d < 0 or d != delay_samples:
        raise ParameterError(f"delay_samples = {delay_samples!r} must be an integer >= 0")
    nom = nominal_arm(arm, model_error)
    if controller_params is None or isinstance(controller_params, ControllerParams):
        bases = [controller_params, controller_params]
    else:
        bases = list(controller_params)
    ctrls = []
    for j in (1, 2):
        base = bases[j - 1]
        if base is None:
            base = ControllerParams.pd_baseline() if controller_kind == "pd" else ControllerParams()
        ch: dict[str, Any] = {"kind": KIND_NAMES[controller_kind]}
        if feedback is not None:
            ch["feedback"] = FEEDBACK_NAMES[feedback]
        ctrls.append(JointController(controller_params_for(nom, j, base, **ch)))
    ests = [make_estimator(estimator_method, nom, j) for j in (1, 2)]
    traj = SinusoidTrajectory(trajectory)
    plant = PlantStepper(arm, effects, initial_state(gamma=arm.gamma), n_sub)

    h = arm.h_s
    n = int(round(stop_time / h))
    names = (
        "q",
        "q_dot",
        "theta",
        "q_d",
        "q_d_dot",
        "tau_f",
        "tau_hat",
        "tau_meas",
        "tau_cmd",
        "tau_calc",
        "r",
        "q_fb",
        "robust_mode",
        "current",
        "theta_meas",
        "q_meas",
    )
    rec = {f"{s}_{i}": np.zeros(n) for s in names for i in (1, 2)}
    time = h * np.arange(n)
    pending = [(0.0, 0.0)] * d  # commands computed but not yet applied (oldest first)
    done = n
    diverged = False
    r_ = {k: rec[k] for k in rec}
    for k in range(n):
        t = k * h
        o = plant.outputs()
        calc = []
        for j in range(2):
            i = j + 1
            thm, qm, cur = o[f"theta_meas_{i}"], o[f"q_meas_{i}"], o[f"current_{i}"]
            tau_hat, tau_meas, mode = ests[j].step(thm, qm, cur)
            qd, qdd, qddd = traj.joint(i, t)
            c = ctrls[j]
            u = c.step(thm, qm, tau_hat, qd, qdd, qddd)
            calc.append(u)
            r_[f"q_{i}"][k] = o[f"q_{i}"]
            r_[f"q_dot_{i}"][k] = o[f"q_dot_{i}"]
            r_[f"theta_{i}"][k] = o[f"theta_{i}"]
            r_[f"q_d_{i}"][k] = qd
            r_[f"q_d_dot_{i}"][k] = qdd
            r_[f"tau_f_{i}"][k] = o[f"tau_f_{i}"]
            r_[f"tau_hat_{i}"][k] = tau_hat
            r_[f"tau_meas_{i}"][k] = tau_meas
            r_[f"tau_calc_{i}"][k] = u
            r_[f"r_{i}"][k] = c.r
            r_[f"q_fb_{i}"][k] = c.q_fb
            r_[f"robust_mode_{i}"][k] = float(mode)
            r_[f"current_{i}"][k] = cur
            r_[f"theta_meas_{i}"][k] = thm
            r_[f"q_meas_{i}"][k] = qm
        if d:
            pending.append((calc[0], calc[1]))
            u1, u2 = pending.pop(0)
        else:
            u1, u2 = calc
        r_["tau_cmd_1"][k] = u1
        r_["tau_cmd_2"][k] = u2
        msg = plant.advance(u1, u2, t, h)
        if msg is not None or not all(math.isfinite(v) for v in (u1, u2)):
            if not stop_on_divergence:
                raise RuntimeError(msg)
            done, diverged = k + 1, True
            break
    out = {"time": time[:done]}
    out.update({k: v[:done] for k, v in rec.items()})
    out["diverged"] = np.array(diverged)
    return out


def tracking_errors(res: dict[str, np.ndarray], t_from: float = 2.0) -> dict[str, float]:
    """RMS and max of the true link error ``q_i - q_d_i`` after ``t_from`` (rad), per joint;
    ``inf`` for a diverged run."""
    out: dict[str, float] = {}
    m = res["time"] >= t_from
    for i in (1, 2):
        if bool(res["diverged"]) or not m.any():
            out[f"rms_{i}"] = out[f"max_{i}"] = math.inf
            continue
        e = res[f"q_{i}"][m] - res[f"q_d_{i}"][m]
        out[f"rms_{i}"] = float(np.sqrt(np.mean(e * e)))
        out[f"max_{i}"] = float(np.max(np.abs(e)))
    return out
