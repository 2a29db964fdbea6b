"""RarkfEstimator: per-joint joint-torque estimator (docs/model.md sections 2 and 6) as an FMI 2.0
co-simulation slave.

A thin adapter over :class:`mrm_cosim.estimator.EstimatorStepper`: inputs ``theta_meas``,
``q_meas``, ``current``; outputs ``tau_hat``, ``tau_meas`` (eq. (13)), ``robust_mode``
(Integer 0/1); parameters every field of ``EstimatorParams`` (Integer ``method``, default 4 =
RARKF). One ``do_step(t, h)`` processes the inputs of time ``t`` once per sample period ``h_s``
in ``h``. Errors (a bad parameter, a non-finite input): ``mrm_cosim.fmi.slave`` and
``docs/fmu_errors.md``.
"""

from mrm_cosim.estimator.adapter import EstimatorStepper
from mrm_cosim.fmi.slave import MrmSlave, declare


class RarkfEstimator(MrmSlave):
    author = "mrm-cosim"
    description = "Joint-torque estimator from dual encoders, RARKF and baselines (docs/model.md 6)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # robust_mode (an Integer, outside the shim's buffer) from the core's state, which
        # the shim's native steps update too
        declare(self, EstimatorStepper.ports(), {"robust_mode": self._robust_mode})

    def _robust_mode(self):
        return self.robust_mode if self._mrm_native is None else self._core.robust_mode

    def start(self):
        params = {p.name: getattr(self, p.name)
                  for p in EstimatorStepper.ports() if p.causality == "parameter"}
        self._core = EstimatorStepper.from_values(params)
        self._core.warm_up()
        self.limit_step(self._core.h_s)
        self._core.write_outputs(
            self, self._core.initial_outputs(self.theta_meas, self.q_meas, self.current)
        )

    def step(self, current_time, step_size):
        msg = self._core.advance(
            self.theta_meas, self.q_meas, self.current, current_time, step_size
        )
        if msg is None:
            self._core.write_outputs(self)
        return msg

    def native_step(self, buf):
        # the shim then steps the estimator on its buffer without entering Python
        return self._core.native_step(buf.slot)
