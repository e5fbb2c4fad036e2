// roompose operator page: live map (active room + poses over the WebSocket), rooms, surveys.
"use strict";

const API = "/api/v1";
const $ = (id) => document.getElementById(id);
const state = {
  sensors: [], sensor: null, roomRef: null, room: null, poses: {}, trail: [],
  count: 0, ws: null, survey: null, rooms: [], scan: null,
  // the shown survey's drive path, and its built room while the sensor has no room to draw
  coverage: null, preview: null,
  // pan / zoom of the map (canvas pixels); reset by double-click
  view: { zoom: 1, panX: 0, panY: 0 },
};
const DEG = 180 / Math.PI;
const SCAN_COLOUR = "#d6336c";
// The latest scan is fetched for the chosen sensor only, this often at most (it changes
// once per pose, 8 Hz); the service keeps scans only for sensors someone asks for.
const SCAN_POLL_MS = 250;
const DRIVE_COLOUR = "#2f9e44";
const RESULT_COLOUR = "#8ccf7e";
const STATUS_COLOUR = {
  tracking: "#2e6db4", coasting: "#c9a227", relocalizing: "#d9731a", initializing: "#d9731a",
  lost: "#b3423a", stale: "#b3423a",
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
  // The prompt is also the error, so a caller that shows the error keeps asking for the token.
  if (r.status === 401) throw new Error(needToken());
  if (!r.ok) {
    const why = data && data.detail ? data.detail : r.statusText;
    throw new Error(`${r.status} ${why}${data && data.path ? " at " + data.path : ""}`);
  }
  return data;
}

// The service has tokens configured and ours is missing or wrong: ask for one, plainly.
function needToken() {
  $("conn").textContent = "token needed"; $("conn").className = "badge auth";
  const text = token() ? "the token was refused: paste a valid one in the token field"
                       : "this service needs a token: paste it in the token field (top right)";
  say(text);
  $("token").focus();
  return text;
}

// ---------------------------------------------------------------- sensors, rooms
async function refreshSensors() {
  state.sensors = await call("GET", "/sensors");
  state.dirty = true;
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
    // Swap room, reference and trail together once the new room has arrived: no frame is
    // drawn with the reference of one room over another (or over none), and a fetch that
    // fails leaves the reference unchanged, so the next poll asks again.
    const sensor = state.sensor;
    const room = ref ? await call("GET", `/rooms/${encodeURIComponent(ref)}/document`) : null;
    if (state.sensor !== sensor) return; // the operator chose another sensor meanwhile
    state.roomRef = ref; state.room = room; state.trail = [];
    showActiveRoom();
  }
}

// The active room of the chosen sensor, and the drop-down pointing at it.
function showActiveRoom() {
  $("active-room").textContent = `active for ${state.sensor || "—"}: ${state.roomRef || "none"}`;
  const sel = $("room-select");
  for (const o of sel.options) o.textContent = o.dataset.label + (o.value === state.roomRef ? " — active" : "");
  if (state.roomRef && [...sel.options].some((o) => o.value === state.roomRef)) sel.value = state.roomRef;
}

function fmt(v, n) { return v === null || v === undefined ? "—" : Number(v).toFixed(n); }

// Rendered from the same pose the map draws (in draw()), so table and map never disagree.
function renderSensors() {
  const body = $("sensors").querySelector("tbody");
  body.innerHTML = "";
  for (const s of state.sensors) {
    const p = state.poses[s.id] || {};
    const status = p.status || s.status || "—";
    const tr = document.createElement("tr");
    tr.dataset.sensor = s.id;
    tr.dataset.seq = p.seq === undefined ? "" : String(p.seq);
    const cells = [s.id, s.connected ? "up" : "down", s.active_room || "—", status, fmt(p.quality, 2),
                   fmt(p.x, 3), fmt(p.y, 3), p.theta === null || p.theta === undefined ? "—" : fmt(p.theta * DEG, 1)];
    cells.forEach((v, i) => {
      const td = document.createElement("td");
      td.textContent = v;
      if (i === 3 && STATUS_COLOUR[status]) { td.className = "status"; td.style.background = STATUS_COLOUR[status]; }
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
}

async function refreshRooms() {
  const rooms = await call("GET", "/rooms");
  const sel = $("room-select");
  const keep = sel.value;
  sel.innerHTML = "";
  for (const r of rooms) {
    const o = new Option("", `${r.id}@${r.version}`);
    o.dataset.label = `${r.id}@${r.version} (${r.source})`;
    sel.add(o);
  }
  if (keep) sel.value = keep;
  showActiveRoom();
}

// ---------------------------------------------------------------- map
function bounds() {
  const pts = [];
  if (state.room) {
    for (const w of state.room.walls || []) pts.push(...(Array.isArray(w) ? w : w.polyline));
    for (const p of state.room.points || []) pts.push(p);
  }
  else if (state.preview) {
    for (const p of state.preview.doc.points || []) pts.push(p);
    for (const p of state.coverage ? state.coverage.drive : []) pts.push(p);
  }
  for (const p of state.trail) pts.push(p);
  if (!pts.length) return [-5, -5, 5, 5];
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const p of pts) { x0 = Math.min(x0, p[0]); y0 = Math.min(y0, p[1]); x1 = Math.max(x1, p[0]); y1 = Math.max(y1, p[1]); }
  return [x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5];
}

// A "nice" grid step (1, 2 or 5 x 10^k m) about 80 px apart at scale s (px per m).
function niceStep(s) {
  const raw = 80 / s;
  const k = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * k).find((v) => v >= raw) || 10 * k;
}

function label(v) { return Math.abs(v) < 1e-9 ? "0" : (Math.abs(v) >= 1 ? v.toFixed(0) : v.toPrecision(1)); }

function draw() {
  const c = $("map");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const [x0, y0, x1, y1] = bounds();
  const v = state.view;
  const s = Math.min(c.width / (x1 - x0), c.height / (y1 - y0)) * v.zoom;
  // Room frame (x right, y up) to canvas (y down), then the operator's pan.
  const X = (x) => (x - x0) * s + v.panX;
  const Y = (y) => c.height - (y - y0) * s + v.panY;
  const IX = (px) => (px - v.panX) / s + x0;
  const IY = (py) => (c.height - py + v.panY) / s + y0;
  // Grid and axes in metres.
  const step = niceStep(s);
  const [gx0, gx1, gy0, gy1] = [IX(0), IX(c.width), IY(c.height), IY(0)];
  g.lineWidth = 1; g.font = "11px system-ui, sans-serif"; g.fillStyle = "#7a8499";
  for (let gx = Math.ceil(gx0 / step) * step; gx <= gx1; gx += step) {
    g.strokeStyle = Math.abs(gx) < step / 2 ? "#8b93a6" : "#e6e9ef";
    g.beginPath(); g.moveTo(X(gx), 0); g.lineTo(X(gx), c.height); g.stroke();
    g.fillText(label(gx), X(gx) + 2, c.height - 4);
  }
  for (let gy = Math.ceil(gy0 / step) * step; gy <= gy1; gy += step) {
    g.strokeStyle = Math.abs(gy) < step / 2 ? "#8b93a6" : "#e6e9ef";
    g.beginPath(); g.moveTo(0, Y(gy)); g.lineTo(c.width, Y(gy)); g.stroke();
    g.fillText(label(gy), 2, Y(gy) - 2);
  }
  g.fillStyle = "#1d2330"; g.font = "bold 12px system-ui, sans-serif";
  g.fillText("x →", c.width - 34, Y(0) - 4);
  g.fillText("↑ y", X(0) + 4, 14);
  // The chosen sensor's latest scan, only in the room it was localized in; under the walls,
  // so a scan that fits shows as a halo around them and the walls stay visible.
  const scan = state.scan && state.scan.sensor === state.sensor && state.scan.room_id === state.roomRef
    ? state.scan : null;
  if (scan) {
    g.fillStyle = SCAN_COLOUR;
    for (const q of scan.points) g.fillRect(X(q[0]) - 1.5, Y(q[1]) - 1.5, 3, 3);
  }
  // A finished survey's room, while the sensor has none: what the survey saw.
  const preview = !state.room && state.preview ? state.preview : null;
  if (preview) {
    g.fillStyle = RESULT_COLOUR;
    for (const q of preview.doc.points || []) g.fillRect(X(q[0]) - 1, Y(q[1]) - 1, 2, 2);
  }
  // Where the shown survey drove, in the frame the map is drawn in (else not at all).
  const cov = state.coverage;
  const frameRef = state.room ? state.roomRef : (preview ? preview.ref : null);
  const drive = cov && frameRef && cov.room_id === frameRef ? cov.drive : [];
  if (drive.length) {
    g.strokeStyle = DRIVE_COLOUR; g.lineWidth = 3; g.lineJoin = "round"; g.beginPath();
    drive.forEach((q, i) => (i ? g.lineTo(X(q[0]), Y(q[1])) : g.moveTo(X(q[0]), Y(q[1]))));
    g.stroke();
  }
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
  let ellipse = false, posesDrawn = 0;
  for (const [id, p] of Object.entries(state.poses)) {
    if (p.x === null || p.x === undefined) continue;
    // A pose is a position in its own room: drawn only over that room.
    if (frameRef && p.room_id !== frameRef) continue;
    posesDrawn += 1;
    const mine = id === state.sensor;
    const colour = mine ? (STATUS_COLOUR[p.status] || "#b3423a") : "#9aa3b5";
    const cov = p.covariance;
    if (mine && cov && cov[0] && Number.isFinite(cov[0][0])) {
      // 2σ ellipse of the x/y block: eigen-decomposition of [[a, b], [b, d]].
      const a = cov[0][0], b = 0.5 * (cov[0][1] + cov[1][0]), d = cov[1][1];
      const m = 0.5 * (a + d), r = Math.hypot(0.5 * (a - d), b);
      const l1 = Math.max(m + r, 0), l2 = Math.max(m - r, 0);
      const ang = 0.5 * Math.atan2(2 * b, a - d);
      // at least 3 px, so a tight fix still shows that there is an ellipse
      const rx = Math.max(2 * Math.sqrt(l1) * s, 3), ry = Math.max(2 * Math.sqrt(l2) * s, 3);
      g.strokeStyle = "#7fa7dc"; g.lineWidth = 1.5; g.beginPath();
      g.ellipse(X(p.x), Y(p.y), rx, ry, -ang, 0, 2 * Math.PI); g.stroke();
      ellipse = true;
    }
    // Heading first, then the disc over it: the disc's centre pixel is then exactly the
    // status colour (an antialiased line end blended over it shifted it by one).
    g.strokeStyle = colour; g.lineWidth = 3; g.beginPath();
    g.moveTo(X(p.x), Y(p.y));
    g.lineTo(X(p.x + 0.6 * Math.cos(p.theta)), Y(p.y + 0.6 * Math.sin(p.theta)));
    g.stroke();
    g.fillStyle = colour;
    g.beginPath(); g.arc(X(p.x), Y(p.y), 7, 0, 7); g.fill();
  }
  // Scale bar, bottom right (the fitted room leaves its margin there).
  const bar = step * s;
  const bx = c.width - bar - 24;
  g.fillStyle = "rgba(255,255,255,.85)"; g.fillRect(bx - 8, c.height - 44, bar + 16, 28);
  g.strokeStyle = "#1d2330"; g.lineWidth = 3; g.beginPath();
  g.moveTo(bx, c.height - 22); g.lineTo(bx + bar, c.height - 22); g.stroke();
  g.fillStyle = "#1d2330"; g.font = "12px system-ui, sans-serif";
  g.fillText(`${label(step)} m`, bx, c.height - 28);
  $("grid-step").textContent = `${label(step)} m`;
  const p = state.poses[state.sensor];
  // The table and the text follow the pose just drawn (only when something changed).
  if (state.dirty) { renderSensors(); state.dirty = false; }
  $("pose-text").textContent = p
    ? `${p.sensor} ${p.status} x=${fmt(p.x, 3)} m y=${fmt(p.y, 3)} m θ=${p.theta === null ? "—" : fmt(p.theta * DEG, 1)}° q=${fmt(p.quality, 2)} ${p.room_id || ""}`
    : "—";
  const ds = document.body.dataset;
  ds.drawn = String(state.count); ds.gridStep = String(step); ds.zoom = String(v.zoom);
  ds.ellipse = ellipse ? "1" : "0"; ds.seq = p && p.seq !== undefined ? String(p.seq) : "";
  ds.scanPoints = scan ? String(scan.points.length) : "0"; ds.scanSeq = scan ? String(scan.seq) : "";
  ds.surveyDrive = String(drive.length); ds.posesDrawn = String(posesDrawn); ds.preview = preview ? preview.ref : "";
  ds.room = state.room ? state.roomRef : "";
}

// Pan (drag) and zoom (wheel, about the cursor); double-click fits the room again.
(() => {
  const c = $("map");
  let drag = null;
  const px = (ev) => {
    const r = c.getBoundingClientRect();
    return [(ev.clientX - r.left) * c.width / r.width, (ev.clientY - r.top) * c.height / r.height];
  };
  c.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [mx, my] = px(ev);
    const f = Math.exp(-ev.deltaY * 0.0015);
    const v = state.view;
    const z = Math.min(50, Math.max(0.2, v.zoom * f));
    const k = z / v.zoom;
    // keep the point under the cursor in place: canvas y grows down from the bottom origin
    v.panX = mx - (mx - v.panX) * k;
    v.panY = (my - c.height) - ((my - c.height) - v.panY) * k;
    v.zoom = z;
  }, { passive: false });
  c.addEventListener("pointerdown", (ev) => { drag = px(ev); c.setPointerCapture(ev.pointerId); });
  c.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    const [mx, my] = px(ev);
    state.view.panX += mx - drag[0]; state.view.panY += my - drag[1];
    drag = [mx, my];
  });
  c.addEventListener("pointerup", () => { drag = null; });
  c.addEventListener("dblclick", () => { state.view = { zoom: 1, panX: 0, panY: 0 }; });
})();

// ---------------------------------------------------------------- live poses
function connect() {
  if (state.ws) { state.ws.onclose = null; state.ws.close(); }
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = token() ? `?token=${encodeURIComponent(token())}` : "";
  const ws = new WebSocket(`${proto}://${location.host}${API}/ws/poses${q}`);
  state.ws = ws;
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "badge on"; };
  ws.onclose = (ev) => {
    if (ev.code === 4401) { needToken(); setTimeout(connect, 5000); return; }
    $("conn").textContent = "offline"; $("conn").className = "badge off";
    setTimeout(connect, 1500);
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    state.poses[m.sensor] = m;
    state.count += 1;
    state.dirty = true;
    if (m.sensor === state.sensor && m.x !== null) {
      state.trail.push([m.x, m.y]);
      if (state.trail.length > 400) state.trail.shift();
    }
    $("pose-count").textContent = String(state.count);
    // The chosen sensor's pose is drawn at once, so the map, the table and the text always
    // show the newest pose together (animation frames also redraw for pan and zoom).
    if (document.hidden || m.sensor === state.sensor) draw();
  };
}

function frame() { draw(); requestAnimationFrame(frame); }

async function pollScan() {
  try {
    if (state.sensor && state.roomRef && !document.hidden) {
      state.scan = await call("GET", `/sensors/${encodeURIComponent(state.sensor)}/scan?max_points=1440`);
    } else {
      state.scan = null;
    }
  } catch (e) {
    state.scan = null; // 404 while the sensor has no positioned pose: nothing to draw
  }
  setTimeout(pollScan, SCAN_POLL_MS);
}

// ---------------------------------------------------------------- controls
function act(fn) {
  return async () => {
    try { await fn(); } catch (e) { say(e.message); }
  };
}

$("sensor").addEventListener("change", act(async () => {
  state.sensor = $("sensor").value; state.trail = []; state.roomRef = undefined; state.room = null;
  showSurvey(null); state.coverage = null; state.preview = null;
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
  await call("DELETE", `/rooms/${encodeURIComponent(ref)}`);
  say(`deleted ${ref}`, true);
  await refreshRooms();
}));

$("set-pose").addEventListener("click", act(async () => {
  const body = { x: Number($("ip-x").value), y: Number($("ip-y").value), theta: Number($("ip-t").value) / DEG };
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

// The shown survey's drive; once it is built, its room as a preview if the sensor has none.
async function refreshCoverage() {
  const s = state.survey;
  if (!s || s.sensor !== state.sensor) { state.coverage = null; state.preview = null; return; }
  state.coverage = await call("GET", `/surveys/${encodeURIComponent(s.id)}/coverage`);
  const ref = state.coverage.result;
  if (ref && ![...$("room-select").options].some((o) => o.value === ref)) await refreshRooms();
  if (ref && !state.roomRef && (!state.preview || state.preview.ref !== ref)) {
    state.preview = { ref, doc: await call("GET", `/rooms/${encodeURIComponent(ref)}/document`) };
  } else if (!ref || state.roomRef) {
    state.preview = null;
  }
}

async function poll() {
  try {
    await refreshSensors();
    if (state.survey && (state.survey.state === "recording" || state.survey.state === "building")) {
      showSurvey(await call("GET", `/surveys/${state.survey.id}`));
      if (state.survey.state === "done") await refreshRooms();
    } else if (state.sensor) {
      // The sensor's newest survey, also one started elsewhere (another tab, the REST API).
      const newest = await call("GET", `/surveys?sensor=${encodeURIComponent(state.sensor)}&limit=1`);
      if (newest.length) showSurvey(newest[0]);
    }
    await refreshCoverage();
  } catch (e) { say(e.message); }
  setTimeout(poll, 1000);
}

connect();
act(refreshRooms)();
poll();
pollScan();
requestAnimationFrame(frame);
