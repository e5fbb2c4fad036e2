// roompose operator page: live map (active room + poses over the WebSocket), rooms, surveys.
"use strict";

const API = "/api/v1";
const $ = (id) => document.getElementById(id);
const state = {
  sensors: [], sensor: null, roomRef: null, room: null, poses: {}, trail: [],
  count: 0, ws: null, survey: null,
};

function token() { return localStorage.getItem("roompose.token") || ""; }
$("token").value = token();
$("token").addEventListener("change", () => {
  localStorage.setItem("roompose.token", $("token").value.trim());
  connect();
});

function say(text, ok) {
  const m = $("message");
  m.textContent = text || "";
  m.className = ok ? "ok" : "";
}

async function call(method, path, body, raw) {
  const headers = {};
  if (token()) headers.Authorization = "Bearer " + token();
  let payload;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = raw ? body : JSON.stringify(body);
  }
  const r = await fetch(API + path, { method, headers, body: payload });
  const text = await r.text();
  const data = text ? JSON.parse(text) : null;
  if (!r.ok) {
    const why = data && data.detail ? data.detail : r.statusText;
    throw new Error(`${r.status} ${why}${data && data.path ? " at " + data.path : ""}`);
  }
  return data;
}

// ---------------------------------------------------------------- sensors, rooms
async function refreshSensors() {
  state.sensors = await call("GET", "/sensors");
  const sel = $("sensor");
  const keep = state.sensor;
  sel.innerHTML = "";
  for (const s of state.sensors) sel.add(new Option(s.id, s.id));
  state.sensor = state.sensors.some((s) => s.id === keep) ? keep : (state.sensors[0] || {}).id || null;
  if (state.sensor) sel.value = state.sensor;
  renderSensors();
  const cur = state.sensors.find((s) => s.id === state.sensor);
  const ref = cur ? cur.active_room : null;
  if (ref !== state.roomRef) {
    state.roomRef = ref;
    state.room = null;
    state.trail = [];
    if (ref) {
      const [id, ver] = ref.split("@");
      const r = await call("GET", `/rooms/${encodeURIComponent(id)}?version=${ver}`);
      state.room = r.document;
    }
  }
}

function fmt(v, n) { return v === null || v === undefined ? "—" : Number(v).toFixed(n); }

function renderSensors() {
  const body = $("sensors").querySelector("tbody");
  body.innerHTML = "";
  for (const s of state.sensors) {
    const p = state.poses[s.id] || {};
    const tr = document.createElement("tr");
    for (const v of [s.id, s.connected ? "up" : "down", s.active_room || "—", p.status || s.status || "—",
                     fmt(p.x, 3), fmt(p.y, 3), fmt(p.theta, 3)]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

async function refreshRooms() {
  const rooms = await call("GET", "/rooms");
  const sel = $("room-select");
  const keep = sel.value;
  sel.innerHTML = "";
  for (const r of rooms) sel.add(new Option(`${r.id}@${r.version} (${r.source})`, `${r.id}@${r.version}`));
  if (keep) sel.value = keep;
}

// ---------------------------------------------------------------- map
function bounds() {
  const pts = [];
  if (state.room) {
    for (const w of state.room.walls || []) pts.push(...(Array.isArray(w) ? w : w.polyline));
    for (const p of state.room.points || []) pts.push(p);
  }
  for (const p of state.trail) pts.push(p);
  if (!pts.length) return [-5, -5, 5, 5];
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const p of pts) { x0 = Math.min(x0, p[0]); y0 = Math.min(y0, p[1]); x1 = Math.max(x1, p[0]); y1 = Math.max(y1, p[1]); }
  return [x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5];
}

function draw() {
  const c = $("map");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const [x0, y0, x1, y1] = bounds();
  const s = Math.min(c.width / (x1 - x0), c.height / (y1 - y0));
  // Room frame (x right, y up) to canvas (y down).
  const X = (x) => (x - x0) * s;
  const Y = (y) => c.height - (y - y0) * s;
  if (state.room) {
    g.strokeStyle = "#1d2330"; g.lineWidth = 2;
    for (const w of state.room.walls || []) {
      const poly = Array.isArray(w) ? w : w.polyline;
      g.beginPath();
      poly.forEach((p, i) => (i ? g.lineTo(X(p[0]), Y(p[1])) : g.moveTo(X(p[0]), Y(p[1]))));
      if (Array.isArray(w)) g.closePath();
      g.stroke();
    }
    g.fillStyle = "#7a8499";
    for (const p of state.room.points || []) g.fillRect(X(p[0]) - 1, Y(p[1]) - 1, 2, 2);
    g.fillStyle = "#d08a00";
    for (const lm of state.room.landmarks || []) { g.beginPath(); g.arc(X(lm.x), Y(lm.y), 4, 0, 7); g.fill(); }
  }
  g.strokeStyle = "rgba(46,109,180,.45)"; g.lineWidth = 1.5; g.beginPath();
  state.trail.forEach((p, i) => (i ? g.lineTo(X(p[0]), Y(p[1])) : g.moveTo(X(p[0]), Y(p[1]))));
  g.stroke();
  for (const [id, p] of Object.entries(state.poses)) {
    if (p.x === null || p.x === undefined) continue;
    const mine = id === state.sensor;
    g.fillStyle = mine ? (p.status === "tracking" ? "#2e6db4" : "#b3423a") : "#9aa3b5";
    g.beginPath(); g.arc(X(p.x), Y(p.y), 7, 0, 7); g.fill();
    g.strokeStyle = g.fillStyle; g.lineWidth = 3; g.beginPath();
    g.moveTo(X(p.x), Y(p.y));
    g.lineTo(X(p.x + 0.6 * Math.cos(p.theta)), Y(p.y + 0.6 * Math.sin(p.theta)));
    g.stroke();
  }
  document.body.dataset.drawn = String(state.count);
}

// ---------------------------------------------------------------- live poses
function connect() {
  if (state.ws) { state.ws.onclose = null; state.ws.close(); }
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = token() ? `?token=${encodeURIComponent(token())}` : "";
  const ws = new WebSocket(`${proto}://${location.host}${API}/ws/poses${q}`);
  state.ws = ws;
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "badge on"; };
  ws.onclose = () => {
    $("conn").textContent = "offline"; $("conn").className = "badge off";
    setTimeout(connect, 1500);
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    state.poses[m.sensor] = m;
    state.count += 1;
    if (m.sensor === state.sensor && m.x !== null) {
      state.trail.push([m.x, m.y]);
      if (state.trail.length > 400) state.trail.shift();
      $("pose-text").textContent =
        `${m.sensor} ${m.status} x=${fmt(m.x, 3)} y=${fmt(m.y, 3)} θ=${fmt(m.theta, 3)} q=${fmt(m.quality, 2)} ${m.room_id || ""}`;
    }
    $("pose-count").textContent = String(state.count);
    if (document.hidden) draw();
  };
}

function frame() { draw(); requestAnimationFrame(frame); }

// ---------------------------------------------------------------- controls
function act(fn) {
  return async () => {
    try { await fn(); } catch (e) { say(e.message); }
  };
}

$("sensor").addEventListener("change", act(async () => {
  state.sensor = $("sensor").value; state.trail = []; state.roomRef = undefined;
  await refreshSensors();
}));

$("upload").addEventListener("click", act(async () => {
  const f = $("room-file").files[0];
  if (!f) throw new Error("choose a room document first");
  const r = await call("POST", "/rooms", await f.text(), true);
  say(`stored ${r.id}@${r.version}`, true);
  await refreshRooms();
}));

$("activate").addEventListener("click", act(async () => {
  if (!state.sensor) throw new Error("no sensor");
  const r = await call("PUT", `/sensors/${encodeURIComponent(state.sensor)}/room`, { room_id: $("room-select").value });
  say(`${state.sensor} now localizes in ${r.room_id}`, true);
  await refreshSensors();
}));

$("delete-room").addEventListener("click", act(async () => {
  const ref = $("room-select").value;
  if (!ref) return;
  await call("DELETE", `/rooms/${encodeURIComponent(ref.split("@")[0])}`);
  say(`deleted ${ref}`, true);
  await refreshRooms();
}));

$("set-pose").addEventListener("click", act(async () => {
  const body = { x: Number($("ip-x").value), y: Number($("ip-y").value), theta: Number($("ip-t").value) };
  await call("POST", `/sensors/${encodeURIComponent(state.sensor)}/initial-pose`, body);
  say("initial pose sent", true);
}));

function showSurvey(s) {
  state.survey = s;
  $("survey-state").textContent = s
    ? `${s.id} ${s.state} frames=${s.frames} coverage=${fmt(s.coverage * 100, 0)}% build=${fmt(s.progress * 100, 0)}%` +
      (s.room_id ? ` → ${s.room_id}` : "") + (s.error ? ` (${s.error})` : "")
    : "no survey";
  const live = s && (s.state === "recording" || s.state === "building");
  $("survey-finish").disabled = !(s && s.state === "recording");
  $("survey-cancel").disabled = !live;
}

$("survey-start").addEventListener("click", act(async () => {
  const name = $("survey-name").value.trim();
  if (!name) throw new Error("name the new room first");
  showSurvey(await call("POST", "/surveys", { sensor: state.sensor, name }));
}));
$("survey-finish").addEventListener("click", act(async () => {
  showSurvey(await call("POST", `/surveys/${state.survey.id}/finish`));
}));
$("survey-cancel").addEventListener("click", act(async () => {
  showSurvey(await call("POST", `/surveys/${state.survey.id}/cancel`));
}));

async function poll() {
  try {
    await refreshSensors();
    if (state.survey && (state.survey.state === "recording" || state.survey.state === "building")) {
      showSurvey(await call("GET", `/surveys/${state.survey.id}`));
      if (state.survey.state === "done") await refreshRooms();
    }
  } catch (e) { say(e.message); }
  setTimeout(poll, 1000);
}

connect();
act(refreshRooms)();
poll();
requestAnimationFrame(frame);
