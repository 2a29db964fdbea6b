"""Co-simulation: scenario files, a fixed-step master on fmpy, results, SSP export/import.

Command line: ``mrm-cosim run SCENARIO [--out DIR] [--algorithm jacobi|gauss-seidel]
[--stop-time T] [--fmu-dir DIR] [--build] [--no-plots] [--progress]`` (a ``.toml`` scenario
or an ``.ssp``) and ``mrm-cosim export-ssp SCENARIO -o FILE.ssp``. Scenario format:
:mod:`mrm_cosim.cosim.scenario`; stepping semantics: :mod:`mrm_cosim.cosim.master`.

Loop delay (measured, paper scenario, 10 s, tracking RMS of ``q_i - q_d_i`` after 2 s):

==================================  ===========  ==============  ===========================
run                                 joint 1      joint 2         equals
==================================  ===========  ==============  ===========================
Jacobi, 1 ms                        1.204e-4     8.942e-5        ~ monolithic delay 1
Gauss-Seidel, 1 ms (derived order)  1.237e-4     8.743e-5        monolithic delay 0 (1e-12)
Jacobi, 0.1 ms, ctrl/est every 10   1.199e-4     8.995e-5        (delay stays 1 ms)
Gauss-Seidel, 0.1 ms, every 10      1.231e-4     8.758e-5        (no delay)
monolithic delay 0 / 1 / 2          1.237e-4 / 1.189e-4 / 6.56e-4 ; 8.744e-5 / 8.935e-5 / 4.07e-3
==================================  ===========  ==============  ===========================

In Jacobi order the controller sees the encoders one step late (one FMU, the controller, on
the encoder path) and the torque estimate two steps late (estimator and controller); in the
derived Gauss-Seidel order (estimators, controllers, plant, trajectory) nothing is late. With a
0.1 ms communication step and the 1 ms algorithms stepping every 10th point, a Jacobi master
(libcosim's semantics: a decimated component publishes where its step ends) still delays by one
control sample; Gauss-Seidel does not.

>>> from mrm_cosim.cosim import load_scenario, Master, write_csv
>>> res = Master(load_scenario("scenarios/smoke.toml")).run()   # doctest: +SKIP
>>> write_csv(res, "out/smoke/results.csv")                      # doctest: +SKIP
"""

from mrm_cosim.cosim.master import (
    CosimError,
    Master,
    Results,
    gauss_seidel_order,
    run_scenario,
    text_progress,
)
from mrm_cosim.cosim.record import plot, read_csv, write_csv
from mrm_cosim.cosim.scenario import (
    Component,
    Connection,
    Scenario,
    ScenarioError,
    check_wiring,
    fmu_info,
    load_scenario,
)

__all__ = [
    "Component", "Connection", "CosimError", "Master", "Results", "Scenario", "ScenarioError",
    "check_wiring", "fmu_info", "gauss_seidel_order", "load_scenario", "plot", "read_csv",
    "run_scenario", "text_progress", "write_csv",
]
