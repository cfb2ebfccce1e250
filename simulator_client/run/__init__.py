"""One run: the embedded runner, its KPIs, its output files and the `ridepool simulate` command."""
