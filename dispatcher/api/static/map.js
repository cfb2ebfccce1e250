/* ridepool fleet map: the road network and zones (GeoJSON), the fleet from /stream (live) or
   /view/frame (a finished run), drawn on two canvases. No library, nothing from the internet.
   The page's state is on window.fleetMap (tests and benchmarks read it). */
(function () {
  "use strict";

  const CONFIG = window.FLEET_MAP_CONFIG || { mode: "live" };
  const TOKEN = new URLSearchParams(window.location.search).get("access_token");
  const STATES = ["idle", "to_pickup", "occupied", "repositioning"];
  const COLORS = {
    idle: "#2e7d32",
    to_pickup: "#ef6c00",
    occupied: "#1565c0",
    repositioning: "#8e24aa",
  };
  const MOVE_MS = 600; // a vehicle glides to its new position in this time
  const FRAME_TIMES = 240; // draw times kept for fleetMap.frameTimes()

  const base = document.getElementById("base");
  const overlay = document.getElementById("overlay");
  const statusLine = document.getElementById("status");

  const state = {
    bbox: null, // [min_lon, min_lat, max_lon, max_lat]
    edges: null, // Float64Array of lon/lat pairs: x0 y0 x1 y1 per edge
    zones: [], // {zone_id, lon, lat, points: Float64Array | null, rings: [[lon, lat]...] }
    zoneById: new Map(),
    vehicles: new Map(), // id -> {id, state, lon, lat, onboard, capacity, from, to, t0}
    requests: [],
    arrows: [],
    metrics: null,
    clock: null,
    message: null,
    messages: 0,
    ready: false,
    error: null,
    frameTimes: [],
    dirty: true,
  };

  for (const s of STATES) document.documentElement.style.setProperty("--" + s, COLORS[s]);

  // -- fetching ------------------------------------------------------------------------------

  function withToken(path) {
    if (!TOKEN) return path;
    return path + (path.includes("?") ? "&" : "?") + "access_token=" + encodeURIComponent(TOKEN);
  }

  async function getJSON(path) {
    const headers = TOKEN ? { Authorization: "Bearer " + TOKEN } : {};
    const response = await fetch(path, { headers });
    if (!response.ok) {
      let detail = response.statusText;
      try {
        detail = (await response.json()).detail || detail;
      } catch (e) {
        /* not JSON */
      }
      throw new Error(path + ": " + response.status + " " + detail);
    }
    return response.json();
  }

  function setStatus(text, kind) {
    statusLine.textContent = text;
    statusLine.dataset.status = kind;
  }

  // -- projection: equirectangular, scaled by cos(latitude) so the map is not squashed --------

  const view = { kx: 1, ky: 1, ox: 0, oy: 0, width: 0, height: 0, ratio: 1 };

  function fit() {
    const rect = overlay.getBoundingClientRect();
    view.ratio = window.devicePixelRatio || 1;
    view.width = Math.max(1, rect.width);
    view.height = Math.max(1, rect.height);
    for (const c of [base, overlay]) {
      c.width = Math.round(view.width * view.ratio);
      c.height = Math.round(view.height * view.ratio);
    }
    if (!state.bbox) return;
    const [x0, y0, x1, y1] = state.bbox;
    const stretch = Math.abs(y1) <= 90 ? Math.cos((((y0 + y1) / 2) * Math.PI) / 180) : 1;
    const w = Math.max(x1 - x0, 1e-9) * stretch;
    const h = Math.max(y1 - y0, 1e-9);
    const margin = 16;
    const scale = Math.min((view.width - 2 * margin) / w, (view.height - 2 * margin) / h);
    view.kx = scale * stretch;
    view.ky = -scale;
    view.ox = (view.width - w * scale) / 2 - x0 * view.kx;
    view.oy = (view.height + h * scale) / 2 - y0 * view.ky;
  }

  function px(lon) {
    return lon * view.kx + view.ox;
  }
  function py(lat) {
    return lat * view.ky + view.oy;
  }

  // -- the base layer: edges and zones, drawn once per resize ------------------------------------

  function zoneHue(id) {
    return (id * 137.508) % 360;
  }

  function drawBase() {
    const g = base.getContext("2d");
    g.setTransform(view.ratio, 0, 0, view.ratio, 0, 0);
    g.clearRect(0, 0, view.width, view.height);
    for (const z of state.zones) {
      g.fillStyle = "hsla(" + zoneHue(z.zone_id) + ", 60%, 55%, 0.18)";
      g.strokeStyle = "hsla(" + zoneHue(z.zone_id) + ", 60%, 40%, 0.5)";
      for (const ring of z.rings) {
        g.beginPath();
        ring.forEach(([lon, lat], i) => (i ? g.lineTo(px(lon), py(lat)) : g.moveTo(px(lon), py(lat))));
        g.closePath();
        g.fill();
        g.stroke();
      }
      if (z.points) {
        g.beginPath();
        for (let i = 0; i < z.points.length; i += 2) {
          g.rect(px(z.points[i]) - 2.5, py(z.points[i + 1]) - 2.5, 5, 5);
        }
        g.fill();
      }
    }
    const e = state.edges;
    if (e) {
      g.strokeStyle = "rgba(90, 90, 90, 0.45)";
      g.lineWidth = 1;
      g.beginPath();
      for (let i = 0; i < e.length; i += 4) {
        g.moveTo(px(e[i]), py(e[i + 1]));
        g.lineTo(px(e[i + 2]), py(e[i + 3]));
      }
      g.stroke();
    }
    g.fillStyle = "rgba(40, 40, 40, 0.8)";
    for (const z of state.zones) {
      g.beginPath();
      g.arc(px(z.lon), py(z.lat), 2, 0, 2 * Math.PI);
      g.fill();
    }
  }

  function loadZones(collection) {
    state.zones = collection.features.map((f) => {
      const p = f.properties;
      const geom = f.geometry || { type: "MultiPoint", coordinates: [] };
      let rings = [];
      let points = null;
      if (geom.type === "Polygon") rings = geom.coordinates;
      else if (geom.type === "MultiPolygon") rings = geom.coordinates.flat();
      else if (geom.type === "MultiPoint") points = Float64Array.from(geom.coordinates.flat());
      return { zone_id: p.zone_id, lon: p.centroid_lon, lat: p.centroid_lat, rings, points };
    });
    state.zoneById = new Map(state.zones.map((z) => [z.zone_id, z]));
  }

  function loadEdges(collection) {
    // every segment of every LineString (a curved road has more than two points)
    const segments = [];
    for (const f of collection.features) {
      const c = f.geometry.coordinates;
      for (let i = 1; i < c.length; i += 1) segments.push(c[i - 1][0], c[i - 1][1], c[i][0], c[i][1]);
    }
    state.edges = Float64Array.from(segments);
    state.edgeCount = collection.features.length;
  }

  // -- messages: the fleet, requests, arrows and the panel -------------------------------------

  function applyMessage(msg) {
    const now = performance.now();
    const seen = new Set();
    for (const v of msg.vehicles) {
      seen.add(v.vehicle_id);
      const old = state.vehicles.get(v.vehicle_id);
      const lon = v.lon;
      const lat = v.lat;
      const from = old ? position(old, now) : [lon, lat];
      state.vehicles.set(v.vehicle_id, {
        id: v.vehicle_id,
        state: v.state,
        lon,
        lat,
        onboard: v.onboard,
        capacity: v.capacity_seats,
        time_s: v.time_s,
        next: v.next_stops && v.next_stops.length ? v.next_stops[0] : null,
        target: v.repositioning,
        from,
        t0: now,
      });
    }
    for (const id of Array.from(state.vehicles.keys())) if (!seen.has(id)) state.vehicles.delete(id);
    state.requests = msg.requests.filter((r) => r.status === "pending" || r.status === "assigned");
    if (msg.kind === "orders" || msg.kind === "snapshot") state.arrows = arrowsOf(msg.orders);
    state.metrics = msg.metrics;
    state.clock = msg.clock;
    state.message = msg;
    state.messages += 1;
    updatePanel(msg);
    state.dirty = true;
  }

  function arrowsOf(orders) {
    const byPair = new Map();
    for (const o of orders || []) {
      if (o.from_zone === o.target_zone || o.from_zone < 0 || o.target_zone < 0) continue;
      const key = o.from_zone + ">" + o.target_zone;
      const a = byPair.get(key) || { from_zone: o.from_zone, to_zone: o.target_zone, count: 0 };
      a.count += 1;
      byPair.set(key, a);
    }
    return Array.from(byPair.values());
  }

  function hhmmss(s) {
    if (s === null || s === undefined) return "–";
    const t = Math.floor(s);
    const d = Math.floor(t / 86400);
    const h = Math.floor((t % 86400) / 3600);
    const m = Math.floor((t % 3600) / 60);
    const pad = (x) => String(x).padStart(2, "0");
    return (d ? d + "d " : "") + pad(h) + ":" + pad(m) + ":" + pad(t % 60);
  }

  function seconds(x) {
    return x === null || x === undefined ? "–" : Math.round(x) + " s";
  }

  function text(id, value) {
    document.getElementById(id).textContent = value;
  }

  function updatePanel(msg) {
    const m = msg.metrics;
    text("p-clock", hhmmss(msg.now_s));
    text("p-batch", msg.batch_no === null || msg.batch_no === undefined ? "–" : String(msg.batch_no));
    text("p-requests", String(m.requests));
    text("p-served", String(m.served));
    text("p-share", m.served_share === null ? "–" : (100 * m.served_share).toFixed(1) + " %");
    text("p-wait", seconds(m.mean_wait_s));
    text("p-planned", seconds(m.mean_planned_wait_s));
    if (msg.kind === "batch") {
      text("p-last", Object.keys(msg.assigned).length + " assigned, " + msg.rejected.length + " rejected");
    }
    for (const s of STATES) text("c-" + s, String(m.states[s]));
    text("c-pending", String(state.requests.filter((r) => r.status === "pending").length));
    text("c-assigned", String(state.requests.filter((r) => r.status === "assigned").length));
    text("c-arrows", String(state.arrows.reduce((n, a) => n + a.count, 0)));
  }

  // -- the overlay: vehicles, requests, arrows; redrawn in requestAnimationFrame -----------------

  function position(v, now) {
    const f = Math.min(1, (now - v.t0) / MOVE_MS);
    return [v.from[0] + (v.lon - v.from[0]) * f, v.from[1] + (v.lat - v.from[1]) * f];
  }

  function drawArrow(g, x0, y0, x1, y1, width) {
    const angle = Math.atan2(y1 - y0, x1 - x0);
    const head = 6 + 2 * width;
    g.lineWidth = width;
    g.beginPath();
    g.moveTo(x0, y0);
    g.lineTo(x1 - Math.cos(angle) * head * 0.8, y1 - Math.sin(angle) * head * 0.8);
    g.stroke();
    g.beginPath();
    g.moveTo(x1, y1);
    g.lineTo(x1 - head * Math.cos(angle - 0.45), y1 - head * Math.sin(angle - 0.45));
    g.lineTo(x1 - head * Math.cos(angle + 0.45), y1 - head * Math.sin(angle + 0.45));
    g.closePath();
    g.fill();
  }

  function drawOverlay(now) {
    const g = overlay.getContext("2d");
    g.setTransform(view.ratio, 0, 0, view.ratio, 0, 0);
    g.clearRect(0, 0, view.width, view.height);
    // requests: pending as red rings at their origin, assigned as orange dots
    g.lineWidth = 1.5;
    g.strokeStyle = "#d32f2f";
    g.beginPath();
    for (const r of state.requests) {
      if (r.status !== "pending") continue;
      g.moveTo(px(r.origin_lon) + 4, py(r.origin_lat));
      g.arc(px(r.origin_lon), py(r.origin_lat), 4, 0, 2 * Math.PI);
    }
    g.stroke();
    g.fillStyle = "#ffb74d";
    g.strokeStyle = "#ef6c00";
    g.beginPath();
    for (const r of state.requests) {
      if (r.status !== "assigned") continue;
      g.moveTo(px(r.origin_lon) + 3.5, py(r.origin_lat));
      g.arc(px(r.origin_lon), py(r.origin_lat), 3.5, 0, 2 * Math.PI);
    }
    g.fill();
    g.stroke();
    // repositioning: arrows from zone centroid to zone centroid, wider for more vehicles
    g.strokeStyle = "rgba(142, 36, 170, 0.8)";
    g.fillStyle = "rgba(142, 36, 170, 0.8)";
    for (const a of state.arrows) {
      const z0 = state.zoneById.get(a.from_zone);
      const z1 = state.zoneById.get(a.to_zone);
      if (!z0 || !z1) continue;
      drawArrow(g, px(z0.lon), py(z0.lat), px(z1.lon), py(z1.lat), Math.min(6, 1 + a.count));
    }
    // each busy vehicle's next stop: a thin line to it
    g.lineWidth = 1;
    g.strokeStyle = "rgba(60, 60, 60, 0.35)";
    g.beginPath();
    for (const v of state.vehicles.values()) {
      if (!v.next) continue;
      const [lon, lat] = position(v, now);
      g.moveTo(px(lon), py(lat));
      g.lineTo(px(v.next.lon), py(v.next.lat));
    }
    g.stroke();
    // vehicles: one disc per vehicle in its state's colour (one path per colour), occupancy
    // as a white inner disc growing with the seats taken
    let moving = false;
    const spots = [];
    for (const s of STATES) {
      g.fillStyle = COLORS[s];
      g.beginPath();
      for (const v of state.vehicles.values()) {
        if (v.state !== s) continue;
        const [lon, lat] = position(v, now);
        if (now - v.t0 < MOVE_MS) moving = true;
        const x = px(lon);
        const y = py(lat);
        g.moveTo(x + 5, y);
        g.arc(x, y, 5, 0, 2 * Math.PI);
        if (v.onboard > 0) spots.push(x, y, (3.5 * v.onboard) / Math.max(1, v.capacity));
      }
      g.fill();
    }
    g.fillStyle = "#fff";
    g.beginPath();
    for (let i = 0; i < spots.length; i += 3) {
      g.moveTo(spots[i] + spots[i + 2], spots[i + 1]);
      g.arc(spots[i], spots[i + 1], spots[i + 2], 0, 2 * Math.PI);
    }
    g.fill();
    return moving;
  }

  function frame() {
    const now = performance.now();
    if (state.dirty) {
      const t0 = performance.now();
      const moving = drawOverlay(now);
      const t1 = performance.now();
      state.frameTimes.push(t1 - t0);
      if (state.frameTimes.length > FRAME_TIMES) state.frameTimes.shift();
      state.dirty = moving;
    }
    window.requestAnimationFrame(frame);
  }

  function resize() {
    fit();
    drawBase();
    state.dirty = true;
  }

  // -- sources: the live stream, or a finished run's frames ----------------------------------------

  function openStream() {
    const source = new EventSource(withToken("stream"));
    for (const kind of ["snapshot", "batch", "orders"]) {
      source.addEventListener(kind, (e) => {
        applyMessage(JSON.parse(e.data));
        setStatus("live: " + state.messages + " messages", "live");
      });
    }
    source.addEventListener("run_lost", (e) => {
      source.close(); // no batch will come: the store lost the run
      setStatus(JSON.parse(e.data).detail, "error");
    });
    source.onerror = () => setStatus("stream interrupted; reconnecting…", "reconnecting");
  }

  const player = { times: [], index: 0, playing: false, timer: null, loading: null };

  async function showFrame(index) {
    player.index = Math.max(0, Math.min(player.times.length - 1, index));
    const t = player.times[player.index];
    document.getElementById("slider").value = String(t);
    const load = getJSON(withToken("view/frame?t=" + t));
    player.loading = load;
    const msg = await load;
    if (player.loading === load) {
      applyMessage(msg);
      setStatus("replay of a finished run at " + hhmmss(t), "view");
    }
  }

  async function openView() {
    const info = await getJSON(withToken("view/timeline"));
    player.times = info.times_s;
    const slider = document.getElementById("slider");
    slider.min = String(player.times[0]);
    slider.max = String(player.times[player.times.length - 1]);
    slider.step = String(info.step_s);
    document.getElementById("player").hidden = false;
    const indexOf = (t) => Math.round((t - player.times[0]) / info.step_s);
    slider.addEventListener("input", () => showFrame(indexOf(Number(slider.value))));
    const button = document.getElementById("play");
    button.addEventListener("click", () => (player.playing ? pause() : play()));
    function play() {
      player.playing = true;
      button.textContent = "pause";
      const tick = async () => {
        if (!player.playing) return;
        const perSecond = Number(document.getElementById("speed").value);
        const stepFrames = Math.max(1, Math.round(perSecond / info.step_s / 4));
        if (player.index >= player.times.length - 1) return pause();
        await showFrame(player.index + stepFrames);
        player.timer = window.setTimeout(tick, 250);
      };
      tick();
    }
    function pause() {
      player.playing = false;
      button.textContent = "play";
      window.clearTimeout(player.timer);
    }
    window.fleetMap.play = play;
    window.fleetMap.pause = pause;
    window.fleetMap.seek = (t) => showFrame(indexOf(t));
    await showFrame(0);
  }

  async function start() {
    try {
      const info = await getJSON(withToken(CONFIG.mode === "view" ? "view/network" : "network"));
      state.bbox = info.bbox;
      const [edges, zones] = await Promise.all([
        getJSON(withToken(CONFIG.mode === "view" ? "view/network/edges" : "network/edges")),
        getJSON(withToken(CONFIG.mode === "view" ? "view/zones" : "zones")),
      ]);
      loadEdges(edges);
      loadZones(zones);
      resize();
      window.addEventListener("resize", resize);
      window.requestAnimationFrame(frame);
      state.ready = true;
      setStatus("connecting…", "connecting");
      if (CONFIG.mode === "view") await openView();
      else openStream();
    } catch (err) {
      state.error = String(err.message || err);
      setStatus(state.error, "error");
    }
  }

  // -- what tests and benchmarks read ------------------------------------------------------------

  window.fleetMap = {
    colors: COLORS,
    ready: () => state.ready,
    error: () => state.error,
    messages: () => state.messages,
    clock: () => state.clock,
    counts() {
      const out = Object.fromEntries(STATES.map((s) => [s, 0]));
      for (const v of state.vehicles.values()) out[v.state] += 1;
      return out;
    },
    vehicles() {
      const now = performance.now();
      return Array.from(state.vehicles.values(), (v) => {
        const [lon, lat] = position(v, now);
        return {
          vehicle_id: v.id,
          state: v.state,
          color: COLORS[v.state],
          lon: v.lon,
          lat: v.lat,
          x: px(lon),
          y: py(lat),
          onboard: v.onboard,
          capacity_seats: v.capacity,
        };
      });
    },
    requests: () => state.requests.map((r) => ({ id: r.id, status: r.status })),
    arrows() {
      return state.arrows.map((a) => {
        const z0 = state.zoneById.get(a.from_zone);
        const z1 = state.zoneById.get(a.to_zone);
        return {
          ...a,
          from: z0 ? [px(z0.lon), py(z0.lat)] : null,
          to: z1 ? [px(z1.lon), py(z1.lat)] : null,
        };
      });
    },
    panel() {
      const get = (id) => document.getElementById(id).textContent;
      return {
        clock: get("p-clock"),
        batch: get("p-batch"),
        requests: Number(get("p-requests")),
        served: Number(get("p-served")),
        served_share: get("p-share"),
        wait: get("p-wait"),
        planned_wait: get("p-planned"),
        counts: Object.fromEntries(STATES.map((s) => [s, Number(get("c-" + s))])),
      };
    },
    frameTimes: () => state.frameTimes.slice(),
    /* One full draw of the overlay now, in ms (the benchmark calls it in a loop); `flush`
       reads a pixel back, so the time includes the canvas's rasterisation. */
    drawOnce(flush) {
      const t0 = performance.now();
      drawOverlay(t0);
      if (flush) overlay.getContext("2d").getImageData(0, 0, 1, 1);
      return performance.now() - t0;
    },
    /* Redraw in each of the next `n` animation frames; resolves with the draw times and the
       intervals between frames, in ms. */
    measureFrames(n) {
      return new Promise((resolve) => {
        const draws = [];
        const intervals = [];
        let last = null;
        const step = (ts) => {
          if (last !== null) intervals.push(ts - last);
          last = ts;
          const t0 = performance.now();
          drawOverlay(t0);
          overlay.getContext("2d").getImageData(0, 0, 1, 1);
          draws.push(performance.now() - t0);
          if (draws.length < n) window.requestAnimationFrame(step);
          else resolve({ draws, intervals });
        };
        window.requestAnimationFrame(step);
      });
    },
    baseFeatures: () => ({ edges: state.edgeCount || 0, zones: state.zones.length }),
  };

  start();
})();
