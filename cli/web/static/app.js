// drive dashboard: live plots on canvases and the drive's controls, over one WebSocket.
// Plain JavaScript, no library: every byte of the page comes from the drive's own server.
"use strict";

const MAX_WINDOW_S = 60;
const COLORS = ["#1a73e8", "#d93025", "#188038", "#f29900", "#9334e6", "#12b5cb", "#e52592"];

const series = new Map();   // key -> {t: [], v: []}
let tLatest = 0;
let updates = 0;
let paused = false;
let frozenT = 0;
let windowS = 5;
let dirty = true;
let ws = null;
let nextId = 1;
let hello = null;
const custom = [];          // keys of the DBC signals added, in order
let units = {};             // "Message.signal" -> the DBC's unit ("" for none)
const scales = new Map();   // canvas id -> value axis {lo, hi, manual, smallSince}

const TICKS_Y = 5;          // about this many value ticks
const SHRINK_FILL = 0.3;    // the axis shrinks when the data fill less than this of it ...
const SHRINK_AFTER_MS = 3000; // ... for this long (hysteresis: no jumps with every frame)

function store(key, points) {
  let s = series.get(key);
  if (!s) { s = {t: [], v: []}; series.set(key, s); }
  for (const [t, v] of points) {
    if (s.t.length && t < s.t[s.t.length - 1]) { s.t.length = 0; s.v.length = 0; } // restarted
    s.t.push(t); s.v.push(v);
    if (t > tLatest) tLatest = t;
  }
  // Drop what no window shows any more, in blocks (cheaper than one shift per sample).
  const keepFrom = tLatest - MAX_WINDOW_S;
  if (s.t.length > 4096 && s.t[2048] < keepFrom) { s.t.splice(0, 2048); s.v.splice(0, 2048); }
}

// A number as a person reads it: integers whole, others to 4 significant digits, no
// trailing zeros (66.66666666666666 -> 66.67, 17670.5 -> 17670, 0.00500 -> 0.005).
function fmt(v, digits = 4) {
  if (v == null) return "-";
  if (typeof v !== "number") return String(v);
  if (!isFinite(v) || Number.isInteger(v)) return String(v);
  return String(Number(v.toPrecision(digits)));
}

// Ticks at 1, 2 or 5 times a power of ten, at most about maxTicks of them within [lo, hi]:
// {step, ticks, labels}, every label with the step's decimals and no more.
function niceTicks(lo, hi, maxTicks) {
  if (!(isFinite(lo) && isFinite(hi)) || !(hi > lo)) return {step: NaN, ticks: [], labels: []};
  const raw = (hi - lo) / Math.max(1, maxTicks);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  let step = [1, 2, 5, 10].map((m) => m * mag).find((v) => v >= raw * (1 - 1e-9));
  // At least two ticks: the next smaller step (5 -> 2 -> 1 -> 0.5) where one would be alone.
  const count = (st) => Math.floor(hi / st + 1e-9) - Math.ceil(lo / st - 1e-9) + 1;
  while (count(step) < 2) {
    const m = Math.round(step / Math.pow(10, Math.floor(Math.log10(step) + 1e-9)));
    step *= m === 5 ? 0.4 : 0.5;
  }
  const decimals = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  const ticks = [], labels = [];
  for (let k = Math.ceil(lo / step - 1e-9); k * step <= hi + step * 1e-9; k++) {
    const v = Number((k * step).toFixed(decimals));
    ticks.push(v);
    labels.push((v === 0 ? 0 : v).toFixed(decimals));  // never "-0"
  }
  return {step: Number(step.toPrecision(12)), ticks, labels};
}

// The value axis of one plot for the data's [lo, hi] at nowMs: grows at once when a trace
// leaves it, shrinks only after the traces have filled less than SHRINK_FILL of it for
// SHRINK_AFTER_MS, ends on ticks (1-2-5), and stays as the user zoomed it (manual).
function nextScale(sc, lo, hi, nowMs) {
  if (sc.manual || !(isFinite(lo) && isFinite(hi))) return sc;
  if (hi - lo < 1e-9 * Math.max(1, Math.abs(lo))) {  // a constant: a span around it
    const d = Math.abs(lo) > 1e-6 ? 0.05 * Math.abs(lo) : 1;
    lo -= d; hi += d;
  }
  const has = sc.hi > sc.lo;
  if (has && lo >= sc.lo && hi <= sc.hi) {
    if ((hi - lo) >= SHRINK_FILL * (sc.hi - sc.lo)) return {...sc, smallSince: null};
    if (sc.smallSince == null) return {...sc, smallSince: nowMs};
    if (nowMs - sc.smallSince < SHRINK_AFTER_MS) return sc;
  }
  const margin = 0.1 * (hi - lo);
  // The margin does not cross zero: a rate or a count that is never negative starts at 0.
  const a = lo >= 0 ? Math.max(0, lo - margin) : lo - margin;
  const b = hi <= 0 ? Math.min(0, hi + margin) : hi + margin;
  const {step} = niceTicks(a, b, TICKS_Y);
  return {lo: Math.floor(a / step + 1e-9) * step, hi: Math.ceil(b / step - 1e-9) * step,
          manual: false, smallSince: null};
}

function setBadge(id, text, kind) {
  const el = document.getElementById(id);
  el.textContent = text == null ? "-" : text;
  el.className = "badge" + (kind ? " " + kind : "");
}

function stateKind(state) {
  if (state === "OPERATION_ENABLED") return "ok";
  if (state === "FAULT" || state === "FAULT_REACTION_ACTIVE") return "bad";
  if (state === "QUICK_STOP_ACTIVE") return "warn";
  return "off";
}

function onData(msg) {
  for (const [key, pts] of Object.entries(msg.series)) store(key, pts);
  const rates = (msg.bus && msg.bus.rates_hz) || {};
  for (const [m, r] of Object.entries(rates)) store("rate." + m, [[tLatest, r]]);
  updates += 1;
  setBadge("ecu-state", msg.ecu_state, stateKind(msg.ecu_state));
  setBadge("fault", msg.fault, msg.fault && msg.fault !== "NONE" ? "bad" : "ok");
  const host = msg.host;
  setBadge("host-state", host ? host.host_state : msg.heartbeat_state,
           (host ? host.host_state : msg.heartbeat_state) === "RUNNING" ? "ok" : "off");
  busTable(msg);
  if (host) {  // the inputs show what is in force in the drive
    showDrive("in-speed", host.speed_ref_rpm);
    showDrive("in-load", host.tau_load);
    showDrive("in-kp", host.speed_kp);
    showDrive("in-preset", host.preset || null);
    document.getElementById("mode-active").textContent = host.mode;
  }
  document.getElementById("updates").textContent = String(updates);
  document.getElementById("t-latest").textContent = tLatest.toFixed(3);
  const sp = series.get("TelemetrySpeed.speed_rpm");
  if (sp && sp.v.length) document.getElementById("speed-value").textContent = sp.v[sp.v.length - 1].toFixed(1);
  dirty = true;
}

// An input shows the drive's value whenever that changes (not while the user types in it).
function showDrive(id, value) {
  const el = document.getElementById(id);
  if (value == null || document.activeElement === el) return;
  const shown = typeof value === "number" ? fmt(value) : String(value);
  if (el.dataset.drive !== shown) { el.value = shown; el.dataset.drive = shown; }
}

function busTable(msg) {
  const b = msg.bus || {};
  const rows = [
    ["frames received", b.received], ["accepted", b.accepted],
    ["rejected crc", (b.rejected || {}).crc], ["rejected counter", (b.rejected || {}).counter],
    ["rejected length", (b.rejected || {}).length], ["rejected unknown_id", (b.rejected || {}).unknown_id],
    ["counter gaps", b.gaps], ["frames lost", b.lost],
    ["missed deadlines (ECU)", b.missed_deadlines], ["dropped by the page's ring", b.ring_dropped],
    ["u_dc (V)", msg.u_dc],
  ];
  if (msg.host) {
    const l = msg.host.loop || {};
    rows.push(["controller", msg.host.preset], ["speed kp (1/s)", msg.host.speed_kp],
              ["speed setpoint (r/min)", msg.host.speed_ref_rpm], ["load (N m)", msg.host.tau_load]);
    if (l.speed != null) {  // the simulated drive paced to the wall clock
      rows.push(["sim speed (x real time)", l.speed.toFixed(2)],
                ["behind, p99 (ms)", l.lag_p99_ms == null ? null : l.lag_p99_ms.toFixed(0)],
                ["slipped (s)", l.slipped_s.toFixed(1)]);
    }
    const t = msg.host.loop_timing;
    if (t) {  // a drive on a bus: the loop's own latency (Feedback in to answer out) and jitter
      const us = (x) => (x == null ? "-" : x.toFixed(0));
      rows.push(["loop latency p50 / p99 / max (us)",
                 `${us(t.latency.p50_us)} / ${us(t.latency.p99_us)} / ${us(t.latency.max_us)}`],
                ["loop jitter p99 (us)", us(t.jitter.p99_us)],
                ["answers over a period", `${t.over_period} of ${t.answers}`]);
    }
    const th = msg.host.thermal;
    if (th) {  // the host's sensorless temperature (docs/thermal.md)
      rows.push(["winding / magnet, estimated (C)",
                 `${th.t_winding_hat_c.toFixed(1)} / ${th.t_magnet_hat_c.toFixed(1)}`],
                ["current limit, derated (%)", (100 * th.current_limit_share).toFixed(0)]);
    }
    rows.push(["keep-alive stops", l.keepalive_stops], ["host fault", msg.host.host_fault]);
  }
  const table = document.getElementById("bus-table");
  table.replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    const a = document.createElement("td"); a.textContent = k;
    const c = document.createElement("td"); c.className = "num"; c.textContent = fmt(v);
    tr.append(a, c); return tr;
  }));
}

// The legend above a plot, in HTML: never over a trace, wrapped, never cut off.
function legend(canvas, lines, values, zoomed) {
  let div = canvas.previousElementSibling;
  if (!div || !div.classList.contains("legend")) {
    div = document.createElement("div"); div.className = "legend";
    canvas.before(div);
  }
  const sig = lines.map((l) => l.label).join("\n");
  if (div.dataset.sig !== sig) {
    div.replaceChildren(...lines.map((line) => {
      const item = document.createElement("span");
      const sw = document.createElement("span"); sw.className = "swatch"; sw.style.background = line.color;
      const val = document.createElement("span"); val.className = "value";
      item.append(sw, line.label + " ", val);
      return item;
    }));
    const z = document.createElement("span"); z.className = "zoomed"; div.append(z);
    div.dataset.sig = sig;
  }
  lines.forEach((_, n) => { div.children[n].lastChild.textContent = values[n]; });
  div.lastChild.textContent = zoomed ? "zoomed: double-click for automatic" : "";
}

function draw(canvasId, lines) {
  const canvas = document.getElementById(canvasId);
  if (!canvas) return;
  if (!canvas.dataset.wired) wireZoom(canvas);
  lines = lines.map((line, n) => ({...line, color: line.color || COLORS[n % COLORS.length]}));
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr); }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const t1 = paused ? frozenT : tLatest, t0 = t1 - windowS;
  let lo = Infinity, hi = -Infinity;
  const visible = lines.map((line) => {
    const s = series.get(line.key);
    if (!s || !s.t.length) return null;
    let i = s.t.length - 1;
    while (i > 0 && s.t[i] > t1) i--;
    let j = i;
    while (j > 0 && s.t[j - 1] >= t0) j--;
    for (let k = j; k <= i; k++) { const v = s.v[k]; if (v < lo) lo = v; if (v > hi) hi = v; }
    return {s, j, i};
  });
  let sc = scales.get(canvasId) || {lo: NaN, hi: NaN, manual: false, smallSince: null};
  if (!paused) sc = nextScale(sc, lo, hi, performance.now());
  if (!(sc.hi > sc.lo)) sc = {...sc, lo: -1, hi: 1};
  scales.set(canvasId, sc);
  const yt = niceTicks(sc.lo, sc.hi, TICKS_Y);
  g.font = "11px sans-serif";
  const L = 8 + Math.max(24, ...yt.labels.map((s) => g.measureText(s).width)), R = 8, T = 6, B = 18;
  const x = (t) => L + (t - t0) / windowS * (w - L - R);
  const y = (v) => T + (sc.hi - v) / (sc.hi - sc.lo) * (h - T - B);
  g.strokeStyle = "#e3e5e8"; g.fillStyle = "#667"; g.lineWidth = 1;
  g.textAlign = "right";
  yt.ticks.forEach((v, k) => {
    const yy = Math.round(y(v)) + 0.5;
    g.beginPath(); g.moveTo(L, yy); g.lineTo(w - R, yy); g.stroke();
    g.fillText(yt.labels[k], L - 4, Math.min(h - B, Math.max(T + 8, yy + 4)));
  });
  const xt = niceTicks(t0, t1, Math.max(2, Math.floor((w - L - R) / 90)));
  xt.ticks.forEach((t, k) => {
    const xx = Math.round(x(t)) + 0.5, tw = g.measureText(xt.labels[k]).width;
    g.beginPath(); g.moveTo(xx, T); g.lineTo(xx, h - B); g.stroke();
    g.textAlign = "left";  // within the canvas at either end: never clipped
    g.fillText(xt.labels[k], Math.min(w - tw - 1, Math.max(0, xx - tw / 2)), h - 4);
  });
  g.save();
  g.beginPath(); g.rect(L, T, w - L - R, h - T - B); g.clip();  // a zoomed trace stays inside
  lines.forEach((line, n) => {
    const vis = visible[n];
    if (!vis) return;
    g.strokeStyle = line.color; g.lineWidth = 1.4;
    g.beginPath();
    for (let k = vis.j; k <= vis.i; k++) {
      const xx = x(vis.s.t[k]), yy = y(vis.s.v[k]);
      if (k === vis.j) g.moveTo(xx, yy); else g.lineTo(xx, yy);
    }
    g.stroke();
  });
  g.restore();
  legend(canvas, lines, visible.map((vis) => (vis ? fmt(vis.s.v[vis.i]) : "-")), sc.manual);
  canvas.dataset.yticks = yt.labels.join(" ");  // what the axes read, for tests and scripts
  canvas.dataset.xticks = xt.labels.join(" ");
}

// Mouse wheel: zoom the value axis about the pointer; double-click: automatic again.
function wireZoom(canvas) {
  canvas.dataset.wired = "1";
  canvas.addEventListener("wheel", (e) => {
    const sc = scales.get(canvas.id);
    if (!sc) return;
    e.preventDefault();
    const r = canvas.getBoundingClientRect();
    const frac = Math.min(1, Math.max(0, (e.clientY - r.top - 6) / (r.height - 24)));
    const at = sc.hi - frac * (sc.hi - sc.lo), f = e.deltaY > 0 ? 1.25 : 0.8;
    scales.set(canvas.id, {lo: at - (at - sc.lo) * f, hi: at + (sc.hi - at) * f, manual: true, smallSince: null});
    dirty = true;
  }, {passive: false});
  canvas.addEventListener("dblclick", () => {
    scales.set(canvas.id, {lo: NaN, hi: NaN, manual: false, smallSince: null});
    dirty = true;
  });
}

// i_d's reference is 0 (surface PMSM, no field weakening): drawn as its own line.
function zeroLine(key, ref) {
  const s = series.get(key);
  if (s) series.set(ref, {t: s.t, v: s.t.map(() => 0)});
}

function render() {
  if (dirty) {
    dirty = false;
    zeroLine("TelemetryCurrent.i_d", "ref.i_d");
    draw("plot-speed", [
      {key: "TelemetrySpeed.speed_ref_rpm", label: "reference"},
      {key: "TelemetrySpeed.speed_rpm", label: "estimate"},
      {key: "Plant.speed_rpm", label: "true (plant)"},
    ]);
    draw("plot-current", [
      {key: "ref.i_d", label: "i_d ref"}, {key: "TelemetryCurrent.i_d", label: "i_d"},
      {key: "TelemetryCurrent.i_q_ref", label: "i_q ref"}, {key: "TelemetryCurrent.i_q", label: "i_q"},
    ]);
    draw("plot-voltage", [{key: "TelemetryVoltage.u_d", label: "u_d"}, {key: "TelemetryVoltage.u_q", label: "u_q"}]);
    draw("plot-g", [{key: "TelemetryObserver.g_d_hat", label: "g_d_hat"}, {key: "TelemetryObserver.g_q_hat", label: "g_q_hat"}]);
    draw("plot-wc0", [{key: "TelemetryVoltage.w_c0", label: "w_c0"}]);
    draw("plot-fhat", [{key: "TelemetrySpeed.f_hat", label: "f_hat"}]);
    const load = [{key: "TelemetryObserver.tau_load_hat", label: "estimate (tau_load_hat)"}];
    if (hello && hello.simulated) load.push({key: "Plant.tau_load", label: "applied (dynamometer)"});
    draw("plot-load", load);
    draw("plot-rates", ["Feedback", "VoltageCommand", "Status", "TelemetrySpeed", "HostHeartbeat", "Control"]
      .map((m) => ({key: "rate." + m, label: m})));
    for (const [id, keys] of customGroups()) draw(id, keys.map((key) => ({key, label: key})));
  }
  requestAnimationFrame(render);
}

// The added signals, one plot per unit (a signal without a unit gets one of its own).
function customGroups() {
  const groups = new Map();
  for (const key of custom) {
    const unit = units[key] || "";
    const id = "plot-custom-" + (unit ? "unit-" + unit : "key-" + key).replace(/[^A-Za-z0-9_-]/g, "_");
    if (!groups.has(id)) groups.set(id, {unit, keys: []});
    groups.get(id).keys.push(key);
  }
  const box = document.getElementById("custom-plots");
  for (const fig of [...box.children]) if (!groups.has(fig.dataset.id)) fig.remove();
  for (const [id, {unit, keys}] of groups) {
    if (!box.querySelector(`[data-id="${id}"]`)) {
      const fig = document.createElement("figure"); fig.dataset.id = id;
      const cap = document.createElement("figcaption");
      cap.textContent = unit ? `(${unit})` : keys[0] + " (no unit)";
      const canvas = document.createElement("canvas"); canvas.id = id;
      fig.append(cap, canvas); box.append(fig);
    }
  }
  return [...groups].map(([id, {keys}]) => [id, keys]);
}

const BOXES = {speed: "in-speed", load: "in-load", speed_kp: "in-kp", preset: "in-preset"};

function answer(msg) {
  // Applied or refused, the box shows the drive's value again with the next data.
  const box = BOXES[msg.cmd] && document.getElementById(BOXES[msg.cmd]);
  if (box) delete box.dataset.drive;
  const li = document.createElement("li");
  li.textContent = (msg.ok ? "ok " : "refused ") + msg.cmd + ": " + msg.message;
  if (!msg.ok) li.className = "refused";
  const ol = document.getElementById("answers");
  ol.prepend(li);
  while (ol.children.length > 50) ol.lastChild.remove();
}

function showModeFields() {
  const mode = document.getElementById("in-mode").value;
  for (const el of document.querySelectorAll(".mode-fields")) el.classList.toggle("hidden", el.dataset.mode !== mode);
}

function modeCommand() {
  // The selected mode's setpoints, as the server's "mode" command takes them (cli/web/live.py).
  const mode = document.getElementById("in-mode").value;
  const v = (id) => document.getElementById(id).value;
  if (mode === "torque") return {mode, torque_nm: v("in-torque")};
  if (mode === "velocity") return {mode, speed_rpm: v("in-vel-speed"), accel_rpm_s: v("in-vel-ramp")};
  const move = {mode, turns: v("in-pos-turns"), v_max_rpm: v("in-pos-v"), a_max_rpm_s: v("in-pos-a")};
  if (v("in-pos-j") !== "") move.j_max_rpm_s2 = v("in-pos-j");  // empty: a trapezoid
  return move;
}

function send(cmd, value) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  ws.send(JSON.stringify({type: "command", cmd, value, id: nextId++}));
}

function onHello(msg) {
  hello = msg;
  units = msg.units || {};
  document.getElementById("answers").replaceChildren();
  for (const a of msg.answers || []) answer(a);  // the log survives a reload: the server's
  for (const el of document.querySelectorAll("input, select")) delete el.dataset.drive;
  setBadge("mode", msg.mode, msg.mode === "listen-only" ? "warn" : "ok");
  document.getElementById("info").textContent = Object.entries(msg.info).map(([k, v]) => k + " " + v).join(" · ");
  document.getElementById("controls").classList.toggle("hidden", !msg.controls);
  for (const el of document.querySelectorAll(".sim-only")) el.classList.toggle("hidden", !msg.simulated);
  const preset = document.getElementById("in-preset");
  preset.replaceChildren(...msg.presets.map((p) => { const o = document.createElement("option"); o.value = p; o.textContent = p; return o; }));
  const sel = document.getElementById("in-signal");
  sel.replaceChildren(...Object.entries(msg.signals).map(([m, sigs]) => {
    const grp = document.createElement("optgroup"); grp.label = m;
    for (const s of sigs) { const o = document.createElement("option"); o.value = m + "." + s; o.textContent = m + "." + s; grp.append(o); }
    return grp;
  }));
}

function connect() {
  ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + location.search);
  ws.onopen = () => setBadge("link", "live", "ok");
  ws.onclose = () => { setBadge("link", "disconnected", "bad"); setTimeout(connect, 1000); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "data") onData(msg);
    else if (msg.type === "answer") answer(msg);
    else if (msg.type === "hello") onHello(msg);
  };
}

function wire() {
  for (const b of document.querySelectorAll("button[data-cmd]")) b.onclick = () => send(b.dataset.cmd);
  const num = (id) => document.getElementById(id).value;
  document.getElementById("btn-speed").onclick = () => send("speed", num("in-speed"));
  document.getElementById("btn-load").onclick = () => send("load", num("in-load"));
  document.getElementById("btn-kp").onclick = () => send("speed_kp", num("in-kp"));
  document.getElementById("btn-preset").onclick = () => send("preset", num("in-preset"));
  document.getElementById("in-mode").onchange = showModeFields;
  showModeFields();
  document.getElementById("btn-mode").onclick = () => send("mode", modeCommand());
  document.getElementById("in-window").onchange = (e) => { windowS = Number(e.target.value); dirty = true; };
  document.getElementById("btn-pause").onclick = (e) => {
    paused = !paused; frozenT = tLatest; e.target.textContent = paused ? "Resume" : "Pause"; dirty = true;
  };
  document.getElementById("btn-add-signal").onclick = () => {
    const key = document.getElementById("in-signal").value;
    if (key && !custom.includes(key)) custom.push(key);
    dirty = true;
  };
  document.getElementById("btn-clear-signals").onclick = () => { custom.length = 0; dirty = true; };
  // The keep-alive: without it for the server's timeout, an enabled drive is quick-stopped.
  setInterval(() => { if (ws && ws.readyState === WebSocket.OPEN) ws.send('{"type":"keepalive"}'); }, 250);
}

wire();
connect();
requestAnimationFrame(render);
