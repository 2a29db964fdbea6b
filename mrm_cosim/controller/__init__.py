"""Decentralized robust joint controller (docs/model.md section 7) and its PD baseline."""

from mrm_cosim.controller.law import JointController, phi, ultimate_bound
from mrm_cosim.controller.params import (
    FEEDBACK_CORRECTED,
    FEEDBACK_LINK,
    FEEDBACK_MOTOR,
    FEEDBACK_NAMES,
    KIND_NAMES,
    KIND_PD,
    KIND_ROBUST,
    ControllerParams,
)

__all__ = [
    "FEEDBACK_CORRECTED",
    "FEEDBACK_LINK",
    "FEEDBACK_MOTOR",
    "FEEDBACK_NAMES",
    "KIND_NAMES",
    "KIND_PD",
    "KIND_ROBUST",
    "ControllerParams",
    "JointController",
    "phi",
    "ultimate_bound",
]
