"""The FMU adapter scripts (one pythonfmu slave class each); installed as
``mrm_cosim.fmu_scripts``, built into FMUs by :func:`mrm_cosim.fmi.build.build_all`."""
