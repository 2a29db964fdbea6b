"""Parameter sweeps of a co-simulation scenario on dask.distributed.

``mrm-cosim sweep SCENARIO --vary plant.k_f0=uniform(2000,3000) --vary plant.m_p=list(0,0.3)
--samples N --seed S --out DIR [--scheduler tcp://HOST:8786] [--workers K]`` runs one
co-simulation per sample with the sampled parameters and writes ``DIR/summary.csv`` (a row per
sample: values, metrics, timings, error), plots, and with ``--keep-runs`` every sample's run.

* :mod:`~mrm_cosim.sweep.spec`: the ``--vary`` grammar, its checks, the sample plan;
* :mod:`~mrm_cosim.sweep.metrics`: the metrics of a run;
* :mod:`~mrm_cosim.sweep.engine`: running the samples on Dask, resuming, the summary;
* :mod:`~mrm_cosim.sweep.plots`: the figures.

>>> from mrm_cosim.sweep import prepare_sweep
>>> sw = prepare_sweep("scenarios/smoke.toml", ["plant.m_p=uniform(0,1)"], samples=4,
...                    out="out/sweep")                                    # doctest: +SKIP
>>> res = sw.run(workers=2)                                                # doctest: +SKIP
"""

from mrm_cosim.sweep.engine import (
    TIMING_COLUMNS,
    Sweep,
    SweepError,
    SweepResult,
    TextProgress,
    open_client,
    prepare_sweep,
    run_sample,
)
from mrm_cosim.sweep.spec import SpecError, VarySpec, parse_specs, plan

__all__ = [
    "TIMING_COLUMNS", "SpecError", "Sweep", "SweepError", "SweepResult", "TextProgress",
    "VarySpec", "open_client", "parse_specs", "plan", "prepare_sweep", "run_sample",
]
