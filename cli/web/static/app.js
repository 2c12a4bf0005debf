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
const custom = [];
let kpShown = false;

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
  if (host && !kpShown) {  // the inputs start from what is in force
    if (host.speed_kp != null) document.getElementById("in-kp").value = host.speed_kp;
    if (host.preset) document.getElementById("in-preset").value = host.preset;
    kpShown = true;
  }
  document.getElementById("updates").textContent = String(updates);
  document.getElementById("t-latest").textContent = tLatest.toFixed(3);
  const sp = series.get("TelemetrySpeed.speed_rpm");
  if (sp && sp.v.length) document.getElementById("speed-value").textContent = sp.v[sp.v.length - 1].toFixed(1);
  dirty = true;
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
              ["speed setpoint (r/min)", msg.host.speed_ref_rpm], ["load (N m)", msg.host.tau_load],
              ["loop lag p99 (ms)", l.lag_p99_ms == null ? null : l.lag_p99_ms.toFixed(2)],
              ["late slices", l.late_slices], ["keep-alive stops", l.keepalive_stops],
              ["host fault", msg.host.host_fault]);
  }
  const table = document.getElementById("bus-table");
  table.replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    const a = document.createElement("td"); a.textContent = k;
    const c = document.createElement("td"); c.className = "num"; c.textContent = v == null ? "-" : String(v);
    tr.append(a, c); return tr;
  }));
}

function draw(canvasId, lines) {
  const canvas = document.getElementById(canvasId);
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
    if (!s) return null;
    let i = s.t.length - 1;
    while (i > 0 && s.t[i] > t1) i--;
    let j = i;
    while (j > 0 && s.t[j - 1] >= t0) j--;
    for (let k = j; k <= i; k++) { const v = s.v[k]; if (v < lo) lo = v; if (v > hi) hi = v; }
    return {s, j, i};
  });
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
  const L = 56, R = 8, T = 6, B = 18;
  const x = (t) => L + (t - t0) / windowS * (w - L - R);
  const y = (v) => T + (hi - v) / (hi - lo) * (h - T - B);
  g.strokeStyle = "#e3e5e8"; g.fillStyle = "#667"; g.font = "11px sans-serif"; g.lineWidth = 1;
  for (let k = 0; k <= 4; k++) {
    const v = lo + (hi - lo) * k / 4, yy = y(v);
    g.beginPath(); g.moveTo(L, yy); g.lineTo(w - R, yy); g.stroke();
    g.fillText(v.toPrecision(4), 2, yy + 4);
  }
  for (let k = 0; k <= 5; k++) {
    const t = t0 + windowS * k / 5, xx = x(t);
    g.beginPath(); g.moveTo(xx, T); g.lineTo(xx, h - B); g.stroke();
    g.fillText(t.toFixed(2), xx - 14, h - 4);
  }
  let lx = L + 6;
  lines.forEach((line, n) => {
    const vis = visible[n];
    const color = line.color || COLORS[n % COLORS.length];
    g.strokeStyle = color; g.lineWidth = 1.4;
    if (vis) {
      g.beginPath();
      for (let k = vis.j; k <= vis.i; k++) {
        const xx = x(vis.s.t[k]), yy = y(vis.s.v[k]);
        if (k === vis.j) g.moveTo(xx, yy); else g.lineTo(xx, yy);
      }
      g.stroke();
    }
    g.fillStyle = color;
    const last = vis && vis.s.v.length ? " " + vis.s.v[vis.i].toPrecision(4) : "";
    const text = line.label + last;
    g.fillText(text, lx, T + 12);
    lx += g.measureText(text).width + 14;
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
    draw("plot-fhat", [{key: "TelemetrySpeed.f_hat", label: "f_hat"}, {key: "TelemetryObserver.tau_load_hat", label: "tau_load_hat (N m)"}]);
    draw("plot-rates", ["Feedback", "VoltageCommand", "Status", "TelemetrySpeed", "HostHeartbeat", "Control"]
      .map((m) => ({key: "rate." + m, label: m})));
    draw("plot-custom", custom.map((key) => ({key, label: key})));
  }
  requestAnimationFrame(render);
}

function answer(msg) {
  const li = document.createElement("li");
  li.textContent = (msg.ok ? "ok " : "refused ") + msg.cmd + ": " + msg.message;
  if (!msg.ok) li.className = "refused";
  const ol = document.getElementById("answers");
  ol.prepend(li);
  while (ol.children.length > 20) ol.lastChild.remove();
}

function send(cmd, value) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  ws.send(JSON.stringify({type: "command", cmd, value, id: nextId++}));
}

function onHello(msg) {
  hello = msg;
  kpShown = false;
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
