"""The command line: the `ridepool` command table (main.py) and the commands that span parts
(experiment and report, the operator commands)."""
