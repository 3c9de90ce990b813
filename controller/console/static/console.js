// stewartd operator console: renders the daemon's status and telemetry; the charts are uPlot.
"use strict";

const WINDOW_S = 10;          // seconds of trace shown, at least
const STEP_S = 2;             // the time axis moves on this far at a time (12 s span)
const STALE_MS = 1000;        // no message for this long: "disconnected"
const CHECK_MS = 200;         // how often that is checked
const RETRY_MS = 500;         // WebSocket reconnect delay
const LEGS = [1, 2, 3, 4, 5, 6];
const LEG_COLOURS = ["#e53935", "#fb8c00", "#fdd835", "#43a047", "#1e88e5", "#8e24aa"];
const CONFIRM = {
  engage: "Engage the platform? The legs will move to home.",
  play: (m) => `Play motion '${m}'? The platform will move.`,
  home: "Move the platform to home?",
};
const DRAW_HZ = 40;           // the charts are drawn up to 40 times a second (the floor is 30)
const FRAME_MS = 1000 / DRAW_HZ;
const PANELS_MS = 200;        // the side panels are refreshed at most 5 times a second
const STROKES_MS = 100;       // the stroke bars 10 times a second (each frame: 2 ms of 10 a frame)
const MAX_POINTS = 1440;      // points kept per series: the 12 s span at 120 rows a second
const POSE_AXES = ["x", "y", "z", "roll", "pitch", "yaw"];
const EVENTS_SHOWN = 300;     // the daemon's log records listed (the server keeps as many)
const EVENT_SKIP = new Set(["event", "level", "ts", "logger", "timestamp"]);

const view = {
  status: null, connected: false, daemonStarted: undefined, lastMessageMs: 0, rows: 0, charts: {},
  buffers: {}, adaptiveKeys: "", motionsLoaded: false, panelsMs: -Infinity,
  frames: 0, drawMs: 0, nextDrawMs: -Infinity, framePending: false, lastRow: null,
  strokesMs: -Infinity, panelsDue: false, adaptiveNames: [], strokeBars: [],
  buttonsState: "", x0: null, redraws: 0, segments: 0, animationFrames: 0, chances: 0,
  visible: new Set(), stale: new Set(), events: [], pending: null, gains: null, motions: [],
};
view.drawHz = DRAW_HZ;
window.stewartConsole = view;   // read by the browser test

const $ = (id) => document.getElementById(id);

// ---- WebSocket: status and telemetry --------------------------------------------------

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/ws`);
  ws.onmessage = (event) => {
    view.lastMessageMs = Date.now();
    const message = JSON.parse(event.data);
    if (message.type === "status") onStatus(message);
    else if (message.type === "telemetry") onTelemetry(message.rows);
    else if (message.type === "event") showEvent(message.record);
  };
  ws.onclose = () => { setLink(false, "console server unreachable"); setTimeout(connect, RETRY_MS); };
}

// A check that itself ran late means this page was starved of CPU, not the link: messages may
// be queued behind it, so it judges nothing (false "no data" disabled the buttons at load 12).
let lastCheckMs = Date.now();
setInterval(() => {
  const now = Date.now(), late = now - lastCheckMs > 2 * CHECK_MS;
  lastCheckMs = now;
  if (!late && view.connected && now - view.lastMessageMs > STALE_MS) setLink(false, "no data");
}, CHECK_MS);

function setLink(up, why) {
  view.connected = up;
  const link = $("link");
  setText(link, up ? "connected" : `disconnected${why ? ": " + why : ""}`);
  setClass(link, "link " + (up ? "up" : "down"));
  if (!up) setText($("state"), "—");
  updateButtons();
}

function onStatus(message) {
  setLink(message.connected, message.error || "daemon not reachable");
  if (!message.connected) {
    view.status = null;
    updateButtons();
    return;
  }
  const s = message.status;
  // another daemon (a restart, not a blip of the link): what the page showed of the old is stale
  if (view.daemonStarted !== undefined && s.started_s !== view.daemonStarted) onDaemonBack();
  view.daemonStarted = s.started_s;
  view.status = s;
  setText($("rig"), `rig ${s.rig ?? "—"} · backend ${s.backend ?? "—"} · law ${s.law ?? "—"}`);
  const state = $("state");
  setText(state, s.state);
  setClass(state, "state " + s.state);
  setText($("rig-recording"), s.recording ? `● recording ${s.recording.file}` : "");
  showFault(s.fault);
  showCommission(s.commission);
  const warnings = $("warnings");
  // legs moving with the valves null (LEG_DRIFT events): a drifted null, a stuck spool, a leak
  const drift = (s.drift || []).map((d) => `leg ${d.leg} moving ${(d.speed_m_s * 1e3).toFixed(1)} ` +
    `mm/s at ${(d.position_m * 1e3).toFixed(1)} mm with the valves null`);
  const lines = (s.warnings || []).concat(drift);
  warnings.hidden = !lines.length;
  setText(warnings, lines.join(" · "));
  updateButtons();
  view.panelsDue = true;   // the clocks and tables: in an animation frame, at most at 5 Hz
  requestFrame();
  if (!view.motionsLoaded) { loadMotions(); loadRecordings(); loadGains(); }
}

// What changes with every status (the clocks, the tables), written in the animation frame
// that also moves the stroke bars: one style, layout and paint for all of them.
function showPanels(s) {
  setText($("since"), s.since_engage_s == null ? "since engage —"
    : `since engage ${formatDuration(s.since_engage_s)}`);
  setText($("motion"), s.motion ? `playing ${s.motion.name} ${s.motion.t_s.toFixed(1)} / ${s.motion.duration_s.toFixed(1)} s` : "");
  showLoop(s.loop);
  showStrokeLimits(s.legs);
  showPose(s);
  showTracking(s);
  showSafety(s);
  showStream(s.stream);
  showAdaptive(s.adaptive, s.adaptive_bounds);
}

// A text or class written only when it changed: writing the same text again still costs a
// layout (a new text node).
function setText(element, text) {
  if (element.textContent !== text) element.textContent = text;
}

function setClass(element, name) {
  if (element.className !== name) element.className = name;
}

function onDaemonBack() {
  $("log").replaceChildren();
  $("recordings").replaceChildren();
  view.motionsLoaded = false;
  view.gains = null;
  cancelConfirm();
}

function formatDuration(seconds) {
  const m = Math.floor(seconds / 60), s = seconds - 60 * m;
  return m ? `${m} min ${s.toFixed(0)} s` : `${s.toFixed(1)} s`;
}

function showFault(fault) {
  const box = $("fault");
  box.hidden = !fault;
  if (fault) {
    const leg = fault.leg ? ` (leg ${fault.leg})` : "";
    setText(box, `FAULT ${fault.name}${leg}: ${fault.message} — latched until acknowledged`);
  }
}

// Commissioning (stewartctl commission start): which test, which leg, what it waits for.
function showCommission(c) {
  const box = $("commission");
  const last = c && c.last;
  box.hidden = !c || (!c.active && !last);
  box.classList.toggle("waiting", !!(c && c.waiting_for_confirm));
  $("btn-commission-abort").hidden = !(c && c.active);
  $("btn-commission-abort").disabled = !(c && c.active && view.connected);
  if (!c) return;
  let text = "";
  if (c.active) {
    const on = c.leg ? ` on leg ${c.leg}` : "";
    text = `COMMISSIONING (${c.phase}): legs ${(c.legs || []).join(",")}, tests ` +
      `${(c.tests || []).join(", ")} — now ${c.test || "—"}${on}, step ${c.steps}, ` +
      `${Number(c.loop_time_s || 0).toFixed(1)} s of loop time; report ${c.out}`;
    const asked = c.waiting_for_confirm;
    if (asked) {
      text += `\nWAITING: measure leg ${asked.leg}'s stroke from mid-stroke (about ` +
        `${asked.near_mm.toFixed(1)} mm), then: stewartctl commission confirm ${asked.leg} STROKE_MM`;
    }
  } else if (last) {
    const floors = last.floors ? `; floors ${last.floors.met}/${last.floors.of} met` : "";
    text = `last commissioning: ${last.outcome}: ${last.detail}${floors}`;
  }
  $("commission-text").textContent = text;
}

$("btn-commission-abort").addEventListener("click", () => {
  send({ cmd: "commission", action: "abort" });   // safe: the test ends, legs home, park
});

function showLoop(loop) {
  if (!loop) return;
  const rows = [
    ["ticks", loop.ticks], ["overruns", loop.overruns], ["missed deadlines", loop.misses],
    ["wake p50 / p99", `${loop.wake_p50_us} / ${loop.wake_p99_us} µs`],
    ["compute p50 / p99", `${loop.compute_p50_us} / ${loop.compute_p99_us} µs`],
    ["telemetry dropped", loop.telemetry_dropped],
  ];
  fillTable($("loop"), rows);
}

// Cells are rewritten in place when the table keeps its shape: no new nodes, and a text that
// did not change costs no layout.
function fillTable(table, rows) {
  const same = table.rows.length === rows.length
    && rows.every((cells, i) => table.rows[i].cells.length === cells.length);
  if (!same) {
    table.replaceChildren(...rows.map((cells) => {
      const tr = document.createElement("tr");
      for (let i = 0; i < cells.length; i++) tr.append(document.createElement("td"));
      return tr;
    }));
  }
  rows.forEach((cells, i) => cells.forEach((value, j) => {
    const td = table.rows[i].cells[j], text = String(value ?? "—");
    setText(td, text);
  }));
}

const fmt = (v, scale, digits) => (v == null || !Number.isFinite(v)) ? "—" : (v * scale).toFixed(digits);

function showPose(s) {
  const limits = s.workspace || {};
  const rows = [["", "commanded", "measured", "limits"]];
  POSE_AXES.forEach((axis, i) => {
    const angle = i >= 3;
    const scale = angle ? 180 / Math.PI : 1e3, unit = angle ? "°" : "mm";
    const lim = limits[axis];
    rows.push([`${axis}, ${unit}`, fmt((s.pose_commanded || [])[i], scale, angle ? 3 : 2),
      fmt((s.pose || [])[i], scale, angle ? 3 : 2),
      lim ? `${fmt(lim[0], scale, 1)} … ${fmt(lim[1], scale, 1)}` : "—"]);
  });
  fillTable($("pose"), rows);
}

function showTracking(s) {
  const box = $("tracking");
  const legs = s.legs || [];
  if (box.children.length !== legs.length) {
    box.replaceChildren(...legs.map((leg) => {
      const row = document.createElement("div");
      row.className = "leg";
      row.innerHTML = `<span>leg ${leg.leg}</span><div class="track"><div class="mid"></div>
        <div class="err"></div></div><span class="value"></span>`;
      return row;
    }));
  }
  legs.forEach((leg, i) => {
    const limit = leg.tracking_limit_m;
    const tracked = s.tracked === "r" ? leg.y_minus_r_m : leg.y_minus_ym_m;
    const row = box.children[i];
    const pct = limit && Number.isFinite(tracked) ? Math.max(-50, Math.min(50, 50 * tracked / limit)) : 0;
    const bar = row.querySelector(".err");
    const left = `${(pct < 0 ? 50 + pct : 50).toFixed(1)}%`, width = `${Math.abs(pct).toFixed(1)}%`;
    if (bar.style.left !== left) bar.style.left = left;
    if (bar.style.width !== width) bar.style.width = width;
    const near = Math.abs(pct) > 35;
    if (row.classList.contains("near") !== near) row.classList.toggle("near", near);
    setText(row.querySelector(".value"), `${fmt(leg.y_minus_r_m, 1e3, 2)} / ${
      fmt(leg.y_minus_ym_m, 1e3, 2)} of ±${fmt(limit, 1e3, 0)} mm`);
  });
}

function showSafety(s) {
  const h = s.hydraulics || {};
  const limits = (s.legs || []).map((leg) => {
    const y = Math.abs(leg.y_m);
    if (!Number.isFinite(y)) return "?";
    return y > leg.hard_limit_m ? "HARD" : y > leg.soft_limit_m ? "soft" : "ok";
  });
  fillTable($("safety"), [
    ["hydraulic enable", h.enable ?? "—"],
    ["interlock", h.interlock ?? "—"],
    ["latched fault", s.fault ? s.fault.name : "none"],
    ["stroke limits, legs 1–6", limits.join(" ") || "—"],
  ]);
}

function showStream(stream) {
  if (!stream) return;
  const bad = ["malformed", "duplicate", "out_of_order", "rejected", "unauthorized"];
  fillTable($("stream"), [
    ["enabled", stream.available === false ? "no UDP port" : (stream.enabled ? "yes" : "no")],
    ["halted", stream.halted ? "yes (enable again to go on)" : "no"],
    ["source", stream.source ?? "—"],
    ["listening on", stream.address ?? "—"],
    ["rate", stream.rate_hz == null ? "—" : `${stream.rate_hz.toFixed(0)} Hz`],
    ["frames ok", stream.frames_ok ?? 0],
    ["lost (sequence gaps)", stream.lost ?? "—"],
    ["stale", stream.stale ?? 0],
    ["refused", bad.reduce((sum, k) => sum + (stream[k] || 0), 0)],
    ["timeouts", stream.timeouts ?? 0],
    ["latency", stream.latency_ms == null ? "—" : `${stream.latency_ms.toFixed(2)} ms`],
    ["last refusal", stream.last_reason ?? "—"],
  ]);
}

function showAdaptive(adaptive, bounds) {
  const keys = Object.keys(adaptive || {}).sort();
  fillTable($("adaptive"), [["parameter", "value", "bounds"], ...keys.map((k) => {
    const b = (bounds || {})[k];
    return [k, fmt(adaptive[k], 1, 3), b ? `${b[0].toFixed(3)} … ${b[1].toFixed(3)}` : "—"];
  })]);
}

async function loadGains() {
  try {
    const response = await fetch("/api/gains");
    if (!response.ok) return;
    const body = await response.json();
    view.gains = body.reply.result;
    showGains(view.gains);
  } catch (error) { /* shown on the next status */ }
}

function showGains(g) {
  const box = $("gains");
  const table = document.createElement("table");
  table.className = "stats";
  const rows = [["law", g.law]];
  for (const section of ["reference_model", g.law]) {
    for (const [k, v] of Object.entries(g[section] || {})) rows.push([`${section}.${k}`, JSON.stringify(v)]);
  }
  fillTable(table, rows);
  box.replaceChildren(table);
}

// ---- buttons: enabled only where the daemon accepts the command ---------------------

function accepts(cmd) {
  return view.connected && view.status && (view.status.accepts || []).includes(cmd);
}

function updateButtons() {
  const recording = view.status && view.status.recording;
  const state = [view.connected, view.status && view.status.accepts, !!recording,
    $("motion-select").value].join("|");
  if (state === view.buttonsState) return;   // nothing to change: no writes, no style
  view.buttonsState = state;
  for (const button of document.querySelectorAll("button[data-cmd]")) {
    button.disabled = !accepts(button.dataset.cmd);
  }
  $("btn-play").disabled ||= !$("motion-select").value;
  $("btn-set-gains").disabled = !accepts("set_gains");
  $("btn-estop").disabled = false;   // e-stop is never refused: it is always offered
  $("btn-record-start").disabled = !accepts("record") || !!recording;
  $("btn-record-stop").disabled = !accepts("record") || !recording;
}

for (const button of document.querySelectorAll("button[data-cmd]")) {
  button.addEventListener("click", () => {
    const cmd = button.dataset.cmd;
    if (cmd === "estop") { estop(); return; }
    const request = { cmd };
    if (cmd === "play") request.motion = $("motion-select").value;
    const question = cmd === "play" ? CONFIRM.play(request.motion) : CONFIRM[cmd];
    if (question) ask(question, request);
    else send(request);
  });
}

// Confirmations live in a bar below the controls: never a modal, never over E-STOP.
function ask(question, request) {
  view.pending = request;
  $("confirm-text").textContent = question;
  $("confirm").hidden = false;
  $("confirm-yes").focus();
}

function cancelConfirm() {
  view.pending = null;
  $("confirm").hidden = true;
}

$("confirm-yes").addEventListener("click", () => {
  const request = view.pending;
  cancelConfirm();
  if (request) send(request);
});
$("confirm-no").addEventListener("click", cancelConfirm);

function estop() {
  cancelConfirm();
  send({ cmd: "estop" });
}

// Space or Esc anywhere is E-STOP, except while typing into a field (there Esc still is).
document.addEventListener("keydown", (event) => {
  const typing = ["INPUT", "SELECT", "TEXTAREA"].includes(document.activeElement?.tagName);
  if (event.key === "Escape" || (event.key === " " && !typing)) {
    event.preventDefault();
    estop();
  }
}, true);

$("set-gains").addEventListener("submit", (event) => {
  event.preventDefault();
  const key = $("gain-key").value.trim();
  const value = Number($("gain-value").value);
  if (!key || !Number.isFinite(value)) {
    logLine(`set_gains: give a gain name and a number`, "refused");
    return;
  }
  ask(`Set ${key} = ${value}? The loop restarts in READY with it (about a second).`,
    { cmd: "set_gains", gains: { [key]: value } });
});
$("btn-record-start").addEventListener("click", () => {
  const file = $("record-file").value.trim();
  if (file) send({ cmd: "record", action: "start", file }).then(loadRecordings);
});
$("btn-record-stop").addEventListener("click", () => {
  send({ cmd: "record", action: "stop" }).then(loadRecordings);
});

async function post(path, body) {
  const response = await fetch(path, {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  return [response, await response.json()];
}

async function send(request) {
  const entry = logLine(`→ ${JSON.stringify(request)}`, "");
  try {
    const [response, body] = await post("/api/command", request);
    const reply = body.reply || body;
    const ok = response.ok && reply.ok;
    const text = ok ? JSON.stringify(reply.result ?? {}) : `${reply.error.code}: ${reply.error.message}`;
    entry.after(logLine(`← ${ok ? "ok" : "refused"} ${text}`, ok ? "ok" : "refused"));
    if (ok && request.cmd === "set_gains") loadGains();
  } catch (error) {
    entry.after(logLine(`← no reply: ${error}`, "refused"));
  }
}

function logLine(text, kind) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  li.className = kind;
  const log = $("log");
  log.append(li);
  while (log.children.length > 100) log.firstChild.remove();
  log.scrollTop = log.scrollHeight;
  return li;
}

function motionOption(value, label, m) {
  const option = document.createElement("option");
  option.value = value;
  const verdict = m.feasible === false ? " — NOT FEASIBLE on this rig"
    : m.feasible == null ? " — checking" : "";
  option.textContent = `${label}${verdict}`;
  option.title = `${m.description || ""}\n${m.verdict || ""}`.trim();
  option.disabled = m.feasible === false;
  option.dataset.feasible = String(m.feasible);
  return option;
}

// The built-in motions, then the files of the daemon's motion directory, each with its
// check-motion verdict; one the rig cannot do is listed but cannot be chosen.
async function loadMotions() {
  view.motionsLoaded = true;
  try {
    const response = await fetch("/api/motions");
    const body = await response.json();
    const select = $("motion-select");
    const previous = select.value;
    const result = body.reply.result;
    view.motions = result.motions;
    view.motionFiles = result.files || [];
    const builtIn = document.createElement("optgroup");
    builtIn.label = "built-in";
    builtIn.append(...view.motions.map((m) =>
      motionOption(m.name, `${m.name} (${m.duration_s.toFixed(0)} s)`, m)));
    const files = document.createElement("optgroup");
    files.label = view.motionFiles.length ? `files in ${result.motion_dir}`
      : `no files in ${result.motion_dir ?? "the motion directory"}`;
    files.append(...view.motionFiles.map((f) => motionOption(f.name,
      `${f.name}${f.duration_s == null ? "" : ` (${f.duration_s.toFixed(0)} s)`}`, f)));
    select.replaceChildren(builtIn, files);
    const all = [...view.motions, ...view.motionFiles];
    const keep = all.find((m) => m.name === previous && m.feasible !== false);
    const first = view.motions.find((m) => m.feasible !== false);
    select.value = keep ? previous : first ? first.name : "";
    if (all.some((m) => m.feasible == null)) setTimeout(loadMotions, 2000);
    updateButtons();
  } catch (error) {
    view.motionsLoaded = false;
  }
}

// ---- the daemon's event log (kept by the console server, so it survives a reload) ------

async function loadEvents() {
  try {
    const response = await fetch("/api/events");
    if (!response.ok) return;
    const body = await response.json();
    $("events").replaceChildren();
    view.events = [];
    body.events.forEach(showEvent);
  } catch (error) { /* the WebSocket brings the next ones */ }
}

// Records are queued and shown once a frame: a stalled loop logs an overrun a tick, and a
// list item with a scroll per record (a forced layout each) starved the page at load 10.
function showEvent(record) {
  view.events.push(record);
  if (view.events.length > EVENTS_SHOWN) view.events.splice(0, view.events.length - EVENTS_SHOWN);
  requestFrame();
}

function flushEvents() {
  if (!view.events.length) return;
  const list = $("events");
  const items = view.events.map((record) => {
    const li = document.createElement("li");
    const when = record.ts ? new Date(record.ts * 1000 || record.ts).toLocaleTimeString() : "";
    const fields = Object.entries(record).filter(([k]) => !EVENT_SKIP.has(k))
      .map(([k, v]) => `${k}=${typeof v === "object" ? JSON.stringify(v) : v}`).join(" ");
    li.textContent = `${when} ${record.event} ${fields}`;
    li.className = record.level || "";
    return li;
  });
  view.events = [];
  list.append(...items);
  const extra = list.children.length - EVENTS_SHOWN;
  for (let i = 0; i < extra; i++) list.firstChild.remove();
  list.scrollTop = list.scrollHeight;
}

async function loadRecordings() {
  const response = await fetch("/api/recordings");
  if (!response.ok) return;
  const body = await response.json();
  $("recordings").replaceChildren(...body.recordings.map(recordingItem));
}

function recordingItem(recording) {
  const li = document.createElement("li");
  li.textContent = recording.file + " ";
  const button = document.createElement("button");
  button.textContent = recording.plots.length ? "replot" : "make plots";
  button.onclick = async () => {
    button.disabled = true;
    button.textContent = "plotting…";
    const [, result] = await post("/api/plot", { file: recording.file });
    if (!result.ok) logLine(`plot ${recording.file}: ${result.output || result.error.message}`, "refused");
    loadRecordings();
  };
  li.append(button);
  for (const name of recording.plots) {
    const a = document.createElement("a");
    const url = `/api/plot?file=${encodeURIComponent(recording.file)}&name=${encodeURIComponent(name)}`;
    a.href = url;
    a.target = "_blank";
    a.title = name;
    const img = document.createElement("img");
    img.src = url;
    img.alt = name;
    a.append(img);
    li.append(a);
  }
  return li;
}

// ---- stroke bars -----------------------------------------------------------------------

function showStrokeLimits(legs) {
  const box = $("strokes");
  if (!legs || box.children.length === legs.length) return;
  box.replaceChildren(...legs.map((leg) => {
    const row = document.createElement("div");
    row.className = "leg";
    const softPct = 50 * leg.soft_limit_m / leg.hard_limit_m;
    row.innerHTML = `<span>leg ${leg.leg}</span><div class="track" title="soft ±${
      (leg.soft_limit_m * 1e3).toFixed(0)} mm, hard ±${(leg.hard_limit_m * 1e3).toFixed(0)} mm">
      <div class="soft" style="left:${50 - softPct}%;right:${50 - softPct}%"></div>
      <div class="mid"></div><div class="pos"></div></div><span class="value"></span>`;
    row.dataset.hard = leg.hard_limit_m;
    return row;
  }));
  view.strokeBars = [...box.children].map((row) => ({
    hard: Number(row.dataset.hard), pos: row.querySelector(".pos"), value: row.querySelector(".value"),
  }));
}

function showStrokes(y_m) {
  const bars = view.strokeBars;
  for (let i = 0; i < bars.length && i < y_m.length; i++) {
    const { hard, pos, value } = bars[i];
    const left = `${Math.max(0, Math.min(100, 50 + 50 * y_m[i] / hard)).toFixed(1)}%`;
    if (pos.style.left !== left) pos.style.left = left;
    setText(value, `${(y_m[i] * 1e3).toFixed(1)} mm`);
  }
}

// ---- traces (uPlot) --------------------------------------------------------------------

const MM = (v) => v * 1e3;
const DEG = (v) => v * 180 / Math.PI;

function traceSpecs() {
  const specs = LEGS.map((n, i) => ({
    id: `leg${n}`, title: `leg ${n}: r, y_m (model), y (measured), mm`,
    series: [
      ["r", "#90a4ae", (row) => MM(row.r_m[i])],
      ["y_m", "#1e88e5", (row) => MM(row.ym_m[i])],
      ["y", "#d81b60", (row) => MM(row.y_m[i])],
    ],
  }));
  specs.push({
    id: "error", title: "error e = y_m − y per leg, mm",
    series: LEGS.map((n, i) => [`e${n}`, LEG_COLOURS[i], (row) => MM(row.ym_m[i] - row.y_m[i])]),
  });
  specs.push({
    id: "valve", title: "valve command per leg, V",
    series: LEGS.map((n, i) => [`u${n}`, LEG_COLOURS[i], (row) => row.u_v[i]]),
  });
  specs.push({
    id: "position", title: "pose: position, mm (z on the right axis)",
    series: ["x", "y", "z"].map((k, i) => [k, LEG_COLOURS[i], (row) => MM(row.pose[i]), i === 2 ? "z" : "mm"]),
  });
  specs.push({
    id: "orientation", title: "pose: roll, pitch, yaw, °",
    series: ["roll", "pitch", "yaw"].map((k, i) => [k, LEG_COLOURS[i + 3], (row) => DEG(row.pose[3 + i])]),
  });
  return specs;
}

// Adaptive parameters arrive as flat names (kc_v1 … kc_v6, or any the law adds): one chart
// per name without its leg number, one series per leg.
function adaptiveSpecs(row) {
  const groups = new Map();
  for (const key of Object.keys(row.adaptive || {}).sort()) {
    const base = key.replace(/_?\d+$/, "") || key;
    if (!groups.has(base)) groups.set(base, []);
    groups.get(base).push(key);
  }
  return [...groups].map(([base, keys]) => ({
    id: `adaptive-${base}`, title: `adaptive: ${base}`,
    series: keys.map((key, i) => [key, LEG_COLOURS[i % 6], (r) => (r.adaptive || {})[key] ?? null]),
  }));
}

// A flat or empty trace gets a small span around its value, not uPlot's 0–100.
function valueRange(u, min, max) {
  if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
  if (max - min < 1e-9) {
    const pad = Math.max(Math.abs(min) * 0.1, 1e-3);
    return [min - pad, max + pad];
  }
  const pad = 0.08 * (max - min);
  return [min - pad, max + pad];
}

// Wide enough for the longest tick label, the minus sign included ("−0.025" was clipped).
function axisWidth(u, values) {
  if (!values || !values.length) return 50;
  const longest = Math.max(...values.map((v) => String(v).length));
  return Math.max(50, 14 + 7.5 * longest);
}

// The charts' canvases are opaque (white under the plot): chromium without a GPU then
// composites them without blending and skips what lies under them.
function opaqueCanvases(make) {
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attributes) {
    return getContext.call(this, type, { ...attributes, alpha: false });
  };
  try { return make(); } finally { HTMLCanvasElement.prototype.getContext = getContext; }
}

function paintBackground(u) {
  u.ctx.fillStyle = "#fff";
  u.ctx.fillRect(0, 0, u.ctx.canvas.width, u.ctx.canvas.height);
}

function makeChart(spec) {
  const box = document.createElement("div");
  box.className = "chart";
  box.id = `chart-${spec.id}`;
  box.innerHTML = "<h3></h3>";
  box.firstChild.textContent = spec.title;
  $("charts").append(box);
  const scales = { x: { time: false }, mm: { range: valueRange } };
  const axes = [{}, { scale: "mm", size: axisWidth }];
  if (spec.series.some((s) => s[3] === "z")) {
    scales.z = { range: valueRange };
    axes.push({ scale: "z", side: 1, grid: { show: false }, size: axisWidth });
  }
  // Lines 1 px wide: chromium without a GPU strokes them 3-4 times faster than 1.5 px ones.
  // The time axis is a page of WINDOW_S + STEP_S seconds that moves on by STEP_S when the
  // newest row reaches its right edge: between those moves each frame draws only the new
  // rows' segments onto the chart (drawSegments), not the whole chart again.
  const options = {
    width: Math.max(320, box.clientWidth - 8), height: 170, scales, axes, legend: { live: false },
    cursor: { show: false },
    series: [{ label: "t, s" }, ...spec.series.map(([label, stroke, , scale]) => ({
      label, stroke, width: 1, scale: scale || "mm", points: { show: false },
    }))],
  };
  scales.x.range = () => view.x0 == null ? [0, WINDOW_S + STEP_S] : [view.x0, view.x0 + WINDOW_S + STEP_S];
  const data = [[], ...spec.series.map(() => [])];
  view.buffers[spec.id] = { spec, series: spec.series.map((s) => s[2]), data, drawn: 0, full: true };
  options.hooks = { drawClear: [paintBackground] };
  view.charts[spec.id] = opaqueCanvases(() => new uPlot(options, data, box));
  seen.observe(box);
}

// The names as they came in the last row that changed them: a row with the same names in the
// same order (every row of one law) costs a walk over them, no sort or join.
function sameKeys(object, keys) {
  let i = 0;
  for (const key in object) if (keys[i++] !== key) return false;
  return i === keys.length;
}

function ensureAdaptiveCharts(row) {
  const adaptive = row.adaptive || {};
  if (sameKeys(adaptive, view.adaptiveNames)) return;
  view.adaptiveNames = Object.keys(adaptive);
  const keys = [...view.adaptiveNames].sort().join(",");
  if (keys === view.adaptiveKeys) return;
  for (const id of Object.keys(view.charts).filter((id) => id.startsWith("adaptive-"))) {
    view.charts[id].destroy();
    $(`chart-${id}`).remove();
    delete view.charts[id];
    delete view.buffers[id];
  }
  view.adaptiveKeys = keys;
  adaptiveSpecs(row).forEach(makeChart);
}

function onTelemetry(rows) {
  const span = WINDOW_S + STEP_S;
  let moved = false;
  for (const row of rows) {
    ensureAdaptiveCharts(row);
    // a row before the page (another daemon, a restarted clock): the traces start again
    const back = view.x0 != null && row.t_s < view.x0;
    if (view.x0 == null || back || row.t_s > view.x0 + span) {
      view.x0 = back || view.x0 == null ? row.t_s : row.t_s - WINDOW_S;
      moved = true;
      for (const buffer of Object.values(view.buffers)) buffer.full = true;
    }
    for (const buffer of Object.values(view.buffers)) {
      const { series, data } = buffer;
      if (back) { data.forEach((column) => { column.length = 0; }); buffer.drawn = 0; }
      data[0].push(row.t_s);
      for (let i = 0; i < series.length; i++) data[i + 1].push(series[i](row));
    }
    view.rows += 1;
  }
  if (!rows.length) return;
  for (const buffer of Object.values(view.buffers)) {
    // trimmed when the page has moved (every 2 s), not per message: rows before it are not drawn
    const { data } = buffer, t = data[0];
    if (!moved && t.length <= MAX_POINTS) continue;
    let old = 0;
    while (old + 1 < t.length && t[old + 1] <= view.x0) old++;   // keep the one before the page
    old = Math.max(old, t.length - MAX_POINTS);
    if (old > 0) {
      data.forEach((column) => column.splice(0, old));
      buffer.drawn = Math.max(0, buffer.drawn - old);
    }
  }
  view.lastRow = rows[rows.length - 1];
  for (const id of Object.keys(view.charts)) view.stale.add(id);
  requestFrame();
}

// The segments from the last point drawn to the newest, stroked onto the chart's canvas as
// uPlot would (its colours, 1 px, on the pixel grid, inside the plotting area). False when
// a new point is outside the chart's scales: then the chart is drawn again, rescaled.
function drawSegments(chart, buffer) {
  const { data } = buffer, t = data[0], n = t.length;
  const from = Math.max(0, buffer.drawn - 1);
  if (n - from < 2) { buffer.drawn = n; return true; }
  for (let i = 1; i < chart.series.length; i++) {
    const scale = chart.scales[chart.series[i].scale], column = data[i];
    for (let k = buffer.drawn; k < n; k++) {
      const v = column[k];
      if (v != null && Number.isFinite(v) && (v < scale.min || v > scale.max)) return false;
    }
  }
  const ctx = chart.ctx, box = chart.bbox;
  ctx.save();
  ctx.beginPath();
  ctx.rect(box.left, box.top, box.width, box.height);
  ctx.clip();
  ctx.lineWidth = chart.series[1].width * (chart.pxRatio ?? devicePixelRatio);
  ctx.lineJoin = "round";
  const offset = (ctx.lineWidth % 2) / 2;
  const xs = [];
  for (let k = from; k < n; k++) xs.push(Math.round(chart.valToPos(t[k], "x", true)) + offset);
  for (let i = 1; i < chart.series.length; i++) {
    const series = chart.series[i], column = data[i];
    if (!series.show) continue;
    ctx.beginPath();
    let pen = false;
    for (let k = from; k < n; k++) {
      const v = column[k];
      if (v == null || !Number.isFinite(v)) { pen = false; continue; }
      const x = xs[k - from], y = Math.round(chart.valToPos(v, series.scale, true)) + offset;
      if (pen) ctx.lineTo(x, y); else { ctx.moveTo(x, y); pen = true; }
    }
    ctx.strokeStyle = series._stroke ?? series.stroke(chart, i);
    ctx.stroke();
  }
  ctx.restore();
  buffer.drawn = n;
  view.segments += 1;
  return true;
}

// Drawn in the browser's animation frames, DRAW_HZ of them a second on average (telemetry
// comes at 60 Hz, so most frames have new rows: at 30 Hz, one a frame, the page drew 27-29
// frames a second), only what is on screen and has new rows. A frame is never drawn that
// the browser will not show, so a starved page (2-core machine at load 12) draws fewer
// frames but never queues work behind them (drawing outside animation frames left it
// answering a click after a minute), and after a stall it does not draw the missed ones.
function requestFrame() {
  if (view.framePending) return;
  view.framePending = true;
  requestAnimationFrame(frame);
}

function frame(nowMs) {
  view.framePending = false;
  view.animationFrames += 1;
  flushEvents();
  // an animation frame with new rows for a chart on screen: a chance to draw (for the test)
  if ([...view.stale].some((id) => view.visible.has(id))) view.chances += 1;
  if (nowMs < view.nextDrawMs) { requestFrame(); return; }
  const start = performance.now();
  let drawn = 0;
  for (const id of view.stale) {
    if (!view.visible.has(id)) continue;   // drawn when scrolled into view
    const chart = view.charts[id], buffer = view.buffers[id];
    if (buffer.full || !drawSegments(chart, buffer)) {
      chart.batch(() => chart.setData(buffer.data));
      buffer.full = false;
      buffer.drawn = buffer.data[0].length;
      view.redraws += 1;
    }
    view.stale.delete(id);
    drawn += 1;
  }
  if (nowMs - view.strokesMs >= STROKES_MS && (view.lastRow || view.panelsDue)) {
    view.strokesMs = nowMs;
    if (view.lastRow) showStrokes(view.lastRow.y_m);
    view.lastRow = null;
    if (view.panelsDue && view.status && nowMs - view.panelsMs >= PANELS_MS) {
      view.panelsMs = nowMs;
      view.panelsDue = false;
      showPanels(view.status);
    }
  }
  if (!drawn) return;
  // the next slot one period on, or half a period from now after a stall (no catching up)
  view.nextDrawMs = Math.max(view.nextDrawMs + FRAME_MS, nowMs - FRAME_MS / 2);
  view.frames += 1;
  view.drawMs += performance.now() - start;
}

// A chart off screen is not drawn, and its canvas is hidden: chromium otherwise hands every
// canvas of the page to its compositor each frame, drawn or not (7 adaptive charts below the
// fold: 16 canvas copies a frame instead of 10).
const seen = new IntersectionObserver((entries) => {
  for (const entry of entries) {
    const id = entry.target.id.replace(/^chart-/, "");
    if (entry.isIntersecting) view.visible.add(id);
    else view.visible.delete(id);
    const canvas = entry.target.querySelector("canvas");
    if (canvas) canvas.style.visibility = entry.isIntersecting ? "" : "hidden";
    if (view.buffers[id]) { view.buffers[id].full = true; view.stale.add(id); }
  }
  requestFrame();
});

traceSpecs().forEach(makeChart);
connect();
loadRecordings();
loadEvents();
