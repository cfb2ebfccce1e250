"""The assignment's command-line choices shared by every command that assigns or labels a run
(`ridepool simulate`, `replay`, `up`, `dispatcher`, the experiment grid)."""

from __future__ import annotations

import argparse

from dispatcher.types import AssignmentConfig

LOCK_ASSIGNED_HELP = (
    "v2rb: keep a request assigned but not yet picked up with its vehicle (faster; default: any "
    "vehicle may take it at the next batch, the paper's eq. 9)"
)


def assignment_config_of(args: argparse.Namespace) -> AssignmentConfig:
    """The `AssignmentConfig` of --assignment and --lock-assigned."""
    return AssignmentConfig(
        method=args.assignment, reassign_unpicked=not getattr(args, "lock_assigned", False)
    )
