"""Joint-torque estimation from dual encoders (docs/model.md sections 2 and 6).

* :func:`tau_meas` -- eq. (13) with the full inverse compliance;
* :class:`TorqueEstimator` -- one joint, one interface for every method (0 unfiltered,
  1 low-pass, 2 Kalman, 3 AREKF, 4 RARKF, 5 RARKF on kinematic-error-compensated torsion);
* :func:`estimate` -- the same over whole arrays;
* :class:`EstimatorParams` -- every parameter, validated: the joint's data sheet and the few
  constants of the noise model and adaptation (docs/model.md section 6.1);
* :class:`EstimatorStepper` -- named ports for the FMU adapter ``fmus/rarkf_estimator.py``.
"""

from mrm_cosim.estimator.adapter import EstimatorStepper
from mrm_cosim.estimator.core import (
    adapt_log_omega,
    beta,
    kf_predict,
    kf_update,
    lowpass_design,
    meas_var,
    rarkf_update,
    rw_process_var,
    tau_meas,
    tau_meas_np,
    torsion_noise_var,
)
from mrm_cosim.estimator.estimator import TorqueEstimator, estimate
from mrm_cosim.estimator.params import METHODS, EstimatorParams

__all__ = [
    "METHODS",
    "adapt_log_omega",
    "meas_var",
    "rw_process_var",
    "torsion_noise_var",
    "EstimatorParams",
    "EstimatorStepper",
    "TorqueEstimator",
    "beta",
    "estimate",
    "kf_predict",
    "kf_update",
    "lowpass_design",
    "rarkf_update",
    "tau_meas",
    "tau_meas_np",
]
