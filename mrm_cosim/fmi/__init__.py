"""FMI layer: pythonfmu adapter support, FMU building, the co-simulation master, SSP."""
