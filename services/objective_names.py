"""The objectives' names, codes and FleetPy's default weights (`services.objective` uses them).

Apart from the compiled kernels, so that the command line can list `--objective`'s choices and
defaults (and print `--help`) without importing numba.
"""

SYSTEM_TIME, DISTANCE_AND_USER_TIMES = 0, 1
OBJECTIVES = ("system-time", "distance-and-user-times")
"""Names (the CLI's `--objective` choices), indexed by code."""

FLEETPY_VALUE_OF_TIME_CT_PER_S = 0.45833
FLEETPY_DISTANCE_COST_CT_PER_M = 0.0694
FLEETPY_MAX_DISTANCE_M = 100_000.0
FLEETPY_MAX_DELAY_S = 7200.0
