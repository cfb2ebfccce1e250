"""`GET /stream`'s producer (`StreamHub`) and messages, and the map's GeoJSON base layer.

The hub runs on its own event loop here (`asyncio.run`), fed by a real `DispatcherCore` whose
batches run in another thread, as the routes run them; the HTTP stream itself is exercised in a
real browser (test_map_browser.py).
"""

from __future__ import annotations

import asyncio
import threading

import orjson
from asgi_sync import sync_client
from map_harness import map_scenario

from dispatcher.api.app import create_app
from dispatcher.api.fleet_stream import StreamHub
from dispatcher.api.settings import DispatcherSettings
from dispatcher.service import DispatcherCore
from dispatcher.service.events import BatchEvent
from services.ids import NodeId, VehicleId
from services.state.memory import MemoryFleetStore

BATCHES = 10
JOIN_S = 30.0
"""Bound on waiting for the batch thread (a bound on a wait, not a timing assertion)."""


def core_of(sc) -> DispatcherCore:
    settings = DispatcherSettings(end_s=3600.0, repositioning=False)
    app = create_app(settings, store=MemoryFleetStore(), scenario=sc)
    core: DispatcherCore = app.state.core
    for vid, node in enumerate((0, 5, 11)):
        core.register_vehicle(VehicleId(vid), NodeId(node), time_s=0.0)
    return core


async def until(predicate, what: str) -> None:
    for _ in range(2000):
        if predicate():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_slow_client_is_dropped_and_the_others_get_every_batch() -> None:
    core = core_of(map_scenario())

    async def main() -> None:
        hub = StreamHub(core, client_queue=4)
        hub.start()
        slow, fast = await hub.subscribe(), await hub.subscribe()
        got: list[str] = []

        async def read() -> None:
            while (item := await fast.queue.get()) is not None:
                got.append(item[0])

        reader = asyncio.create_task(read())
        for k in range(BATCHES):
            await asyncio.to_thread(core.advance_clock, 60.0 * k)
            await until(lambda k=k: hub.stats.messages == k + 1, f"message {k}")
        assert slow.dropped and slow not in hub.clients
        assert slow.queue.get_nowait() is None and slow.queue.empty()  # its stream ends
        assert hub.stats.clients_dropped == 1
        await until(lambda: len(got) == 1 + BATCHES, "the fast client's messages")
        assert got == ["snapshot"] + ["batch"] * BATCHES
        assert not fast.dropped
        await hub.close()
        await reader

    asyncio.run(main())


def test_the_batches_never_wait_for_the_stream() -> None:
    """The producer stuck in a store read: every batch still commits; then the messages follow."""
    core = core_of(map_scenario())
    release = threading.Event()
    done = threading.Event()

    async def main() -> None:
        hub = StreamHub(core)
        hub.start()
        client = await hub.subscribe()
        build = hub.build

        def stuck_build(kind: str, event: BatchEvent | None) -> str:
            release.wait(JOIN_S)
            return build(kind, event)

        hub.build = stuck_build  # type: ignore[method-assign]

        def batches() -> None:
            for k in range(BATCHES):
                core.advance_clock(60.0 * k)
            done.set()

        thread = threading.Thread(target=batches)
        thread.start()
        await asyncio.to_thread(done.wait, JOIN_S)
        assert done.is_set(), "the batches waited for the stuck stream"
        assert core.clock().batch_no == BATCHES - 1
        assert hub.stats.messages == 0
        release.set()
        await until(lambda: hub.stats.messages == BATCHES, "the delayed messages")
        kinds = [client.queue.get_nowait()[0] for _ in range(1 + BATCHES)]
        assert kinds == ["snapshot"] + ["batch"] * BATCHES
        thread.join(JOIN_S)
        await hub.close()

    asyncio.run(main())


def test_a_message_names_nodes_by_external_id_with_their_coordinates() -> None:
    sc = map_scenario()
    net = sc.network
    core = core_of(sc)
    rec, _ = core.add_request(
        origin=NodeId(1), destination=NodeId(4), time_s=30.0, client_request_id="a"
    )
    answer = core.advance_clock(60.0)
    batch = answer.batches[-1]  # batches 0 and 1
    hub = StreamHub(core)
    event = BatchEvent(batch.batch_no, batch.now_s, batch, ())
    msg = orjson.loads(hub.build("batch", event))
    assert msg["kind"] == "batch" and msg["batch_no"] == 1 and msg["now_s"] == 60.0
    assert msg["assigned"] == {str(rec.id): 0} and msg["rejected"] == []
    v0 = next(v for v in msg["vehicles"] if v["vehicle_id"] == 0)
    assert v0["state"] == "to_pickup"
    assert v0["node"] == int(net.external_ids[0])
    assert (v0["lat"], v0["lon"]) == (float(net.lat[0]), float(net.lon[0]))
    stop = v0["next_stops"][0]
    assert stop["node"] == int(net.external_ids[1]) and stop["kind"] == "pickup"
    assert (stop["lat"], stop["lon"]) == (float(net.lat[1]), float(net.lon[1]))
    (req,) = msg["requests"]
    assert req["status"] == "assigned" and req["vehicle_id"] == 0
    assert req["origin"] == int(net.external_ids[1])
    assert (req["destination_lat"], req["destination_lon"]) == (
        float(net.lat[4]),
        float(net.lon[4]),
    )
    m = msg["metrics"]
    assert m["requests"] == 1 and m["served"] == 0 and m["assigned"] == 1
    assert m["states"] == {"idle": 2, "to_pickup": 1, "occupied": 0, "repositioning": 0}
    assert m["mean_planned_wait_s"] == core.get_request(rec.id).pickup_eta_s - 30.0


def test_base_layer_geojson() -> None:
    sc = map_scenario()
    app = create_app(
        DispatcherSettings(end_s=3600.0, repositioning=False),
        store=MemoryFleetStore(),
        scenario=sc,
    )
    net = sc.network
    with sync_client(app) as api:
        info = api.get("/network").json()
        assert info["node_count"] == net.node_count == info["access_node_count"]
        assert info["bbox"] == [net.lon.min(), net.lat.min(), net.lon.max(), net.lat.max()]
        edges = api.get("/network/edges").json()["features"]
        assert len(edges) == net.edge_count
        first = edges[0]
        a, b = int(net.edge_from[0]), int(net.edge_to[0])
        assert first["properties"]["from"] == int(net.external_ids[a])
        assert first["properties"]["to"] == int(net.external_ids[b])
        assert first["geometry"]["coordinates"] == [
            [net.lon[a], net.lat[a]],
            [net.lon[b], net.lat[b]],
        ]
        west = f"-90,40,{net.lon[2]},43"
        nodes = api.get("/network/nodes", params={"bbox": west}).json()["features"]
        assert [f["properties"]["id"] for f in nodes] == [int(x) for x in net.external_ids[:3]]
        bad = api.get("/network/nodes", params={"bbox": "1,2,3"})
        assert bad.status_code == 422 and "bbox='1,2,3'" in bad.json()["detail"]
        zones = api.get("/zones").json()["features"]
        assert [z["properties"]["zone_id"] for z in zones] == [0, 1, 2]
        c = int(sc.zoning.centroids[1])
        assert zones[1]["properties"]["centroid_node"] == int(net.external_ids[c])
        assert zones[1]["properties"]["centroid_lat"] == net.lat[c]
        assert sum(z["properties"]["node_count"] for z in zones) == net.node_count


def test_a_quiet_stream_ends_with_run_lost_once_the_store_lost_the_run(monkeypatch) -> None:
    import dispatcher.api.routes_stream as routes

    monkeypatch.setattr(routes, "RUN_CHECK_S", 0.05)
    core = core_of(map_scenario())
    store = core.store
    assert isinstance(store, MemoryFleetStore)

    async def main() -> tuple[list[dict], list[dict]]:
        hub = StreamHub(core)
        hub.start()
        got: list[dict] = []

        async def read() -> None:
            async for event in routes._events(hub, await hub.subscribe()):
                got.append(event)

        reader = asyncio.create_task(read())
        await until(lambda: len(got) == 1, "the snapshot")
        await asyncio.sleep(0.3)  # quiet: several checks find the run and send nothing
        before = list(got)
        store.lose_run()
        await asyncio.wait_for(reader, JOIN_S)  # the stream ends by itself
        await hub.close()
        return before, got

    before, got = asyncio.run(main())
    assert [e["event"] for e in before] == ["snapshot"]
    assert [e["event"] for e in got] == ["snapshot", "run_lost"]
    lost = orjson.loads(got[-1]["data"])
    assert lost["error"] == "run_lost" and "the store lost run" in lost["detail"]
