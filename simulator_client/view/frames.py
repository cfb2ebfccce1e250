"""A finished run as frames of the fleet map (pure): the `GET /stream` message at any time t.

Built from the run's event table (`events.parquet`, node ids already dense: see
`simulator_client.view.server`). At time t:
  - a vehicle's state and occupancy are those of its last `vehicle_state` event at or before t;
    its position is interpolated along the `moved` leg it is on (straight between the leg's
    ends), else the end of its last leg, else where its first state event put it;
  - a request is pending from its request time until assigned or rejected, assigned until
    picked up;
  - the panel: requests received, served (dropped off) and their share, the mean wait of the
    pick-ups so far; the arrows: the last repositioning tick's moves (the `repositioning_started`
    events of one time) up to one interval after it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from services.network import RoadNetwork

STATES = ("idle", "to_pickup", "occupied", "repositioning")


def _ints(frame: pd.DataFrame, column: str) -> np.ndarray:
    return frame[column].to_numpy(dtype=np.int64)


def _floats(frame: pd.DataFrame, column: str) -> np.ndarray:
    return frame[column].to_numpy(dtype=np.float64)


@dataclass(frozen=True)
class _Vehicle:
    state_t: np.ndarray
    states: list[str]
    onboard: np.ndarray
    state_node: np.ndarray
    depart: np.ndarray
    arrive: np.ndarray
    move_from: np.ndarray
    move_to: np.ndarray


class RunFrames:
    """The frames of one run: `frame(t)` for t in [start_s, final_s]."""

    def __init__(
        self,
        events: pd.DataFrame,
        network: RoadNetwork,
        zone_of_node: np.ndarray,
        *,
        capacity_seats: int,
        start_s: float,
        final_s: float,
        repositioning_interval_s: float = 900.0,
    ) -> None:
        self.network, self.capacity_seats = network, capacity_seats
        self.start_s, self.final_s = float(start_s), float(final_s)
        self.interval_s = float(repositioning_interval_s)
        self._ext = network.external_ids
        self._zone = np.asarray(zone_of_node)
        rows = events.sort_values("seq", kind="stable")
        by_kind = {str(k): g for k, g in rows.groupby("kind", sort=False)}
        empty = rows.iloc[0:0]
        self._vehicles = self._read_vehicles(
            by_kind.get("vehicle_state", empty), by_kind.get("moved", empty)
        )
        self._read_requests(by_kind, empty)
        orders = by_kind.get("repositioning_started", empty)
        self._order_t = _floats(orders, "time_s")
        self._order_vid = _ints(orders, "vehicle_id")
        self._order_from = _ints(orders, "from_node")
        self._order_to = _ints(orders, "target_node")

    # -- reading ---------------------------------------------------------------------------------

    @staticmethod
    def _read_vehicles(states: pd.DataFrame, moves: pd.DataFrame) -> dict[int, _Vehicle]:
        out: dict[int, _Vehicle] = {}
        moves_of = {int(v): g for v, g in moves.groupby("vehicle_id", sort=False)}
        for vid, g in states.groupby("vehicle_id", sort=True):
            m = moves_of.get(int(vid), moves.iloc[0:0]).sort_values("depart_s", kind="stable")
            out[int(vid)] = _Vehicle(
                state_t=_floats(g, "time_s"),
                states=[str(s) for s in g["state"]],
                onboard=_ints(g, "onboard"),
                state_node=_ints(g, "node"),
                depart=_floats(m, "depart_s"),
                arrive=_floats(m, "arrive_s"),
                move_from=_ints(m, "from_node"),
                move_to=_ints(m, "to_node"),
            )
        return out

    def _read_requests(self, by_kind: dict[str, pd.DataFrame], empty: pd.DataFrame) -> None:
        req = by_kind.get("request", empty)
        ids = _ints(req, "request_id")
        self._req_ids = ids
        self._req_t = _floats(req, "time_s")
        self._req_origin = _ints(req, "origin")
        self._req_dest = _ints(req, "destination")
        index = {int(r): i for i, r in enumerate(ids)}

        def first_time(kind: str) -> np.ndarray:
            """Per request (in `ids` order): when it first had the event, inf if never."""
            out = np.full(len(ids), np.inf)
            g = by_kind.get(kind, empty)
            for rid, t in zip(_ints(g, "request_id"), _floats(g, "time_s"), strict=True):
                i = index.get(int(rid))
                if i is not None and t < out[i]:
                    out[i] = t
            return out

        self._assigned_t = first_time("assigned")
        self._rejected_t = first_time("rejected")
        self._picked_t = first_time("picked_up")
        self._dropped_t = first_time("dropped_off")
        self._vehicle_of = np.full(len(ids), -1, dtype=np.int64)
        g = by_kind.get("assigned", empty)
        for rid, vid in zip(_ints(g, "request_id"), _ints(g, "vehicle_id"), strict=True):
            self._vehicle_of[index[int(rid)]] = vid

    # -- frames ----------------------------------------------------------------------------------

    def times_s(self, step_s: float = 60.0) -> list[float]:
        count = int(np.floor((self.final_s - self.start_s) / step_s + 1e-9))
        return [self.start_s + k * step_s for k in range(count + 1)]

    def _node(self, name: str, node: int, base: str | None = None) -> dict[str, Any]:
        lat, lon = float(self.network.lat[node]), float(self.network.lon[node])
        if name == "node":
            return {"node": int(self._ext[node]), "lat": lat, "lon": lon}
        base = name if base is None else base
        return {name: int(self._ext[node]), f"{base}_lat": lat, f"{base}_lon": lon}

    def _vehicle(self, vid: int, v: _Vehicle, t: float) -> dict[str, Any] | None:
        i = int(np.searchsorted(v.state_t, t, side="right")) - 1
        if i < 0:
            return None  # not on the road yet
        lat, lon = self.network.lat, self.network.lon
        node = int(v.state_node[i])
        x, y = float(lon[node]), float(lat[node])
        j = int(np.searchsorted(v.depart, t, side="right")) - 1
        if j >= 0:
            a, b = int(v.move_from[j]), int(v.move_to[j])
            span = v.arrive[j] - v.depart[j]
            f = 1.0 if span <= 0 else min(1.0, max(0.0, (t - v.depart[j]) / span))
            node = b if f >= 1.0 else a
            x = float(lon[a] + (lon[b] - lon[a]) * f)
            y = float(lat[a] + (lat[b] - lat[a]) * f)
        return {
            "vehicle_id": vid,
            "state": v.states[i],
            "node": int(self._ext[node]),
            "lat": y,
            "lon": x,
            "time_s": t,
            "onboard": int(v.onboard[i]),
            "capacity_seats": self.capacity_seats,
            "next_stops": [],
            "repositioning": None,
        }

    def frame(self, t: float) -> dict[str, Any]:
        """The map's message at time `t` (a snapshot: `GET /stream`'s format)."""
        t = float(t)
        vehicles = [v for vid, data in self._vehicles.items() if (v := self._vehicle(vid, data, t))]
        received = self._req_t <= t
        decided = np.minimum(self._assigned_t, self._rejected_t) <= t
        pending = received & ~decided
        assigned = (self._assigned_t <= t) & ~(self._picked_t <= t)
        requests = []
        for i in np.flatnonzero(pending | assigned):
            vid = int(self._vehicle_of[i])
            requests.append(
                {
                    "id": int(self._req_ids[i]),
                    "status": "pending" if pending[i] else "assigned",
                    "vehicle_id": None if pending[i] or vid < 0 else vid,
                    "time_s": float(self._req_t[i]),
                    "pickup_eta_s": None,
                    **self._node("origin", int(self._req_origin[i])),
                    **self._node("destination", int(self._req_dest[i])),
                }
            )
        return {
            "kind": "snapshot",
            "batch_no": None,
            "now_s": t,
            "clock": {"now_s": t, "mode": "view", "start_s": self.start_s, "end_s": self.final_s},
            "vehicles": vehicles,
            "requests": requests,
            "assigned": {},
            "rejected": [],
            "reassigned": {},
            "orders": self._orders(t),
            "metrics": self._metrics(t, vehicles, int(received.sum())),
        }

    def _orders(self, t: float) -> list[dict[str, Any]]:
        i = int(np.searchsorted(self._order_t, t, side="right")) - 1
        if i < 0 or t - self._order_t[i] >= self.interval_s:
            return []
        tick_t = self._order_t[i]
        out = []
        for j in np.flatnonzero(self._order_t == tick_t):
            a, b = int(self._order_from[j]), int(self._order_to[j])
            out.append(
                {
                    "vehicle_id": int(self._order_vid[j]),
                    **self._node("from_node", a, "from"),
                    "from_zone": int(self._zone[a]),
                    **self._node("target_node", b, "target"),
                    "target_zone": int(self._zone[b]),
                }
            )
        return out

    def _metrics(self, t: float, vehicles: list[dict[str, Any]], received: int) -> dict[str, Any]:
        served = int((self._dropped_t <= t).sum())
        picked = self._picked_t <= t
        waits = self._picked_t[picked] - self._req_t[picked]
        states = [v["state"] for v in vehicles]
        return {
            "requests": received,
            "served": served,
            "served_share": served / received if received else None,
            "assigned": int((self._assigned_t <= t).sum()),
            "rejected": int((self._rejected_t <= t).sum()),
            "picked_up": int(picked.sum()),
            "cancelled": 0,
            "mean_wait_s": float(waits.mean()) if waits.size else None,
            "mean_planned_wait_s": None,
            "states": {s: states.count(s) for s in STATES},
        }
