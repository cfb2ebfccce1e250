"""Road networks: the RoadNetwork tables and loaders for TNTP, GraphML (osmnx) and FleetPy."""

from services.network.core import RoadNetwork
from services.network.fleetpy import load_fleetpy_network
from services.network.graphml import load_graphml
from services.network.tables import NetworkArrays, build_network
from services.network.tntp import load_tntp_chicago

__all__ = [
    "NetworkArrays",
    "RoadNetwork",
    "build_network",
    "load_fleetpy_network",
    "load_graphml",
    "load_tntp_chicago",
]
