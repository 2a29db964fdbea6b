"""One measurement file and the model it is compared with: what compare, diagnose and improve
read, for one file (the CLI) or many (:mod:`mrm_cosim.sweep.fleet`, on Dask workers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mrm_cosim.params import ArmParams, Effects, ParameterError


def load_model_or_reference(model: str | Path | None) -> tuple[ArmParams, Effects]:
    """The model file's arm and effects (:func:`mrm_cosim.diagnosis.improve.load_model`), or
    the reference arm without effects when ``model`` is None.

    Raises
    ------
    ParameterError
        Naming the model file and what is wrong with it.
    """
    if model is None:
        return ArmParams(), Effects()
    from mrm_cosim.diagnosis.improve import load_model

    return load_model(model)


def load_case(data: str | Path, model: str | Path | None = None,
              arm: ArmParams | None = None, effects: Effects | None = None
              ) -> tuple[dict[str, np.ndarray], ArmParams, Effects]:
    """Load a measurement file for the diagnosis tools, with the model to compare it with.

    The model's ``tau_max``, ``K_t`` and ``gamma`` bound what a plausible current and torque
    are (docs/measurements.md); its sample period becomes the file's.

    Parameters
    ----------
    data
        Measurement file (.csv or .csv.gz, docs/measurements.md).
    model
        Model file (TOML), or None for the reference arm; ignored when ``arm`` is given.
    arm, effects
        An already loaded model (a fleet loads its model file once).

    Returns
    -------
    data, arm, effects

    Raises
    ------
    ParameterError
        The model file is bad, or the file's sample period is outside the model's range.
    mrm_cosim.measurements.MeasurementError
        The file cannot be read, breaks a rule of the format, or is too short or too coarse
        for the diagnosis.
    """
    from mrm_cosim.measurements import load_measurements
    from mrm_cosim.measurements.io import check_for_diagnosis

    if arm is None:
        arm, effects = load_model_or_reference(model)
    effects = effects if effects is not None else Effects()
    values = load_measurements(data, arm=arm)
    h = float(values["time"][1] - values["time"][0])
    if abs(h - arm.h_s) > 1e-9 * arm.h_s:
        try:
            arm = arm.replace(h_s=h).validate()
        except ParameterError as exc:
            raise ParameterError(f"{data}: sample period {h:g} s: {exc}") from None
    check_for_diagnosis(values, data)
    return values, arm, effects
