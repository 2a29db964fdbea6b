"""Post-processing of recorded runs: the paper's figures (CCDC 2022, Figs. 1-8).

* :func:`paper_figures` -- Figs. 1-8 as PNG files from a dict of recorded columns;
* :func:`load_results_csv` -- a co-simulation ``results.csv`` as such a dict;
* :func:`map_columns` -- either naming scheme (in-process ``q_1`` or co-simulation
  ``plant.q_1``) to the canonical names, with a clear error for a missing column;
* :func:`lowpass_offline` -- the method-1 low-pass run over a recorded ``tau_meas``.
"""

from mrm_cosim.results.figures import (
    FIGURES,
    SIGNALS,
    load_results_csv,
    lowpass_offline,
    map_columns,
    paper_figures,
)

__all__ = [
    "FIGURES",
    "SIGNALS",
    "load_results_csv",
    "lowpass_offline",
    "map_columns",
    "paper_figures",
]
