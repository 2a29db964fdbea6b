"""RarkfEstimator: per-joint joint-torque estimator (docs/model.md sections 2 and 6) as an FMI 2.0
co-simulation slave.

A thin adapter over :class:`mrm_cosim.estimator.EstimatorStepper`: inputs ``theta_meas``,
``q_meas``, ``current``; outputs ``tau_hat``, ``tau_meas`` (eq. (13)), ``robust_mode``
(Integer 0/1); parameters every field of ``EstimatorParams`` (Integer ``method``, default 4 =
RARKF). One ``do_step(t, h)`` processes the inputs of time ``t`` once per sample period ``h_s``
in ``h``. A bad parameter is logged with fmi2Error at the end of initialization and the first
``do_step`` then fails (the pattern of ``fmus/mrm_plant.py``).
"""

from pythonfmu import Fmi2Slave

from mrm_cosim.estimator.adapter import EstimatorStepper
from mrm_cosim.fmi.slave import declare, fast_get_real, fast_set_real, report_error


class RarkfEstimator(Fmi2Slave):
    author = "mrm-cosim"
    description = "Joint-torque estimator from dual encoders, RARKF and baselines (docs/model.md 6)"

    get_real = fast_get_real
    set_real = fast_set_real

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._mrm_error = None
        self._core = None
        declare(self, EstimatorStepper.ports())

    def exit_initialization_mode(self):
        try:
            self._core = EstimatorStepper.from_values(self._values())
        except ValueError as exc:
            report_error(self, str(exc))
            return
        self._core.write_outputs(
            self, self._core.initial_outputs(self.theta_meas, self.q_meas, self.current)
        )

    def _values(self):
        return {
            p.name: getattr(self, p.name)
            for p in EstimatorStepper.ports()
            if p.causality == "parameter"
        }

    def do_step(self, current_time, step_size):
        if self._mrm_error is not None:
            raise ValueError(self._mrm_error)
        msg = self._core.advance(
            self.theta_meas, self.q_meas, self.current, current_time, step_size
        )
        if msg is not None:
            raise RuntimeError(msg)
        self._core.write_outputs(self)
        return True
