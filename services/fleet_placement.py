"""Where the fleet starts: ridepool's seeded uniform draw, or FleetPy's.

- "uniform" (the default): each vehicle on an access node drawn uniformly from the generator
  `derive_rng(seed, "fleet")` (`simulator_client.world.world.initial_nodes`).
- "fleetpy": FleetPy's draw when no initial state or vehicle distribution file is given
  (TUM-VT/FleetPy, src/FleetSimulationBase.py, `load_initial_state`): the candidates are the
  network's stop-only nodes ("boarding nodes", `get_must_stop_nodes`; in FleetPy's example
  network the 28 nodes every request starts and ends at), or every node if it has none, each
  with probability 1 / count. FleetPy reseeds numpy's global legacy generator (MT19937) with the
  scenario's `random_seed` just before, then, vehicle by vehicle in the iteration order of the
  Python set of (operator, vehicle id) pairs, draws r and takes the first candidate whose running
  sum of probabilities reaches r, then draws the vehicle's state of charge. Here the same
  sequence comes from a local `np.random.RandomState(seed)` (not the global one), so seed 0 gives
  the fleet of FleetPy's example configuration (`random_seed` 0).

With a vehicle distribution file (FleetPy's `op_init_veh_distribution`, `init_veh_dist.csv`:
node_index, probability) FleetPy draws the same way over the file's rows in file order with the
file's probabilities (`--initial-positions` with a probability column); they are used as given
when they sum to 1 (within 1e-9), else scaled to sum to 1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

PLACEMENTS = ("uniform", "fleetpy")


def fleetpy_vehicle_order(fleet_size: int) -> list[int]:
    """Vehicle ids in the order FleetPy places them: CPython's iteration order of the set of
    (operator 0, vehicle id) pairs built in id order (tuple hashes of ints do not vary between
    runs)."""
    pairs = set()
    for vid in range(fleet_size):
        pairs.add((0, vid))
    return [vid for _op, vid in pairs]


def fleetpy_start_nodes(
    candidates: Sequence[int] | np.ndarray,
    fleet_size: int,
    seed: int,
    probabilities: Sequence[float] | np.ndarray | None = None,
) -> list[int]:
    """Each vehicle's start node, picked from `candidates` (in FleetPy's node order, or a
    distribution file's row order with its `probabilities`) as FleetPy does; returns the picks by
    vehicle id."""
    if fleet_size < 0:
        raise ValueError(f"fleet_size must be >= 0, not {fleet_size}")
    if len(candidates) == 0:
        raise ValueError("no candidate nodes to place the fleet on")
    if probabilities is None:
        weights = [1.0 / len(candidates)] * len(candidates)
    else:
        weights = [float(p) for p in probabilities]
        total = sum(weights)
        if len(weights) != len(candidates) or not all(w >= 0 for w in weights) or total <= 0:
            raise ValueError("probabilities must be >= 0, one per candidate, with a sum > 0")
        if abs(total - 1.0) > 1e-9:
            weights = [w / total for w in weights]
    rng = np.random.RandomState(seed)
    picks = [int(candidates[-1])] * fleet_size
    for vid in fleetpy_vehicle_order(fleet_size):
        r = rng.random_sample()
        running = 0.0
        for node, probability in zip(candidates, weights, strict=True):  # FleetPy's running sum
            running += probability
            if running >= r:
                picks[vid] = int(node)
                break
        # (a sum that rounds below r keeps the last candidate: FleetPy would place no node)
        rng.random_sample()  # FleetPy's state-of-charge draw, 0.5 * (1 + r)
    return picks
