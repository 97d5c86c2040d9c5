// The auvloc operator console: the map, the tables and the actions, from the console's frames.
// Plain JavaScript and SVG, no library, no build step: the page works offline.
//
// Frames come over the WebSocket /ws (the first message sent is the token); each carries the
// latest state and, of the histories (tracks, F and CRLB, plans), what this page has not seen.
// The map is the planner's East-North frame: world layers are drawn in metres under one
// transform (pan and zoom change only it), symbols and labels in screen pixels.
"use strict";

(() => {
  const SVG_NS = "http://www.w3.org/2000/svg";
  const TRACK_POINTS = 600; // as many as the console keeps
  const PLAN_ROWS = 200; // as many plans as the console keeps
  const HISTORY_S = 1800;
  const STATUS_STALE_S = 5;
  const MEASURES_KEPT = 2000;
  const PLOT_GAP_INTERVALS = 4;
  const TOKEN_KEY = "auvloc-console-token";
  const $ = (id) => document.getElementById(id);

  const state = {
    frame: null,
    tracks: new Map(), // name -> [[e, n], ...]
    metrics: [],
    plans: [],
    preview: null,
    token: sessionStorage.getItem(TOKEN_KEY),
    tokenRequired: false,
    connected: false,
    busy: false, // a replan, commit, pause or resume is waiting for the daemon
    holding: false, // a hold is: it has its own, one at a time, and waits for nothing else
    expanded: new Set(), // the vessels whose row shows its error in full
  };
  // follow: fit everything on every frame, until the operator pans or zooms (Fit all: again).
  // fitted: once fitted to what there is (until then the view is 1 px a metre, whatever fits)
  const view = { e0: 0, n0: 0, s: 1, follow: true, fitted: false, width: 1, height: 1 };
  const drawn = {
    vessels: new Map(),
    targets: new Map(),
    ellipses: new Map(),
    links: new Map(),
    paths: new Map(),
    slots: new Map(),
    truth: new Map(),
    rows: { vessels: new Map(), targets: new Map() },
  };
  // What tests and benchmarks read: frames taken, the last version, update durations (ms).
  const probe = {
    frames: 0,
    version: 0,
    updates: [],
    painted: [],
    trackPoints: () => [...state.tracks.values()].reduce((n, track) => n + track.filter((p) => p !== null).length, 0),
    screen: (east, north) => toScreen(east, north), // where a point of the map is drawn (px)
  };
  window.auvlocConsole = probe;

  // Helpers -------------------------------------------------------------------------------------

  function svg(tag, attributes, parent) {
    const element = document.createElementNS(SVG_NS, tag);
    for (const [key, value] of Object.entries(attributes || {})) element.setAttribute(key, value);
    if (parent) parent.appendChild(element);
    return element;
  }

  function fixed(value, digits) {
    return value === null || value === undefined ? "–" : value.toFixed(digits);
  }

  function setText(element, text) {
    if (element.textContent !== text) element.textContent = text;
  }

  function toScreen(east, north) {
    return [view.width / 2 + (east - view.e0) * view.s, view.height / 2 - (north - view.n0) * view.s];
  }

  function toWorld(x, y) {
    return [view.e0 + (x - view.width / 2) / view.s, view.n0 - (y - view.height / 2) / view.s];
  }

  // WGS84 from local East-North metres near the datum (the local radii of curvature): good to
  // millimetres within a few kilometres, which is all a cursor readout needs.
  function toLatLon(east, north) {
    const datum = state.frame && state.frame.datum;
    if (!datum) return null;
    const a = 6378137.0;
    const e2 = 6.69437999014e-3;
    const phi = (datum[0] * Math.PI) / 180;
    const w = 1 - e2 * Math.sin(phi) ** 2;
    const meridian = (a * (1 - e2)) / w ** 1.5;
    const normal = a / Math.sqrt(w);
    return [datum[0] + (north / meridian) * (180 / Math.PI), datum[1] + (east / (normal * Math.cos(phi))) * (180 / Math.PI)];
  }

  function prune(map, keep, remove) {
    for (const [key, element] of map) {
      if (!keep.has(key)) {
        (remove || ((e) => e.remove()))(element);
        map.delete(key);
      }
    }
  }

  // Frames --------------------------------------------------------------------------------------

  function applyFrame(frame) {
    if (frame.reset) {
      state.tracks.clear();
      state.metrics = [];
      state.plans = [];
    }
    for (const [name, points] of Object.entries(frame.tracks)) {
      let track = state.tracks.get(name);
      if (!track) state.tracks.set(name, (track = []));
      for (const point of points) track.push(point);
      if (track.length > TRACK_POINTS) track.splice(0, track.length - TRACK_POINTS);
    }
    for (const row of frame.metrics) state.metrics.push(row);
    const since = frame.time - HISTORY_S;
    while (state.metrics.length && state.metrics[0][0] < since) state.metrics.shift();
    for (const plan of frame.plans) state.plans.push(plan);
    // a shift's plans, kept as the console keeps them: rows beyond would grow without end
    if (state.plans.length > PLAN_ROWS) state.plans.splice(0, state.plans.length - PLAN_ROWS);
    state.frame = frame;
    if (view.follow) fit();
    renderWorld(frame, frame.reset ? null : frame.tracks);
    renderSymbols();
    renderTables(frame);
    renderHeader();
    renderPlot();
    probe.frames += 1;
    probe.version = frame.version;
  }

  // The map: world layers (metres) --------------------------------------------------------------

  function worldTransform() {
    const [tx, ty] = toScreen(0, 0);
    $("world").setAttribute("transform", `matrix(${view.s},0,0,${-view.s},${tx},${ty})`);
  }

  function renderWorld(frame, changedTracks) {
    const area = $("layer-area");
    if (frame.area) {
      let polygon = area.firstChild;
      if (!polygon) polygon = svg("polygon", { class: "area" }, area);
      const points = frame.area.map((p) => p.join(",")).join(" ");
      if (polygon.getAttribute("points") !== points) polygon.setAttribute("points", points);
    } else {
      area.replaceChildren();
    }
    renderTracks(changedTracks);
    renderEllipses(frame);
    renderLinks(frame);
  }

  // Tracks are drawn on a canvas under the SVG: each frame only strokes its new segments; the
  // whole canvas is drawn again after a pan, a zoom, a toggle, or every TRACK_REDRAW_MS (which
  // drops the points that have aged out). A map of 100 tracks of 600 points stays cheap.
  const TRACK_REDRAW_MS = 10000;
  const TRACK_STYLES = {
    vessel: "rgba(0, 114, 178, 0.55)",
    target: "rgba(0, 158, 115, 0.7)",
    "truth-vessel": "rgba(0, 0, 0, 0.35)",
    "truth-target": "rgba(0, 0, 0, 0.35)",
  };
  const tracksCanvas = { full: true, drawnAt: 0 };

  function trackVisible(name) {
    if (!$("show-tracks").checked) return false;
    return !name.startsWith("truth") || $("show-truth").checked;
  }

  // One path per style; points less than a pixel from the last one drawn are skipped. A null
  // in a track is a break (its source restarted, the target back where it began): no line.
  function strokeTracks(context, pieces) {
    const paths = new Map();
    for (const [name, points, from] of pieces) {
      if (points.length - from < 2 || !trackVisible(name)) continue;
      const style = TRACK_STYLES[name.split("/")[0]] || TRACK_STYLES.vessel;
      if (!paths.has(style)) paths.set(style, new Path2D());
      const path = paths.get(style);
      let last = null;
      for (let i = from; i < points.length; i++) {
        if (points[i] === null) {
          last = null;
          continue;
        }
        const [x, y] = toScreen(points[i][0], points[i][1]);
        if (last === null) path.moveTo(x, y);
        else if (Math.abs(x - last[0]) + Math.abs(y - last[1]) < 1 && i < points.length - 1) continue;
        else path.lineTo(x, y);
        last = [x, y];
      }
    }
    for (const [style, path] of paths) {
      context.strokeStyle = style;
      context.stroke(path);
    }
  }

  function renderTracks(changed) {
    const canvas = $("tracks");
    const context = canvas.getContext("2d");
    const ratio = window.devicePixelRatio || 1;
    const now = performance.now();
    if (tracksCanvas.full || !changed || now - tracksCanvas.drawnAt > TRACK_REDRAW_MS) {
      if (canvas.width !== Math.round(view.width * ratio) || canvas.height !== Math.round(view.height * ratio)) {
        canvas.width = Math.round(view.width * ratio);
        canvas.height = Math.round(view.height * ratio);
      }
      context.setTransform(ratio, 0, 0, ratio, 0, 0);
      context.clearRect(0, 0, view.width, view.height);
      // One device pixel: Skia strokes it as a hairline, which rasterises a full map of tracks
      // (120,000 points) in about 12 ms, where a 1.4 px stroke with its joins takes 70-200 ms.
      context.lineWidth = 1 / ratio;
      strokeTracks(context, [...state.tracks].map(([name, points]) => [name, points, 0]));
      tracksCanvas.full = false;
      tracksCanvas.drawnAt = now;
      return;
    }
    // From the last point drawn before (the frame's points are already in the track).
    strokeTracks(
      context,
      Object.entries(changed).map(([name, added]) => {
        const points = state.tracks.get(name);
        return [name, points, Math.max(points.length - added.length - 1, 0)];
      }),
    );
  }

  function redrawTracks() {
    tracksCanvas.full = true;
    renderTracks(null);
  }

  function setAttributes(element, values) {
    for (const [key, value] of Object.entries(values)) {
      const text = String(value);
      if (element.getAttribute(key) !== text) element.setAttribute(key, text);
    }
  }

  function ellipseScale() {
    return Number($("ellipse-scale").value);
  }

  function renderEllipses(frame) {
    const layer = $("layer-ellipses");
    const scale = ellipseScale();
    const keep = new Set();
    for (const target of frame.targets) {
      if (!target.ellipse || target.east === null) continue;
      keep.add(target.id);
      let pair = drawn.ellipses.get(target.id);
      if (!pair) {
        const group = svg("g", { "data-target": target.id }, layer);
        pair = [svg("ellipse", { class: "sigma2" }, group), svg("ellipse", { class: "sigma1" }, group), group];
        drawn.ellipses.set(target.id, pair);
      }
      const [major, minor, angle] = target.ellipse;
      const key = `${target.east},${target.north},${major},${minor},${angle},${scale}`;
      if (pair.key === key) continue;
      pair.key = key;
      for (const [element, k] of [[pair[0], 2 * scale], [pair[1], scale]]) {
        setAttributes(element, { cx: target.east, cy: target.north, rx: major * k, ry: minor * k, transform: `rotate(${angle} ${target.east} ${target.north})` });
      }
    }
    prune(drawn.ellipses, keep, (pair) => pair[2].remove());
    $("ellipse-note").textContent = scale === 1 ? "" : `ellipses drawn ×${scale}`;
    $("ellipse-note").hidden = scale === 1;
  }

  function renderLinks(frame) {
    const keep = new Set();
    const keepPaths = new Set();
    for (const vessel of frame.vessels) {
      if (!vessel.slot || vessel.east === null) continue;
      keep.add(vessel.id);
      let line = drawn.links.get(vessel.id);
      if (!line) drawn.links.set(vessel.id, (line = svg("line", { class: "link" }, $("layer-links"))));
      setAttributes(line, { x1: vessel.east, y1: vessel.north, x2: vessel.slot[0], y2: vessel.slot[1] });
      if (vessel.path.length) {
        keepPaths.add(vessel.id);
        let path = drawn.paths.get(vessel.id);
        if (!path) drawn.paths.set(vessel.id, (path = svg("polyline", { class: "path", "data-vessel": vessel.id }, $("layer-paths"))));
        setAttributes(path, { points: vessel.path.map((p) => p.join(",")).join(" ") });
      }
    }
    prune(drawn.links, keep);
    prune(drawn.paths, keepPaths);
  }

  function renderPreview() {
    const lines = $("layer-preview");
    const slots = $("layer-preview-slots");
    lines.replaceChildren();
    slots.replaceChildren();
    const plan = state.preview;
    $("preview-panel").hidden = !plan;
    if (!plan) return;
    const vessels = new Map(state.frame.vessels.map((v) => [v.id, v]));
    const paths = new Map((plan.paths || []).map((p) => [p.vessel, p.points.map((q) => [q.east, q.north])]));
    for (const slot of plan.slots) {
      const vessel = vessels.get(slot.vessel);
      if (vessel && vessel.east !== null) {
        const points = paths.get(slot.vessel) || [[vessel.east, vessel.north], [slot.east, slot.north]];
        svg("polyline", { class: "preview-line", points: points.map((p) => p.join(",")).join(" "), "marker-end": "url(#arrowhead)" }, lines);
      }
    }
    renderSymbols();
    const before = plan.objective_before;
    const gain = plan.objective !== null && before !== null ? plan.objective - before : null;
    const longest = Math.max(...plan.slots.map((s) => s.travel));
    $("preview-text").innerHTML = "";
    const text = $("preview-text");
    text.append("Proposed formation: F ", fixed(before, 3), " → ");
    const strong = document.createElement("strong");
    strong.textContent = `${fixed(plan.objective, 3)} (${gain === null ? "–" : (gain >= 0 ? "+" : "") + gain.toFixed(3)})`;
    const age = document.createElement("span");
    age.id = "preview-age";
    text.append(strong, `, ${plan.slots.length} vessels, longest run ${longest.toFixed(0)} m, `, age, ". Commit it?");
    renderPreviewAge();
  }

  // How long ago the planner answered the dry run (this page's clock): the fleet moves on while
  // the operator looks.
  function renderPreviewAge() {
    const plan = state.preview;
    const element = $("preview-age");
    if (!plan || !element) return;
    const seconds = Math.max(Math.floor((performance.now() - plan.shownAt) / 1000), 0);
    const minutes = Math.floor(seconds / 60);
    setText(element, `made ${minutes ? `${minutes} min ${seconds % 60} s` : `${seconds} s`} ago`);
  }

  // The map: symbols (pixels) -------------------------------------------------------------------

  const BOAT = "M0,-10 L6.5,8 L0,4 L-6.5,8 Z";

  function vesselShape(group, link) {
    group.replaceChildren();
    const rotating = svg("g", { class: "rot" }, group);
    if (link === "lost") {
      svg("path", { class: "boat lost", d: BOAT }, rotating);
      svg("circle", { class: "halo lost", r: 12 }, group);
      svg("path", { class: "cross lost", d: "M-8,-8 L8,8 M8,-8 L-8,8" }, group);
    } else if (link === "stale") {
      svg("path", { class: "boat stale", d: BOAT }, rotating);
      svg("rect", { class: "halo stale", x: -11, y: -11, width: 22, height: 22, transform: "rotate(45)" }, group);
    } else {
      svg("path", { class: `boat ${link === "online" ? "online" : "unknown"}`, d: BOAT }, rotating);
    }
    const label = svg("text", { class: `label ${link}`, x: 14, y: 4 }, group);
    const title = svg("title", {}, group);
    return { rotating, label, title };
  }

  function headingOf(vessel) {
    if (vessel.heading !== null) return vessel.heading;
    const track = state.tracks.get(`vessel/${vessel.id}`);
    if (track && track.length >= 2 && track.at(-2) !== null && track.at(-1) !== null) {
      const [a, b] = track.slice(-2);
      return (Math.atan2(b[0] - a[0], b[1] - a[1]) * 180) / Math.PI;
    }
    return 0;
  }

  function renderSymbols() {
    const frame = state.frame;
    if (!frame) return;
    const vesselLayer = $("layer-vessels");
    const keep = new Set();
    for (const vessel of frame.vessels) {
      if (vessel.east === null) continue;
      keep.add(vessel.id);
      let entry = drawn.vessels.get(vessel.id);
      if (!entry || entry.link !== vessel.link) {
        if (entry) entry.group.remove();
        const group = svg("g", { class: `vessel link-${vessel.link}`, "data-vessel": vessel.id, "data-link": vessel.link }, vesselLayer);
        entry = { group, link: vessel.link, ...vesselShape(group, vessel.link) };
        drawn.vessels.set(vessel.id, entry);
      }
      const [x, y] = toScreen(vessel.east, vessel.north);
      setAttributes(entry.group, { transform: `translate(${x.toFixed(1)},${y.toFixed(1)})` });
      setAttributes(entry.rotating, { transform: `rotate(${headingOf(vessel).toFixed(0)})` });
      setText(entry.label, vessel.link === "online" ? vessel.id : `${vessel.id} ${vessel.link.toUpperCase()}`);
      setText(entry.title, `${vessel.id}: ${vessel.link}, ${vessel.mode || "no mode"}, ${vessel.mission}`);
    }
    prune(drawn.vessels, keep, (entry) => entry.group.remove());

    const slotLayer = $("layer-slots");
    const keepSlots = new Set();
    for (const vessel of frame.vessels) {
      if (!vessel.slot) continue;
      keepSlots.add(vessel.id);
      let rect = drawn.slots.get(vessel.id);
      if (!rect) {
        rect = svg("rect", { class: "slot", width: 12, height: 12, "data-vessel": vessel.id }, slotLayer);
        svg("title", {}, rect).textContent = `slot of ${vessel.id}`;
        drawn.slots.set(vessel.id, rect);
      }
      const [x, y] = toScreen(vessel.slot[0], vessel.slot[1]);
      setAttributes(rect, { x: (x - 6).toFixed(1), y: (y - 6).toFixed(1) });
    }
    prune(drawn.slots, keepSlots);

    const previewLayer = $("layer-preview-slots");
    previewLayer.replaceChildren();
    if (state.preview) {
      for (const slot of state.preview.slots) {
        const [x, y] = toScreen(slot.east, slot.north);
        svg("rect", { class: "slot preview", x: (x - 7).toFixed(1), y: (y - 7).toFixed(1), width: 14, height: 14, "data-vessel": slot.vessel }, previewLayer);
      }
    }

    const targetLayer = $("layer-targets");
    const keepTargets = new Set();
    for (const target of frame.targets) {
      if (target.east === null) continue;
      keepTargets.add(target.id);
      let entry = drawn.targets.get(target.id);
      if (!entry) {
        const group = svg("g", { class: "target", "data-target": target.id }, targetLayer);
        svg("circle", { class: "estimate", r: 4 }, group);
        const label = svg("text", { class: "label target", x: 7, y: -6 }, group);
        label.textContent = target.id;
        entry = { group };
        drawn.targets.set(target.id, entry);
      }
      const [x, y] = toScreen(target.east, target.north);
      setAttributes(entry.group, { transform: `translate(${x.toFixed(1)},${y.toFixed(1)})` });
    }
    prune(drawn.targets, keepTargets, (entry) => entry.group.remove());

    const truthLayer = $("layer-truth");
    const keepTruth = new Set();
    const truths = [
      ...frame.truth_targets.map((t) => ["target", t]),
      ...frame.truth_vessels.map((v) => ["vessel", v]),
    ];
    for (const [kind, truth] of truths) {
      const key = `${kind}/${truth.id}`;
      keepTruth.add(key);
      let element = drawn.truth.get(key);
      if (!element) {
        element = kind === "target"
          ? svg("path", { class: "truth-target", d: "M-6,0 L6,0 M0,-6 L0,6" }, truthLayer)
          : svg("path", { class: "truth-vessel", d: BOAT }, truthLayer);
        drawn.truth.set(key, element);
      }
      const [x, y] = toScreen(truth.east, truth.north);
      const turn = kind === "vessel" ? ` rotate(${(truth.heading || 0).toFixed(0)})` : "";
      setAttributes(element, { transform: `translate(${x.toFixed(1)},${y.toFixed(1)})${turn}` });
    }
    prune(drawn.truth, keepTruth);
  }

  // Scale bar, pan, zoom, fit -------------------------------------------------------------------

  function renderScale() {
    const metres = 120 / view.s;
    const power = 10 ** Math.floor(Math.log10(metres));
    const nice = [5, 2, 1].map((k) => k * power).find((v) => v <= metres) || power;
    $("scale-bar").style.width = `${(nice * view.s).toFixed(0)}px`;
    $("scale-label").textContent = nice >= 1000 ? `${nice / 1000} km` : `${nice >= 1 ? nice : nice.toPrecision(1)} m`;
  }

  function redraw() {
    worldTransform();
    renderSymbols();
    renderScale();
    redrawTracks();
  }

  function bounds() {
    const frame = state.frame;
    const points = [];
    const scale = ellipseScale();
    if (frame) {
      for (const v of frame.vessels) {
        if (v.east !== null) points.push([v.east, v.north]);
        if (v.slot) points.push(v.slot);
        for (const p of v.path) points.push(p);
      }
      for (const t of frame.targets) {
        if (t.east === null) continue;
        const r = t.ellipse ? 2 * scale * t.ellipse[0] : 0;
        points.push([t.east - r, t.north - r], [t.east + r, t.north + r]);
      }
      for (const p of frame.area || []) points.push(p);
      if ($("show-truth").checked) for (const t of [...frame.truth_targets, ...frame.truth_vessels]) points.push([t.east, t.north]);
    }
    if (state.preview) for (const s of state.preview.slots) points.push([s.east, s.north]);
    if (!points.length) return null;
    const es = points.map((p) => p[0]);
    const ns = points.map((p) => p[1]);
    return [Math.min(...es), Math.max(...es), Math.min(...ns), Math.max(...ns)];
  }

  // The part of the map no overlay covers (screen pixels: left, top, right, bottom): below the
  // map tools, left of the legend. In a narrow map the legend would hide the vessels to the east.
  function clearArea() {
    const map = $("map").getBoundingClientRect();
    const top = $("map-tools").getBoundingClientRect().bottom - map.top;
    const legend = $("legend").getBoundingClientRect();
    const right = legend.width ? legend.left - map.left : view.width;
    return [0, Math.min(Math.max(top, 0), view.height / 3), Math.max(right, (2 * view.width) / 3), view.height];
  }

  // Fit everything in the clear part of the view; when following, only once something has left
  // it (a map that rescales on every frame is hard to read).
  function fit(always) {
    const known = bounds();
    const [e1, e2, n1, n2] = known || [-150, 150, -150, 150];
    const [left, top, right, bottom] = clearArea();
    if (!always && view.fitted) {
      const [x1, y1] = toScreen(e1, n2);
      const [x2, y2] = toScreen(e2, n1);
      const margin = 10;
      if (x1 >= left + margin && y1 >= top + margin && x2 <= right - margin && y2 <= bottom - margin) return;
    }
    view.s = Math.min((right - left) / Math.max(e2 - e1, 10) / 1.2, (bottom - top) / Math.max(n2 - n1, 10) / 1.2);
    // the box's centre at the clear area's centre
    view.e0 = (e1 + e2) / 2 - ((left + right) / 2 - view.width / 2) / view.s;
    view.n0 = (n1 + n2) / 2 + ((top + bottom) / 2 - view.height / 2) / view.s;
    view.fitted = known !== null && view.width > 1;
    redraw();
  }

  function fitAll() {
    view.follow = true;
    fit(true);
  }

  function resize() {
    const box = $("map").getBoundingClientRect();
    view.width = Math.max(box.width, 1);
    view.height = Math.max(box.height, 1);
    redraw();
  }

  function setUpMap() {
    const map = $("map");
    let drag = null;
    map.addEventListener("pointerdown", (event) => {
      drag = { x: event.clientX, y: event.clientY, e0: view.e0, n0: view.n0 };
      map.setPointerCapture(event.pointerId);
      map.classList.add("dragging");
    });
    map.addEventListener("pointermove", (event) => {
      const box = map.getBoundingClientRect();
      const [east, north] = toWorld(event.clientX - box.left, event.clientY - box.top);
      const geo = toLatLon(east, north);
      const where = `E ${east.toFixed(1)} m, N ${north.toFixed(1)} m`;
      $("cursor").textContent = geo
        ? `${Math.abs(geo[0]).toFixed(6)}° ${geo[0] >= 0 ? "N" : "S"}, ${Math.abs(geo[1]).toFixed(6)}° ${geo[1] >= 0 ? "E" : "W"}  (${where})`
        : where;
      if (!drag) return;
      view.follow = false;
      view.e0 = drag.e0 - (event.clientX - drag.x) / view.s;
      view.n0 = drag.n0 + (event.clientY - drag.y) / view.s;
      redraw();
    });
    const end = () => {
      drag = null;
      map.classList.remove("dragging");
    };
    map.addEventListener("pointerup", end);
    map.addEventListener("pointercancel", end);
    map.addEventListener("wheel", (event) => {
      event.preventDefault();
      const box = map.getBoundingClientRect();
      const x = event.clientX - box.left;
      const y = event.clientY - box.top;
      const [east, north] = toWorld(x, y);
      view.follow = false;
      view.s = Math.min(Math.max(view.s * Math.exp(-event.deltaY * 0.0015), 1e-4), 1e4);
      // Keep the point under the cursor where it is.
      view.e0 = east - (x - view.width / 2) / view.s;
      view.n0 = north + (y - view.height / 2) / view.s;
      redraw();
    }, { passive: false });
    $("fit-all").addEventListener("click", fitAll);
    $("show-truth").addEventListener("change", (event) => {
      document.body.classList.toggle("truth", event.target.checked);
      redrawTracks();
    });
    $("show-tracks").addEventListener("change", redrawTracks);
    $("ellipse-scale").addEventListener("change", () => state.frame && renderEllipses(state.frame));
    new ResizeObserver(resize).observe(map);
  }

  // Side panel ----------------------------------------------------------------------------------

  function keyedRow(table, map, id, cells) {
    let row = map.get(id);
    if (!row) {
      row = document.createElement("tr");
      row.dataset.id = id;
      for (const cls of cells) {
        const cell = document.createElement("td");
        if (cls) cell.className = cls;
        row.appendChild(cell);
      }
      table.tBodies[0].appendChild(row);
      map.set(id, row);
    }
    return row;
  }

  function renderTables(frame) {
    const vessels = $("vessels");
    const keep = new Set();
    for (const vessel of frame.vessels) {
      keep.add(vessel.id);
      const row = keyedRow(vessels, drawn.rows.vessels, vessel.id, ["", "", "", "num", "", "error"]);
      const error = vessel.last_error || "";
      row.className = `link-${vessel.link}${error ? " has-error" : ""}${error && state.expanded.has(vessel.id) ? " expanded" : ""}`;
      const values = [vessel.id, vessel.link === "online" ? "online" : vessel.link.toUpperCase(), vessel.mode || "–", fixed(vessel.distance, 1), vessel.mission, error];
      values.forEach((value, index) => setText(row.cells[index], value));
      for (const cell of [row.cells[4], row.cells[5]]) if (cell.title !== cell.textContent) cell.title = cell.textContent;
    }
    prune(drawn.rows.vessels, keep);

    const targets = $("targets");
    const keepTargets = new Set();
    for (const target of frame.targets) {
      keepTargets.add(target.id);
      const row = keyedRow(targets, drawn.rows.targets, target.id, ["", "num", "num", "num", "num"]);
      const values = [target.id, fixed(target.age_s, 1), target.ellipse ? target.ellipse[0].toFixed(3) : "–", fixed(target.crlb_now, 3), fixed(target.crlb_plan, 3)];
      values.forEach((value, index) => setText(row.cells[index], value));
    }
    prune(drawn.rows.targets, keepTargets);

    if (frame.plans.length || frame.reset) renderPlans();
  }

  function renderPlans() {
    const body = $("plans").tBodies[0];
    body.replaceChildren();
    for (const plan of [...state.plans].reverse()) {
      const row = body.insertRow();
      row.dataset.plan = plan.plan_id;
      row.dataset.kind = plan.kind;
      // When this console heard it; a plan that came only with the planner's status (the one it
      // joined with) was made earlier, when on this clock no one here can say.
      const heard = row.insertCell();
      const at = new Date(plan.received * 1000).toLocaleTimeString([], { hour12: false });
      heard.textContent = plan.with_status ? `before ${at}` : at;
      heard.title = (plan.with_status ? `made before the console heard the planner's status at ${at}` : `heard at ${at}`)
        + `; the plan's time ${plan.time.toFixed(1)} s (the estimates' time base)`;
      const why = row.insertCell();
      why.className = "reason";
      const badge = document.createElement("span");
      badge.className = `kind kind-${plan.kind.replace(" ", "-")}`;
      badge.textContent = plan.kind;
      why.append(badge, " ", plan.reason);
      const f = row.insertCell();
      f.className = "num";
      f.textContent = `${fixed(plan.objective_before, 2)} → ${fixed(plan.objective, 2)}`;
      const n = row.insertCell();
      n.className = "num";
      n.textContent = String(plan.vessels);
    }
  }

  function statusAge() {
    const frame = state.frame;
    if (!frame || !frame.planner) return null;
    return Math.max(frame.time - frame.planner.received, 0);
  }

  function renderHeader() {
    const frame = state.frame;
    const planner = frame && frame.planner;
    const age = statusAge();
    const badge = $("planner-state");
    const fresh = planner && age < STATUS_STALE_S;
    let text = "no status";
    let cls = "badge-none";
    if (fresh) {
      text = planner.paused ? "paused" : planner.state;
      cls = planner.paused ? "badge-paused" : planner.state === "planning" ? "badge-planning" : "badge-waiting";
    } else if (planner) {
      text = `no status for ${age.toFixed(0)} s`;
    }
    setText(badge, text);
    badge.className = `badge ${cls}`;
    badge.dataset.state = fresh ? text : "none";
    setText($("link-note"), state.connected ? (planner ? `status ${age.toFixed(1)} s ago` : "waiting for the planner's status") : "not connected to the console");
    setText($("f-now"), fixed(planner && planner.objective_now, 3));
    setText($("f-plan"), fixed(planner && planner.objective_plan, 3));
    const share = planner && planner.objective_now !== null && planner.objective_plan ? planner.objective_now / planner.objective_plan : null;
    setText($("f-share"), share === null ? "" : `${(100 * share).toFixed(1)} % of planned`);
    setText($("replans"), planner ? String(planner.replans) : "–");
    setText($("uploads"), planner ? String(planner.uploads) : "–");
    const planLine = planner && planner.plan_id ? `plan ${planner.plan_id}: ${planner.plan_reason}` : "no plan yet";
    // what the policy waits for (estimates gone stale, vessels lost) is why nothing is re-placed
    const policy = planner && planner.policy && !planner.paused ? `; now ${planner.policy}` : "";
    setText($("plan-line"), planLine + policy);
    const ready = state.connected && fresh && !state.busy && !state.holding;
    $("act-replan").disabled = !ready || Boolean(state.preview) || planner.paused;
    $("act-pause").disabled = !ready;
    $("act-resume").disabled = !ready;
    // A hold only ever stops the fleet: never held back by another request or an old status.
    $("act-hold").disabled = !state.connected || state.holding;
    $("act-pause").hidden = Boolean(planner && planner.paused);
    $("act-resume").hidden = !(planner && planner.paused);
  }

  let plotDrawnAt = 0;

  function renderPlot() {
    const now = performance.now();
    if (now - plotDrawnAt < 1000 || !state.frame) return;
    plotDrawnAt = now;
    const plot = $("plot");
    plot.replaceChildren();
    // As wide as drawn (the side panel widens with the window): a stretched plot's text is too.
    const W = Math.max(Math.round(plot.getBoundingClientRect().width), 200);
    const [H, left, right, top, bottom] = [150, 36, 50, 8, 18];
    plot.setAttribute("viewBox", `0 0 ${W} ${H}`);
    // The last 30 minutes, or all there is of them (at least one minute).
    const end = state.frame.time;
    const rows = state.metrics;
    const span = Math.min(HISTORY_S, Math.max(rows.length ? end - rows[0][0] : 0, 60));
    const start = end - span;
    const x = (t) => left + ((t - start) / span) * (W - left - right);
    svg("line", { class: "axis", x1: left, x2: W - right, y1: H - bottom, y2: H - bottom }, plot);
    const step = [60, 120, 300, 600].find((s) => span / s <= 4) || 600;
    for (let ago = 0; ago <= span + 1e-6; ago += step) {
      const label = svg("text", { x: x(end - ago), y: H - 5, "text-anchor": ago ? "middle" : "end" }, plot);
      label.textContent = ago ? `-${ago / 60} min` : "now";
    }
    // Each series in pieces: a row without the value, or a wait of more than PLOT_GAP_INTERVALS
    // of the statuses' usual interval (the daemon gone, the console cut off), ends a piece; a
    // line across the gap would show a change through a time nobody measured.
    const intervals = rows.slice(1).map((r, i) => r[0] - rows[i][0]).sort((a, b) => a - b);
    const gapS = intervals.length ? PLOT_GAP_INTERVALS * intervals[Math.floor(intervals.length / 2)] : Infinity;
    const series = (index) => {
      const pieces = [];
      let piece = null;
      rows.forEach((r, i) => {
        if (r[index] === null || (i > 0 && r[0] - rows[i - 1][0] > gapS)) piece = null;
        if (r[index] === null) return;
        if (!piece) pieces.push((piece = []));
        piece.push([r[0], r[index]]);
      });
      return pieces;
    };
    const fNow = series(1);
    const fPlan = series(2);
    const crlb = series(3);
    const range = (values) => {
      if (!values.length) return null;
      let lo = Math.min(...values);
      let hi = Math.max(...values);
      if (hi - lo < 1e-9) [lo, hi] = [lo - 0.5 * Math.abs(lo || 1) * 0.1, hi + 0.5 * Math.abs(hi || 1) * 0.1];
      const pad = (hi - lo) * 0.08;
      return [lo - pad, hi + pad];
    };
    const draw = (pieces, range, cls) => {
      if (!range) return;
      const y = (v) => top + (1 - (v - range[0]) / (range[1] - range[0])) * (H - top - bottom);
      for (const piece of pieces) {
        // a piece of one sample: a dot (the same point twice, round caps)
        const points = piece.length === 1 ? [piece[0], piece[0]] : piece;
        svg("polyline", { class: cls, points: points.map((p) => `${x(p[0]).toFixed(1)},${y(p[1]).toFixed(1)}`).join(" ") }, plot);
      }
    };
    const fRange = range([...fNow, ...fPlan].flat().map((p) => p[1]));
    const cRange = range(crlb.flat().map((p) => p[1]));
    draw(fPlan, fRange, "f-plan");
    draw(fNow, fRange, "f-now");
    draw(crlb, cRange, "crlb");
    const axisLabel = (range, xPos, anchor, fill, name) => {
      if (!range) return;
      for (const [v, yPos] of [[range[1], top + 8], [range[0], H - bottom - 2]]) {
        const label = svg("text", { x: xPos, y: yPos, "text-anchor": anchor, style: `fill:${fill}` }, plot);
        label.textContent = v.toPrecision(3);
      }
      const title = svg("text", { x: xPos, y: (H - bottom + top) / 2, "text-anchor": anchor, style: `fill:${fill}` }, plot);
      title.textContent = name;
    };
    axisLabel(fRange, left - 3, "end", "#0072b2", "F");
    axisLabel(cRange, W - right + 3, "start", "#d55e00", "CRLB m");
    if (!rows.length) {
      const empty = svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, plot);
      empty.textContent = "no status yet";
    }
  }

  // Actions -------------------------------------------------------------------------------------

  function toast(message, error) {
    const element = $("toast");
    element.textContent = message;
    element.className = error ? "overlay error" : "overlay";
    element.hidden = false;
    clearTimeout(toast.timer);
    toast.timer = setTimeout(() => (element.hidden = true), error ? 10000 : 5000);
  }

  async function post(name, body) {
    const headers = { "Content-Type": "application/json" };
    if (state.token) headers.Authorization = `Bearer ${state.token}`;
    const response = await fetch(`/api/${name}`, { method: "POST", headers, body: JSON.stringify(body || {}) });
    const data = await response.json().catch(() => ({ error: response.statusText }));
    if (response.status === 401) askToken("The console refused the token.");
    if (!response.ok) throw new Error(data.error || response.statusText);
    return data;
  }

  function confirmAction(text) {
    const dialog = $("confirm");
    $("confirm-text").textContent = text;
    dialog.returnValue = "";
    dialog.showModal();
    return new Promise((resolve) => dialog.addEventListener("close", () => resolve(dialog.returnValue === "yes"), { once: true }));
  }

  // flag: the state's "busy" or "holding", true while the request waits for the daemon.
  async function act(label, run, flag = "busy") {
    state[flag] = true;
    renderHeader();
    try {
      await run();
    } catch (error) {
      toast(`${label}: ${error.message}`, true);
    } finally {
      state[flag] = false;
      renderHeader();
    }
  }

  function setUpActions() {
    $("act-replan").addEventListener("click", () => act("Re-place now", async () => {
      const plan = await post("replan", { dry_run: true });
      state.preview = { ...plan, shownAt: performance.now() };
      renderPreview();
    }));
    $("preview-commit").addEventListener("click", () => act("Commit", async () => {
      const plan = state.preview;
      if (!plan) return;
      const committed = await post("replan", { commit: plan.plan_id });
      state.preview = null;
      renderPreview();
      toast(`Plan ${committed.plan_id} sent: F ${fixed(committed.objective_before, 3)} → ${fixed(committed.objective, 3)}`);
    }));
    $("preview-cancel").addEventListener("click", () => {
      state.preview = null;
      renderPreview();
      renderHeader();
    });
    const controls = [
      ["act-pause", "pause", "Pause planning? The planner stops re-planning and uploading; every vessel keeps the mission it has."],
      ["act-resume", "resume", "Resume planning? The planner re-plans and uploads again; held vessels are sent back to their missions."],
      ["act-hold", "hold", "Hold all? Every vessel is switched to HOLD and stops where it is; planning pauses until you resume."],
    ];
    for (const [id, name, question] of controls) {
      $(id).addEventListener("click", async () => {
        if (!(await confirmAction(question))) return;
        await act(name, async () => {
          const reply = await post(name, {});
          const failed = Object.entries(reply.vessels || {}).filter(([, result]) => result !== "ok");
          toast(`${name}: planner ${reply.paused ? "paused" : "planning"}` + (failed.length ? `; not held: ${failed.map(([v, r]) => `${v} (${r})`).join(", ")}` : ""), failed.length > 0);
        }, name === "hold" ? "holding" : "busy");
      });
    }
  }

  // The stream ----------------------------------------------------------------------------------

  function askToken(message) {
    state.token = null;
    sessionStorage.removeItem(TOKEN_KEY);
    const dialog = $("token-dialog");
    $("token-text").textContent = message || "This console needs its access token.";
    if (!dialog.open) dialog.showModal();
  }

  function connect() {
    if (state.tokenRequired && !state.token) {
      askToken();
      return;
    }
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const socket = new WebSocket(`${scheme}://${location.host}/ws`);
    let refused = false;
    socket.onopen = () => socket.send(JSON.stringify({ token: state.token }));
    socket.onmessage = (event) => {
      const t0 = performance.now();
      const frame = JSON.parse(event.data);
      if (frame.type === "refused") {
        refused = true;
        return;
      }
      state.connected = true;
      applyFrame(frame);
      const t1 = performance.now();
      performance.measure("console-update", { start: t0, end: t1 });
      probe.updates.push(t1 - t0);
      // After the browser has laid out and painted what the frame changed.
      requestAnimationFrame(() => setTimeout(() => {
        const t2 = performance.now();
        performance.measure("console-update-painted", { start: t0, end: t2 });
        probe.painted.push(t2 - t0);
        if (probe.painted.length > MEASURES_KEPT) {
          probe.updates.splice(0, MEASURES_KEPT / 2);
          probe.painted.splice(0, MEASURES_KEPT / 2);
          performance.clearMeasures();
        }
      }, 0));
    };
    socket.onclose = (event) => {
      state.connected = false;
      renderHeader();
      if (refused || event.code === 4401) askToken("The console refused the token: try again.");
      else setTimeout(connect, 2000);
    };
  }

  async function start() {
    setUpMap();
    setUpActions();
    resize();
    $("token-form").addEventListener("submit", () => {
      state.token = $("token-input").value.trim();
      sessionStorage.setItem(TOKEN_KEY, state.token);
      $("token-input").value = "";
      connect();
    });
    setInterval(() => {
      renderHeader();
      renderPreviewAge();
    }, 1000);
    // A click on a vessel's row shows its whole error (the cell has one line of it).
    $("vessels").tBodies[0].addEventListener("click", (event) => {
      const row = event.target.closest("tr");
      if (!row || !row.classList.contains("has-error")) return;
      if (!state.expanded.delete(row.dataset.id)) state.expanded.add(row.dataset.id);
      row.classList.toggle("expanded", state.expanded.has(row.dataset.id));
    });
    try {
      const response = await fetch("/api/access");
      state.tokenRequired = (await response.json()).token_required;
    } catch (error) {
      toast(`The console does not answer: ${error.message}`, true);
    }
    connect();
  }

  start();
})();
