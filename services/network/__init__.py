"""Road networks: the RoadNetwork tables and loaders for TNTP, GraphML (osmnx) and FleetPy.

The names below are imported from their modules on first use (PEP 562 `__getattr__`), so that
`from services.network.core import ...` or `from services.network import RoadNetwork` does not
import every loader (the loaders and the table builder bring in scipy, shapely and networkx).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.network.core import RoadNetwork
    from services.network.fleetpy import load_fleetpy_network
    from services.network.graphml import load_graphml
    from services.network.tables import NetworkArrays, build_network
    from services.network.tntp import load_tntp_chicago

_HOMES = {
    "NetworkArrays": "services.network.tables",
    "RoadNetwork": "services.network.core",
    "build_network": "services.network.tables",
    "load_fleetpy_network": "services.network.fleetpy",
    "load_graphml": "services.network.graphml",
    "load_tntp_chicago": "services.network.tntp",
}

__all__ = [
    "NetworkArrays",
    "RoadNetwork",
    "build_network",
    "load_fleetpy_network",
    "load_graphml",
    "load_tntp_chicago",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value
