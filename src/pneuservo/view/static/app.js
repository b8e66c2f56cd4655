// pneuservo view: the live feed of a running loop and the replay of finished logs, on uPlot charts.
// The server (pneuservo/view/server.py) sends the series in SI units with the chart layout
// (pneuservo/view/signals.py); this page scales them for display and never changes the values
// it shows in the "values at the cursor" table (data-raw holds each value as the file has it).
// One file of ~570 lines on purpose: the page loads no modules and needs no build step (the rig may have no internet,
// the package ships exactly what the browser runs).
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const V = {
    mode: "live",
    info: null,
    charts: [],          // [{spec, u, el}]
    layout: [],
    live: { session: null, data: null, status: null, windowS: 30, paused: false, dirty: false, chosen: false, hello: null },
    replay: { a: null, b: null, joined: null },
    ws: null,
    syncing: false,
    cursorT: null,
  };
  window.pneuservoView = V; // for the browser tests and for a curious user's console
  // the view's token, in this page's HTML only: Stop, open, upload and the WebSocket need it (server.py, _Guard)
  const TOKEN = document.querySelector('meta[name="pneuservo-token"]').content;
  const post = (kind, body) => ({ method: "POST", headers: { "content-type": kind, "x-pneuservo-token": TOKEN }, body });

  // ------------------------------------------------------------------ small helpers
  function fmt(v) {
    if (v === null || v === undefined || !Number.isFinite(v)) return "—";
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(3);
    return String(Number(v.toPrecision(5)));
  }
  // a banner belongs to the run it is about (session id) or to nothing (null): switching runs takes another run's away
  function notice(text, level, session) {
    const n = $("notice");
    n.className = "banner " + (level || "info");
    $("notice-text").textContent = text;
    n.hidden = !text;
    V.noticeSession = session || null;
  }
  const clock = (t) => (t ? new Date(t * 1000).toLocaleTimeString([], { hour12: false }) : "?");
  function runLabel(s) { // what tells runs apart: start time, output folder, process
    const bits = [s.title, `started ${clock(s.started)}`];
    if (s.out) bits.push(s.out);
    if (s.pid !== null && s.pid !== undefined) bits.push(`pid ${s.pid}`);
    return bits.join(" — ");
  }
  async function api(path, options) {
    const r = await fetch(path, options);
    const type = r.headers.get("content-type") || "";
    const body = type.includes("json") ? await r.json() : await r.arrayBuffer();
    if (!r.ok) throw new Error(body && body.error ? body.error : (body && body.message) || `${path}: HTTP ${r.status}`);
    return body;
  }
  function bisect(t, x) { // index of the sample nearest to x in the sorted array t
    let lo = 0, hi = t.length - 1;
    if (hi < 0) return -1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (t[mid] <= x) lo = mid; else hi = mid; }
    return Math.abs(t[hi] - x) < Math.abs(x - t[lo]) ? hi : lo;
  }

  // ------------------------------------------------------------------ charts
  // live charts off screen are not redrawn (a page on the rig PC must cost it as little as it can); they catch up
  // when scrolled into view
  const visibility = new IntersectionObserver((entries) => {
    for (const e of entries) {
      const c = V.charts.find((x) => x.el === e.target);
      if (!c) continue;
      c.visible = e.isIntersecting;
      if (c.visible && c.stale) { V.live.dirty = true; redrawLive(); }
    }
  });

  function destroyCharts() {
    visibility.disconnect();
    for (const c of V.charts) c.u.destroy();
    V.charts = [];
    $("charts").innerHTML = "";
  }

  function chartWidth(el) { return Math.max(200, el.clientWidth - 10); }

  // log B's colour for each of log A's (distinct hues: an overlay is told apart by colour and by dash)
  const B_COLORS = { "#1f77b4": "#17becf", "#ff7f0e": "#8c564b", "#2ca02c": "#bcbd22", "#d62728": "#e377c2",
    "#9467bd": "#7f7f7f", "#555555": "#111111" };
  const B_DASH = (dash) => (dash && dash.length ? [2, 3] : [8, 4]);
  const CHART_H = (spec) => (spec.small ? 150 : 195);

  // the legend's swatch draws the line as the chart does: its colour and its dash pattern
  function styleMarkers(u, looks) {
    u.root.querySelectorAll(".u-legend .u-series").forEach((row, i) => {
      const m = row.querySelector(".u-marker");
      const look = looks[i];
      if (!m || !look) return;
      const [on, off] = look.dash && look.dash.length ? look.dash : [0, 0];
      m.style.border = "none";
      m.style.width = "24px";
      m.style.height = "3px";
      m.style.verticalAlign = "middle";
      m.style.background = on ? `repeating-linear-gradient(90deg, ${look.color} 0 ${on}px, transparent ${on}px ${on + off}px)` : look.color;
      m.dataset.dash = (look.dash || []).join(",");
      m.dataset.color = look.color;
    });
  }

  // the run's safety limits as reference lines where they are in sight (never stretching the axis to them): from a
  // replayed log's metadata, or a live run's HELLO when it has them
  // (the position limits are kept in sight: they frame the stroke; the pressure limits would squash the pressures)
  const LIMIT_LINES = { position: ["x", "position limit (trips)", true], pressure: ["p", "pressure limit (trips)", false] };
  function limitRefs(spec) {
    const which = LIMIT_LINES[spec.id];
    const limits = V.mode === "replay" ? (V.replay.a && V.replay.a.meta.info.limits)
      : (V.live.hello && V.live.hello.limits);
    if (!which || !limits || !limits[which[0]]) return [];
    return limits[which[0]].map((v) => [v, which[1]]);
  }

  // reference lines (the valves' 5 V, the safety limits) drawn across the plot, labelled
  function drawRefs(u, spec) {
    const ctx = u.ctx;
    for (const [value, label] of [...(spec.refs || []), ...limitRefs(spec)]) {
      const y = u.valToPos(value * spec.scale, "y", true);
      if (!Number.isFinite(y) || y < u.bbox.top || y > u.bbox.top + u.bbox.height) continue;
      ctx.save();
      ctx.strokeStyle = "#777";
      ctx.lineWidth = devicePixelRatio;
      ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
      ctx.beginPath();
      ctx.moveTo(u.bbox.left, y);
      ctx.lineTo(u.bbox.left + u.bbox.width, y);
      ctx.stroke();
      ctx.fillStyle = "#555";
      ctx.textAlign = "left"; // uPlot leaves its axes' alignment on the context
      ctx.textBaseline = "bottom";
      ctx.font = `${10 * devicePixelRatio}px system-ui, sans-serif`;
      ctx.fillText(label, u.bbox.left + 6 * devicePixelRatio, y - 3 * devicePixelRatio);
      ctx.restore();
    }
  }

  // events of a source, from its own columns: the trip (its first sample), each missed period and link anomaly
  // (where the log's running counts step up)
  function eventsOf(cols) {
    const out = { trip: null, missed: [], anomalies: [] };
    const t = cols && cols.t;
    if (!t) return out;
    const trip = cols.trip;
    if (trip) {
      for (let i = 0; i < t.length; i++) {
        const v = trip[i];
        if (v !== null && Number.isFinite(v) && v > 0) { out.trip = { t: t[i], code: v }; break; }
      }
    }
    for (const key of ["missed", "anomalies"]) {
      const a = cols[key];
      if (!a) continue;
      let prev = null;
      for (let i = 0; i < t.length; i++) {
        const v = a[i];
        if (v === null || !Number.isFinite(v)) continue;
        if (prev !== null && v > prev) out[key].push(t[i]);
        prev = v;
      }
    }
    return out;
  }
  const tripName = (code) => ((V.info && V.info.trip_names && V.info.trip_names[String(code)]) || `code ${code}`);

  // markers on every chart: the trip as a red line (dashed for log B), missed periods as orange ticks at the
  // bottom, link anomalies as purple ticks at the top (one per pixel at most)
  function drawEvents(u) {
    const sets = V.eventSets || [];
    const ctx = u.ctx, dpr = devicePixelRatio, top = u.bbox.top, bottom = u.bbox.top + u.bbox.height;
    const inside = (x) => Number.isFinite(x) && x >= u.bbox.left && x <= u.bbox.left + u.bbox.width;
    ctx.save();
    sets.forEach((ev, j) => {
      for (const [key, color, y0, y1] of [["missed", "#ef6c00", bottom - 7 * dpr, bottom],
                                          ["anomalies", "#6a1b9a", top, top + 7 * dpr]]) {
        ctx.strokeStyle = color;
        ctx.lineWidth = dpr;
        ctx.setLineDash([]);
        ctx.beginPath();
        let last = -Infinity;
        for (const t of ev[key]) {
          const x = u.valToPos(t, "x", true);
          if (!inside(x) || x - last < dpr) continue;
          last = x;
          ctx.moveTo(x, y0);
          ctx.lineTo(x, y1);
        }
        ctx.stroke();
      }
      if (ev.trip) {
        const x = u.valToPos(ev.trip.t, "x", true);
        if (inside(x)) {
          ctx.strokeStyle = "#c62828";
          ctx.lineWidth = 2 * dpr;
          ctx.setLineDash(j === 0 ? [] : [5 * dpr, 3 * dpr]);
          ctx.beginPath();
          ctx.moveTo(x, top);
          ctx.lineTo(x, bottom);
          ctx.stroke();
          ctx.fillStyle = "#c62828";
          ctx.textAlign = "right";
          ctx.textBaseline = "top";
          ctx.font = `${10 * dpr}px system-ui, sans-serif`;
          ctx.fillText(`${sets.length > 1 ? (j === 0 ? "A " : "B ") : ""}trip: ${tripName(ev.trip.code)}`, x - 3 * dpr, top + (2 + 12 * j) * dpr);
        }
      }
    });
    ctx.restore();
  }

  // sets: [{label}] one per overlaid log ("" label for a single source)
  function buildCharts(layout, sets) {
    destroyCharts();
    V.layout = layout;
    if (!layout.length) {
      $("charts").innerHTML = '<p class="placeholder">Nothing to chart in this source.</p>';
      return;
    }
    for (const spec of layout) {
      const el = document.createElement("div");
      el.className = "chart" + (spec.small ? " small" : "");
      el.dataset.chart = spec.id;
      const h = document.createElement("h3");
      h.textContent = `${spec.title} [${spec.unit}]`;
      el.appendChild(h);
      $("charts").appendChild(el);
      const series = [{ label: "t [s]", value: (u, v) => fmt(v) }];
      const looks = [null];
      sets.forEach((set, j) => {
        for (const s of spec.series) {
          const color = j === 0 ? s.color : (B_COLORS[s.color] || s.color);
          const dash = j === 0 ? (s.dash && s.dash.length ? s.dash : null) : B_DASH(s.dash);
          series.push({
            label: (set.label ? set.label + ": " : "") + s.label,
            stroke: color, width: j === 0 ? 1.5 : 1.3, dash: dash || undefined,
            spanGaps: true, value: (u, v) => fmt(v),
          });
          looks.push({ color, dash });
        }
      });
      const kept = LIMIT_LINES[spec.id] && LIMIT_LINES[spec.id][2] ? limitRefs(spec) : [];
      const refs = [...(spec.refs || []), ...kept].map((r) => r[0] * spec.scale);
      const y = spec.log ? { distr: 3 } : {};
      if (refs.length) { // the reference lines always in sight
        y.range = (u, min, max) => {
          const lo = Math.min(min === null ? refs[0] : min, ...refs), hi = Math.max(max === null ? refs[0] : max, ...refs);
          return uPlot.rangeNum(lo, hi, 0.1, true);
        };
      }
      const opts = {
        width: chartWidth(el), height: CHART_H(spec),
        scales: { x: { time: false }, y },
        series,
        axes: [{ size: 34, label: "t [s]", labelSize: 16, labelGap: 0 },
               { size: 58, label: spec.unit + (spec.log ? " (log)" : ""), labelSize: 16, labelGap: 0 }],
        legend: { live: true },
        cursor: { y: false, sync: { key: "pneuservo", setSeries: false }, drag: { x: true, y: false } },
        hooks: {
          setScale: [(u, key) => { if (key === "x") syncScale(u); }],
          setCursor: [(u) => onCursor(u)],
          draw: [(u) => { drawRefs(u, spec); drawEvents(u); }],
        },
      };
      const u = new uPlot(opts, emptyData(series.length), el);
      styleMarkers(u, looks);
      const chart = { spec, u, el, sets: sets.length, visible: true, stale: false };
      V.charts.push(chart);
      visibility.observe(el);
    }
    resizeCharts(); // every chart in its place now: each canvas as wide as its box
  }

  function emptyData(n) { return Array.from({ length: n }, () => []); }

  function syncScale(src) {
    if (V.syncing) return;
    V.syncing = true;
    const { min, max } = src.scales.x;
    for (const c of V.charts) if (c.u !== src) c.u.setScale("x", { min, max });
    V.syncing = false;
  }

  function resizeCharts() {
    for (const c of V.charts) c.u.setSize({ width: chartWidth(c.el), height: CHART_H(c.spec) });
  }
  window.addEventListener("resize", resizeCharts);

  const scaled = (arr, k) => Array.from(arr, (v) => (v === null || !Number.isFinite(v) ? null : v * k));
  // what a chart plots of a series: scaled to its unit; on a log axis, a value of zero or less is not drawn
  const plotted = (spec, arr) => (spec.log ? Array.from(arr, (v) => (v === null || !Number.isFinite(v) || v <= 0 ? null : v * spec.scale))
    : scaled(arr, spec.scale));

  // ------------------------------------------------------------------ values at the cursor
  function onCursor(u) {
    if (V.syncing) return;
    const idx = u.cursor.idx;
    if (idx === null || idx === undefined) return;
    const t = u.data[0][idx];
    if (t === undefined || t === null) return;
    if (V.mode === "replay") { // the slider follows the cursor (and a zoom): one time for both
      $("scrub").value = String(t);
      $("scrub-time").textContent = `${Number(t).toFixed(3)} s`;
    }
    showValuesAt(t);
  }

  function valueRows() { // [{key, label, unit, scale}] of the current layout
    const rows = [{ key: "t", label: "t", unit: "s", scale: 1 }];
    for (const spec of V.layout) for (const s of spec.series) rows.push({ key: s.key, label: s.label, unit: spec.unit, scale: spec.scale });
    return rows;
  }

  const layoutKey = (rows, b) => rows.map((r) => r.key).join(",") + (b ? "|2" : "|1");

  function valueCell(tr, src, key, scale, t) {
    const td = document.createElement("td");
    td.className = "num";
    setValue(td, src, key, scale, t);
    tr.appendChild(td);
  }

  // a source's sample at t; none before its first sample or after its last (a shorter log B ends where it ends)
  function sampleAt(src, t) {
    const ts = src.cols.t;
    if (!ts || !ts.length) return -1;
    const step = src.step || 0;
    if (t < ts[0] - step || t > ts[ts.length - 1] + step) return -1;
    return bisect(ts, t);
  }

  function setValue(td, src, key, scale, t) {
    if (src && src.cols[key] && V.mode === "replay" && sampleAt(src, t) < 0) {
      td.textContent = "—";
      td.dataset.raw = "";
      td.dataset.index = "-1";
    } else if (src && src.cols[key]) {
      const i = bisect(src.cols.t, t);
      const raw = i >= 0 ? src.cols[key][i] : NaN;
      td.dataset.raw = raw === null ? "NaN" : String(raw);
      td.dataset.index = String(i);
      td.textContent = raw === null || !Number.isFinite(raw) ? "—" : fmt(raw * scale);
    } else {
      td.textContent = "";
      delete td.dataset.raw;
    }
  }

  function showValuesAt(t) {
    V.cursorT = t;
    const body = document.querySelector("#values tbody");
    const a = V.mode === "replay" ? V.replay.a : liveSource();
    const b = V.mode === "replay" ? V.replay.b : null;
    $("values-b").hidden = !b;
    const rows = valueRows();
    if (body.rows.length === rows.length && body.dataset.layout === layoutKey(rows, b)) { // same rows: numbers only
      rows.forEach((r, j) => {
        const cells = body.rows[j].cells;
        setValue(cells[2], a, r.key, r.key === "t" ? 1 : r.scale, t);
        if (b) setValue(cells[3], b, r.key, r.key === "t" ? 1 : r.scale, t);
      });
      return;
    }
    body.innerHTML = "";
    body.dataset.layout = layoutKey(rows, b);
    for (const r of rows) {
      const tr = document.createElement("tr");
      tr.dataset.key = r.key;
      const name = document.createElement("td"); name.textContent = r.label; tr.appendChild(name);
      const unit = document.createElement("td"); unit.textContent = r.key === "t" ? "s" : r.unit; tr.appendChild(unit);
      valueCell(tr, a, r.key, r.key === "t" ? 1 : r.scale, t);
      if (b) valueCell(tr, b, r.key, r.key === "t" ? 1 : r.scale, t);
      body.appendChild(tr);
    }
  }

  // ------------------------------------------------------------------ live
  function liveSource() { return V.live.data ? { cols: V.live.data } : null; }

  function connect() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/ws?token=${encodeURIComponent(TOKEN)}`);
    V.ws = ws;
    ws.onopen = () => {
      $("connection").textContent = "connected";
      $("connection").className = "connection";
      if (V.live.session) subscribe(V.live.session);
    };
    ws.onclose = () => {
      $("connection").textContent = "connection to the view lost: retrying…";
      $("connection").className = "connection bad";
      setTimeout(connect, 2000);
    };
    ws.onerror = () => {}; // onclose follows and says it
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { return; }
      handle(msg);
    };
  }

  function handle(msg) {
    if (msg.type === "sessions") return onSessions(msg);
    if (msg.session !== V.live.session) return;
    if (msg.type === "history") return onHistory(msg);
    if (msg.type === "rows") return onRows(msg);
    if (msg.type === "status") return showStatus(msg.status);
  }

  function onSessions(msg) {
    const sel = $("session");
    const current = V.live.session;
    sel.innerHTML = "";
    if (!msg.sessions.length) sel.innerHTML = '<option value="">(waiting for a run)</option>';
    for (const s of msg.sessions) {
      const o = document.createElement("option");
      o.value = s.id;
      o.textContent = `${runLabel(s)} — ${s.state}`;
      sel.appendChild(o);
    }
    const cur = msg.sessions.find((s) => s.id === current);
    // the page never leaves the run it shows on its own: a new run is listed, the operator chooses it. Only with no run
    // shown yet does it pick one: the newest live run (a HIL run's plant server after the runs), else the newest
    // (a run that had already ended when the page picked it, and that the operator did not choose, gives way to the
    // next live one: nobody was watching it)
    let next = current;
    if (!cur) {
      const live = msg.sessions.filter((s) => s.state === "live")
        .sort((a, b) => (a.source === "hil serve") - (b.source === "hil serve"));
      const pick = live[0] || msg.sessions[0];
      next = pick ? pick.id : null;
      V.live.auto = !!pick && (pick.state !== "live" || pick.source === "hil serve"); // a plant server gives way to its run
    } else if (msg.new && msg.new !== current) {
      const fresh = msg.sessions.find((s) => s.id === msg.new);
      if (fresh && fresh.source !== "hil serve") {
        if (V.live.auto && !V.live.chosen && fresh.state === "live") { next = fresh.id; V.live.auto = false; }
        else notice(`new run: ${runLabel(fresh)} (choose it under Run to watch it)`, "info", current);
      }
    }
    if (next) sel.value = next;
    if (next && next !== current) subscribe(next);
  }

  function subscribe(id) {
    if (V.noticeSession && V.noticeSession !== id) $("notice").hidden = true; // that banner was about another run
    if (id !== V.live.session) { V.live.status = null; lamp(null); }
    V.live.session = id;
    V.live.data = null;
    if (V.ws && V.ws.readyState === WebSocket.OPEN) V.ws.send(JSON.stringify({ type: "subscribe", session: id, seconds: V.live.windowS }));
  }

  function onHistory(msg) {
    V.live.hello = msg.hello;
    V.live.data = msg.data || {};
    if (V.mode === "live") {
      $("placeholder") && $("placeholder").remove();
      buildCharts(msg.charts || [], [{ label: "" }]);
      V.live.dirty = true;
      redrawLive();
    }
    const dl = $("download-live");
    dl.hidden = false;
    dl.href = `/api/download/${msg.session}`;
    showStatus(msg.status);
  }

  function onRows(msg) {
    const d = V.live.data;
    if (!d) return;
    for (const k in msg.data) {
      if (!d[k]) d[k] = [];
      const src = msg.data[k];
      for (let i = 0; i < src.length; i++) d[k].push(src[i]);
    }
    trimLive();
    V.live.dirty = true;
    showStatus(msg.status);
    scheduleRedraw();
  }

  // drawn when rows arrive (the view sends them twice a second), in the browser's next frame: a hidden tab draws nothing
  let frameAsked = false;
  function scheduleRedraw() {
    if (frameAsked) return;
    frameAsked = true;
    requestAnimationFrame(() => { frameAsked = false; redrawLive(); });
  }

  function trimLive() {
    const d = V.live.data;
    const t = d.t || [];
    if (!t.length) return;
    const from = t[t.length - 1] - V.live.windowS;
    let cut = 0;
    while (cut < t.length && t[cut] < from) cut++;
    if (cut > 0) for (const k in d) d[k].splice(0, cut);
  }

  function redrawLive() {
    if (V.mode !== "live" || !V.live.data || !V.live.dirty || V.live.paused) return;
    V.live.dirty = false;
    const d = V.live.data;
    V.eventSets = [eventsOf(d)];
    for (const c of V.charts) {
      if (!c.visible) { c.stale = true; continue; }
      c.stale = false;
      const cols = [(d.t || []).slice()]; // a copy: uPlot keeps the arrays it is given, d.t keeps growing
      for (const s of c.spec.series) cols.push(plotted(c.spec, d[s.key] || []));
      c.u.setData(cols);
    }
    const t = d.t || [];
    if (t.length) showValuesAt(t[t.length - 1]);
    if (V.live.pendingStatus) { renderStatus(V.live.pendingStatus); V.live.pendingStatus = null; }
  }

  function statusRow(body, label, value, cls) {
    const tr = document.createElement("tr");
    const th = document.createElement("th"); th.textContent = label; tr.appendChild(th);
    const td = document.createElement("td");
    if (value instanceof Node) td.appendChild(value); else td.textContent = value === null || value === undefined ? "—" : String(value);
    if (cls) td.className = cls;
    td.dataset.field = label;
    tr.appendChild(td);
    body.appendChild(tr);
  }

  // the state lamp: what the operator can rely on about the valves, large, with how old the last data is
  function lamp(s) {
    const el = $("lamp");
    if (!s) {
      el.className = "lamp lamp-none"; el.textContent = "NO RUN";
      $("lamp-run").textContent = ""; $("lamp-age").textContent = ""; V.live.age = null;
      return;
    }
    el.className = "lamp lamp-" + s.lamp;
    el.textContent = s.lamp_text;
    el.dataset.lamp = s.lamp;
    $("lamp-run").textContent = runLabel(s);
    V.live.age = { age: s.age || 0, at: performance.now(), lamp: s.lamp };
    showAge();
  }
  function showAge() {
    const a = V.live.age;
    if (!a) return;
    const age = a.age + (performance.now() - a.at) / 1000;
    const el = $("lamp-age");
    el.textContent = `last data ${age < 10 ? age.toFixed(1) : age.toFixed(0)} s ago`;
    el.classList.toggle("stale", a.lamp === "running" && age > 1.5);
  }
  setInterval(showAge, 500);

  function showStatus(s) {
    if (!s || V.mode !== "live") return;
    if (s.session !== V.live.session) return;
    const before = V.live.status;
    V.live.status = s;
    lamp(s);
    // drawn with the charts (twice a second) unless something the operator must see at once changed
    const urgent = (x) => JSON.stringify([x.state, x.safe, x.can_stop, x.message, x.notice, x.stop, x.trip, x.session]);
    if (before && urgent(before) === urgent(s) && !V.live.paused) { V.live.pendingStatus = s; return; }
    renderStatus(s);
  }

  function renderStatus(s) {
    const body = document.querySelector("#status tbody");
    body.innerHTML = "";
    const state = { live: "running (live feed)", ended: "ended", lost: "feed lost", gone: "run gone" }[s.state] || s.state;
    statusRow(body, "feed", state, "state-" + (s.state === "gone" ? "lost" : s.state));
    statusRow(body, "run", s.title);
    statusRow(body, "started", clock(s.started));
    if (s.out) statusRow(body, "output folder", s.out);
    statusRow(body, "process", s.pid === null || s.pid === undefined ? "—" : `${s.pid}${s.host ? " on " + s.host : ""}`);
    statusRow(body, "source", [s.source, s.backend].filter(Boolean).join(", "));
    statusRow(body, "mode", [s.mode, s.controller].filter(Boolean).join(", "));
    statusRow(body, "time", s.t === null ? "—" : `${s.t.toFixed(2)} / ${s.duration ? s.duration.toFixed(2) : "?"} s`);
    statusRow(body, "missed periods", s.missed);
    statusRow(body, "link anomalies", s.anomalies);
    statusRow(body, "plant flags", s.io_flags && s.io_flags.length ? s.io_flags.join(", ") : "none");
    statusRow(body, "controller fault", s.controller_fault ? "yes" : "no");
    const safe = document.createElement("span");
    safe.className = s.safe ? "safe-yes" : "safe-no";
    safe.textContent = s.safe ? "SAFE STATE: both valves at 5 V" : (s.lamp === "gone" || s.lamp === "lost" ? "unknown" : (s.state === "ended" ? "off" : "not tripped"));
    if (!s.safe && (s.lamp === "gone" || s.lamp === "lost")) safe.className = "state-lost";
    statusRow(body, "safe state", safe);
    statusRow(body, "trip", s.trip || "none");
    statusRow(body, "lateness (last row)", s.late_us === null ? "—" : `${s.late_us} µs`);
    if (s.stop) statusRow(body, "stop", `requested via ${s.stop.via} (${s.stop.by})`);
    if (s.message) statusRow(body, "outcome", s.message + (s.exit_code !== null && s.exit_code !== undefined ? ` (exit code ${s.exit_code})` : ""));
    if (s.notice) statusRow(body, "notice", s.notice, s.state === "lost" ? "state-lost" : "");
    $("stop").disabled = !s.can_stop;
    if (s.state === "lost" || s.state === "gone") notice(s.notice, "error", s.session);
    else if (s.state === "ended" && s.stop && s.message) notice(`${s.title} stopped: ${s.message}`, "warning", s.session);
  }

  $("session").addEventListener("change", (e) => { V.live.chosen = true; V.live.auto = false; subscribe(e.target.value); });
  $("window").addEventListener("change", (e) => {
    V.live.windowS = Number(e.target.value);
    if (V.live.session) subscribe(V.live.session);
  });
  $("pause").addEventListener("change", (e) => { V.live.paused = e.target.checked; V.live.dirty = true; redrawLive(); });
  $("stop").addEventListener("click", async () => {
    const id = V.live.session;
    if (!id) return;
    $("stop").disabled = true;
    notice("Stop: asking the run for the safe state…", "warning", id);
    try {
      const r = await api("/api/stop", post("application/json", JSON.stringify({ session: id })));
      notice(r.message, "warning", id);
    } catch (e) {
      notice(`Stop failed: ${e.message}`, "error", id);
      $("stop").disabled = false;
    }
  });

  // ------------------------------------------------------------------ replay
  async function listLogs() {
    try {
      const r = await api("/api/logs");
      for (const [id, none] of [["log-a", false], ["log-b", true]]) {
        const sel = $(id);
        const keep = sel.value;
        sel.innerHTML = none ? '<option value="">(none)</option>' : '<option value="">(choose a log)</option>';
        for (const f of r.logs) {
          const o = document.createElement("option");
          o.value = f.path;
          o.textContent = f.path;
          sel.appendChild(o);
        }
        if (keep) sel.value = keep;
      }
    } catch (e) {
      notice(`listing the logs folder failed: ${e.message}`, "error");
    }
  }

  async function fetchLog(selectId, uploadId) {
    const file = $(uploadId).files[0];
    let meta;
    if (file) {
      meta = await api(`/api/upload?name=${encodeURIComponent(file.name)}`, post("application/octet-stream", file));
    } else if ($(selectId).value) {
      meta = await api("/api/open", post("application/json", JSON.stringify({ path: $(selectId).value })));
    } else {
      return null;
    }
    return loadData(meta);
  }

  async function loadData(meta) {
    const buf = await api(`/api/data/${meta.id}`);
    const all = new Float64Array(buf);
    const cols = {};
    meta.keys.forEach((k, j) => { cols[k] = all.subarray(j * meta.n, (j + 1) * meta.n); });
    // half a sample's period either side of the log counts as in it (the slider's step is A's period)
    const period = (meta.info && meta.info.period ? meta.info.period : 1e-3) * (meta.stride || 1);
    return { meta, cols, step: 0.5 * period };
  }

  function mergeLayouts(a, b) {
    const out = a.meta.charts.map((c) => ({ ...c, series: c.series.slice() }));
    if (!b) return out;
    for (const c of b.meta.charts) {
      const mine = out.find((x) => x.id === c.id);
      if (!mine) out.push({ ...c, series: c.series.slice() });
      else for (const s of c.series) if (!mine.series.some((x) => x.key === s.key)) mine.series.push(s);
    }
    return out;
  }

  function showReplay(a, b) {
    V.replay.a = a;
    V.replay.b = b;
    const layout = mergeLayouts(a, b);
    const sets = b ? [{ label: "A" }, { label: "B" }] : [{ label: "" }];
    $("placeholder") && $("placeholder").remove();
    buildCharts(layout, sets);
    V.eventSets = b ? [eventsOf(a.cols), eventsOf(b.cols)] : [eventsOf(a.cols)];
    for (const c of V.charts) {
      const table = (src) => [src.cols.t, ...c.spec.series.map((s) => (src.cols[s.key] ? plotted(c.spec, src.cols[s.key]) : new Array(src.cols.t.length).fill(null)))];
      const data = b ? uPlot.join([table(a), table(b)]) : table(a);
      c.u.setData(data);
    }
    const t0 = Math.min(a.cols.t[0], b ? b.cols.t[0] : Infinity);
    const t1 = Math.max(a.cols.t[a.cols.t.length - 1], b ? b.cols.t[b.cols.t.length - 1] : -Infinity);
    const scrub = $("scrub");
    scrub.min = String(t0);
    scrub.max = String(t1);
    scrub.step = String(a.meta.info.period ? a.meta.info.period * a.meta.stride : "any");
    scrub.value = String(t0);
    scrub.disabled = false;
    V.replay.range = [t0, t1];
    $("reset-zoom").disabled = false;
    scrubTo(t0);
    const links = $("downloads");
    links.innerHTML = "";
    for (const [label, src] of [["A", a], ["B", b]]) {
      if (!src || src.meta.path.startsWith("/proc/")) continue;
      const l = document.createElement("a");
      l.className = "link";
      l.href = `/api/file/${src.meta.id}`;
      l.textContent = `download ${label}`;
      links.appendChild(l);
      links.appendChild(document.createTextNode(" "));
    }
    replayStatus();
  }

  function replayStatus() {
    const body = document.querySelector("#status tbody");
    body.innerHTML = "";
    for (const [label, src] of [["A", V.replay.a], ["B", V.replay.b]]) {
      if (!src) continue;
      const i = src.meta.info;
      statusRow(body, `log ${label}`, src.meta.name);
      statusRow(body, `${label}: run`, i.title);
      statusRow(body, `${label}: source`, [i.source, i.backend].filter(Boolean).join(", "));
      statusRow(body, `${label}: mode`, i.mode);
      statusRow(body, `${label}: samples`, src.meta.stride > 1 ? `${i.samples} (shown: every ${src.meta.stride}th)` : i.samples);
      if (i.message) statusRow(body, `${label}: outcome`, i.message);
    }
  }

  function scrubTo(t) {
    $("scrub-time").textContent = `${Number(t).toFixed(3)} s`;
    const first = V.charts[0] && V.charts[0].u;
    if (first && first.scales.x.min !== null) { // zoomed in: the window follows the slider, cursor and slider agree
      const { min, max } = first.scales.x;
      if (t < min || t > max) first.setScale("x", { min: t - (max - min) / 2, max: t + (max - min) / 2 });
    }
    for (const c of V.charts) {
      const left = c.u.valToPos(t, "x");
      if (Number.isFinite(left)) {
        V.syncing = true;
        c.u.setCursor({ left, top: 10 });
        V.syncing = false;
      }
    }
    showValuesAt(Number(t));
  }

  $("scrub").addEventListener("input", (e) => scrubTo(Number(e.target.value)));
  function resetZoom() {
    const r = V.replay.range;
    if (!r || !V.charts.length) return;
    V.charts[0].u.setScale("x", { min: r[0], max: r[1] }); // the others follow (syncScale)
    scrubTo(Number($("scrub").value));
  }
  $("reset-zoom").addEventListener("click", resetZoom);
  $("refresh").addEventListener("click", listLogs);
  $("open").addEventListener("click", async () => {
    notice("", "info");
    try {
      const a = await fetchLog("log-a", "upload-a");
      if (!a) { notice("choose log A (from the list or a file of this computer)", "warning"); return; }
      const b = await fetchLog("log-b", "upload-b");
      showReplay(a, b);
    } catch (e) {
      notice(e.message, "error");
    }
  });

  // ------------------------------------------------------------------ tabs, start
  function setMode(mode) {
    V.mode = mode;
    $("tab-live").classList.toggle("active", mode === "live");
    $("tab-replay").classList.toggle("active", mode === "replay");
    $("live-controls").hidden = mode !== "live";
    $("replay-controls").hidden = mode !== "replay";
    $("lamp-box").hidden = mode !== "live";
    destroyCharts();
    document.querySelector("#status tbody").innerHTML = "";
    document.querySelector("#values tbody").innerHTML = "";
    if (mode === "live") {
      if (V.live.session) subscribe(V.live.session);
      else $("charts").innerHTML = '<p id="placeholder" class="placeholder">No run yet: start <code>pneuservo run … --io …</code> and it appears here.</p>';
    } else {
      listLogs();
      if (V.replay.a) showReplay(V.replay.a, V.replay.b);
    }
  }
  $("tab-live").addEventListener("click", () => setMode("live"));
  $("tab-replay").addEventListener("click", () => setMode("replay"));
  $("notice-close").addEventListener("click", () => { $("notice").hidden = true; });

  async function start() {
    try {
      V.info = await api("/api/info");
    } catch (e) {
      notice(`the view does not answer: ${e.message}`, "error");
      return;
    }
    if (V.info.warning) { $("warning").textContent = "⚠ " + V.info.warning; $("warning").hidden = false; }
    if (V.info.feed_error) { $("feed-error").textContent = V.info.feed_error; $("feed-error").hidden = false; }
    connect();
    if (V.info.preload && V.info.preload.length) {
      setMode("replay");
      try {
        const [a, b] = await Promise.all(V.info.preload.map(loadData));
        showReplay(a, b || null);
      } catch (e) {
        notice(e.message, "error");
      }
    }
  }
  start();
})();
