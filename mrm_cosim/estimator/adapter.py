"""The torque estimator behind flat, named inputs, outputs and parameters (for the FMU).

:class:`EstimatorStepper` holds the whole state of one estimator instance (one joint);
``fmus/rarkf_estimator.py`` only copies values between it and pythonfmu. No FMI import here.

Timing: ``advance(theta_meas, q_meas, current, t, h)`` processes the inputs sampled at ``t``
(as a co-simulation master sets them before ``do_step(t, h)``) and leaves the estimate for
that sample on the outputs; ``h`` must be a whole number ``n >= 1`` of sample periods
``h_s`` and the held inputs are then processed ``n`` times (the estimator is a sampled system
at ``h_s`` behind a zero-order hold). Before the first step the outputs show what the first step
will return for the initial inputs (every filter starts at its first measurement).
"""

from __future__ import annotations

import copy
import math
from typing import Any

from mrm_cosim.estimator.estimator import TorqueEstimator
from mrm_cosim.estimator.params import (
    ESTIMATOR_FIELDS,
    INT_FIELDS,
    EstimatorParams,
    estimator_field_info,
)
from mrm_cosim.params import ParameterError
from mrm_cosim.ports import ESTIMATOR_INPUTS, ESTIMATOR_OUTPUTS, Port


class EstimatorStepper:
    """One per-joint estimator with named I/O."""

    def __init__(self, params: EstimatorParams) -> None:
        self.est = TorqueEstimator(params)
        self.h_s = float(params.h_s)
        self._h = self._n = None  # the last communication step and its sample count
        #: the last step's (tau_hat, tau_meas, robust_mode), as the kernel returned them (read
        #: back through the estimator's attributes they cost 1.5 us a step, this 0.2 us)
        self._last = (0.0, 0.0, 0)

    @staticmethod
    def ports() -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order."""
        params = []
        for name in ESTIMATOR_FIELDS:
            info = estimator_field_info(name)
            params.append(
                Port(
                    name,
                    "parameter",
                    info["unit"],
                    info["description"],
                    "Integer" if name in INT_FIELDS else "Real",
                    info["default"],
                )
            )
        return ESTIMATOR_INPUTS + ESTIMATOR_OUTPUTS + params

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> EstimatorStepper:
        """Build from a flat name -> value mapping; ParameterError names the first bad one."""
        unknown = sorted(set(values) - set(ESTIMATOR_FIELDS))
        if unknown:
            raise ParameterError(f"unknown estimator parameter(s): {', '.join(unknown)}")
        for k, v in values.items():
            if not math.isfinite(float(v)):
                raise ParameterError(f"parameter {k} = {v!r} is not a finite number")
        kw = {
            k: (int(v) if k in INT_FIELDS and float(v) == int(v) else float(v))
            for k, v in values.items()
        }
        return cls(EstimatorParams(**kw))

    def warm_up(self) -> None:
        """Compile the estimator before the first step (:meth:`TorqueEstimator.warm_up`)."""
        self.est.warm_up()

    def advance(
        self, theta_meas: float, q_meas: float, current: float, t: float, h: float
    ) -> str | None:
        """Process the inputs of time ``t`` over a step ``h``; returns an error message or None."""
        if h != self._h:
            n = round(h / self.h_s)
            if n < 1 or abs(n * self.h_s - h) > 1e-9 * max(h, 1e-12):
                return (
                    f"communication step {h!r} s is not a positive multiple of the estimator's"
                    f" sample period h_s = {self.h_s!r} s"
                )
            self._h, self._n = h, n
        if not (math.isfinite(theta_meas) and math.isfinite(q_meas) and math.isfinite(current)):
            return (
                f"estimator input not finite at t = {t:.6g} s: theta_meas = {theta_meas}, "
                f"q_meas = {q_meas}, current = {current}"
            )
        self._last = self.est.step(theta_meas, q_meas, current, self._n)
        return None

    def initial_outputs(self, theta_meas: float, q_meas: float, current: float) -> dict[str, float]:
        """Outputs before the first step: what the first step will return for these inputs
        (the state is not changed)."""
        if not (math.isfinite(theta_meas) and math.isfinite(q_meas) and math.isfinite(current)):
            return {"tau_hat": 0.0, "tau_meas": 0.0, "robust_mode": 0}
        probe = copy.deepcopy(self.est)
        tau_hat, tm, mode = probe.step(theta_meas, q_meas, current)
        return {"tau_hat": tau_hat, "tau_meas": tm, "robust_mode": int(mode)}

    def outputs(self) -> dict[str, float]:
        e = self.est
        return {"tau_hat": e.tau_hat, "tau_meas": e.tau_meas, "robust_mode": int(e.mode)}

    def write_outputs(self, target: Any, values: dict[str, float] | None = None) -> None:
        """Set the outputs as attributes of ``target`` (the FMU adapter)."""
        if values is None:
            target.tau_hat, target.tau_meas, target.robust_mode = self._last
            return
        for k, v in values.items():
            setattr(target, k, v)
