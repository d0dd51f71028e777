// The HMI page: draws the server's View frames, sends the person's commands and instructions.
// The server only ever sends what the communication level shows (services/hmi/view.py), so this
// page hides nothing itself: a layer is drawn when its data is in the frame. The instruction tools
// and their legend come from the server too (the "config" message's kinds): no kind is named here.
"use strict";

const CLICK_RADIUS = 1.5;   // m: a click without a drag places this radius (or the kind's smallest)
const DRAG_THRESHOLD = 0.2; // m: less than this is a click
const CLOSE_PX = 12;        // a corner placed this near the first one closes the area (a tap on a touch screen)
const MAX_CORNERS = 64;     // what the contract takes (common.contract.messages.MAX_POLYGON_POINTS)
const DEADZONE = 0.15;      // gamepad stick
const ZERO_REPEATS = 3;     // a stop is sent a few times: one lost message must not leave the avatar walking

const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const $ = (id) => document.getElementById(id);

const state = {
  ws: null, map: null, mapImage: null, cells: null, frame: null, config: { teleop_hz: 20, max_speed: 1.0 },
  keys: new Set(), zerosLeft: 0, tool: null, drag: null, corners: [], frames: 0, estop: false, pickPartner: false, kinds: {},
  redraw: null, // the id of the proposal whose part the person is redrawing (an area being drawn answers it)
};
const PROPOSAL_COLOUR = "#cc79a7"; // Okabe–Ito reddish purple: not an instruction kind's colour
window.srs = state; // for tests and the curious: the last frame, the map, counters

// How each instruction kind looks (services/hmi/view.py kind_catalogue); unknown kinds are grey.
function kindColour(kind) { return (state.kinds[kind] || { colour: "#888888" }).colour; }
function kindLabel(kind) { return (state.kinds[kind] || { label: kind }).label; }

// --- geometry: map metres <-> canvas pixels (map y up, canvas y down) ---------------------------------
function toCanvas(x, y) {
  const m = state.map;
  return [(x - m.origin[0]) / m.resolution * m.scale, (m.height_px - (y - m.origin[1]) / m.resolution) * m.scale];
}
function toWorld(px, py) {
  const m = state.map;
  return [px / m.scale * m.resolution + m.origin[0], (m.height_px - py / m.scale) * m.resolution + m.origin[1]];
}
function metres(r) { return r / state.map.resolution * state.map.scale; }

function unpackBits(b64, n) {
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const out = new Uint8Array(n);
  for (let i = 0; i < n; i++) out[i] = (bytes[i >> 3] >> (7 - (i & 7))) & 1;
  return out;
}

// Two bits a cell, four cells a byte (cell 4j in the top bits): services/hmi/view.py pack_levels.
function unpackLevels(b64, n) {
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const out = new Uint8Array(n);
  for (let i = 0; i < n; i++) out[i] = (bytes[i >> 2] >> (6 - 2 * (i & 3))) & 3;
  return out;
}

// --- the map and the cell layer -----------------------------------------------------------------------------
function onMap(m) {
  const fit = Math.min(900 / m.width_px, 700 / m.height_px);
  m.scale = fit;
  canvas.width = Math.round(m.width_px * fit);
  canvas.height = Math.round(m.height_px * fit);
  state.map = m;
  const [ny, nx] = m.cells.shape;
  const explorable = unpackBits(m.cells.explorable, ny * nx);
  const flat = [];
  explorable.forEach((v, i) => { if (v) flat.push(i); });
  const layer = document.createElement("canvas");
  layer.width = nx; layer.height = ny;
  state.cells = { flat, nx, ny, layer, n: m.cells.n };
  const image = new Image();
  image.onload = () => { state.mapImage = image; canvas.dataset.loaded = "1"; draw(); };
  image.src = "data:image/png;base64," + m.png;
  const origin = $("origin");
  origin.innerHTML = "";
  for (const name of Object.keys(m.origins).sort()) origin.add(new Option(name, name));
}

function paintCells(b64, rgba) {
  paintValues(unpackBits(b64, state.cells.n), () => rgba);
}

// Cells shaded by value (0 is left transparent): colourOf(value) gives the RGBA.
function paintValues(values, colourOf) {
  const c = state.cells;
  const lctx = c.layer.getContext("2d");
  const img = lctx.createImageData(c.nx, c.ny);
  for (let i = 0; i < c.n; i++) {
    if (!values[i]) continue;
    const f = c.flat[i], ix = f % c.nx, iy = Math.floor(f / c.nx);
    const o = ((c.ny - 1 - iy) * c.nx + ix) * 4; // image row 0 is the top, cell row 0 the lowest y
    const rgba = colourOf(values[i]);
    img.data[o] = rgba[0]; img.data[o + 1] = rgba[1]; img.data[o + 2] = rgba[2]; img.data[o + 3] = rgba[3];
  }
  lctx.putImageData(img, 0, 0);
  const m = state.map, cell = m.cells.cell;
  const [left, top] = toCanvas(m.cells.origin[0] - cell / 2, m.cells.origin[1] - cell / 2 + c.ny * cell);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(c.layer, left, top, metres(c.nx * cell), metres(c.ny * cell));
}

function drawShape(shape, colour, label) {
  ctx.save();
  ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 2;
  ctx.beginPath();
  let cx, cy;
  if (shape.kind === "circle") {
    [cx, cy] = toCanvas(shape.x, shape.y);
    ctx.arc(cx, cy, metres(shape.r), 0, 2 * Math.PI);
  } else {
    shape.points.forEach(([x, y], i) => { const [px, py] = toCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.closePath();
    [cx, cy] = toCanvas(shape.points[0][0], shape.points[0][1]);
  }
  ctx.globalAlpha = 0.25; ctx.fill(); ctx.globalAlpha = 1; ctx.stroke();
  if (label) { ctx.font = "bold 12px sans-serif"; ctx.fillText(label, cx + 4, cy - 4); }
  ctx.restore();
}

function draw() {
  if (!state.map || !state.mapImage) return;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.drawImage(state.mapImage, 0, 0, canvas.width, canvas.height);
  const f = state.frame;
  if (f) {
    if (f.explored) paintCells(f.explored, [255, 213, 79, 170]);
    if (f.robot_explored) paintCells(f.robot_explored, [33, 150, 243, 110]);
    // How likely the robot thinks you searched each place: orange, deeper the likelier (levels 1..3).
    if (f.robot_partner_searched) {
      paintValues(unpackLevels(f.robot_partner_searched, state.cells.n), (v) => [230, 120, 0, 40 + 45 * v]);
    }
    for (const ins of f.instructions || []) if (ins.active) drawShape(ins.shape, kindColour(ins.kind), kindLabel(ins.kind));
    const p = f.proposal;
    if (p && ["open", "accepted", "redrawn"].includes(p.state)) {
      ctx.save(); ctx.setLineDash([10, 6]);
      drawShape(p.person_part, PROPOSAL_COLOUR, p.state === "open" ? "yours?" : "yours");
      ctx.restore();
    }
    if (f.path && f.path.length > 1) {
      ctx.save(); ctx.strokeStyle = "#00bcd4"; ctx.lineWidth = 3; ctx.setLineDash([8, 5]); ctx.beginPath();
      f.path.forEach(([x, y], i) => { const [px, py] = toCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
      ctx.stroke(); ctx.restore();
    }
    if (f.partner) drawTracks(f.partner);
    if (f.robot) drawAgent(f.robot, "#212121", 0.3);
    if (f.person) {
      const [px, py] = toCanvas(f.person.x, f.person.y);
      ctx.save(); ctx.strokeStyle = "#ff9800"; ctx.lineWidth = 2; ctx.setLineDash([4, 4]);
      ctx.beginPath(); ctx.arc(px, py, metres(f.detection_radius), 0, 2 * Math.PI); ctx.stroke(); ctx.restore();
      drawAgent(f.person, "#ff9800", 0.25);
    }
  }
  if (state.drag) drawShape({ kind: "circle", x: state.drag.x, y: state.drag.y, r: state.drag.r }, kindColour(state.tool));
  if (state.corners.length) drawCorners(state.corners, state.redraw ? PROPOSAL_COLOUR : kindColour(state.tool));
}

// An area being drawn: its corners so far, joined, the first one ringed (placing a corner there closes it).
function drawCorners(corners, colour) {
  ctx.save();
  ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 2; ctx.setLineDash([6, 4]);
  ctx.beginPath();
  corners.forEach(([x, y], i) => { const [px, py] = toCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
  ctx.stroke();
  const [fx, fy] = toCanvas(corners[0][0], corners[0][1]);
  ctx.setLineDash([]); ctx.beginPath(); ctx.arc(fx, fy, CLOSE_PX, 0, 2 * Math.PI); ctx.stroke();
  ctx.restore();
}

function drawAgent(a, colour, radius) {
  const [px, py] = toCanvas(a.x, a.y);
  const r = Math.max(metres(radius), 5);
  ctx.save(); ctx.fillStyle = colour; ctx.strokeStyle = "#fff"; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.arc(px, py, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(px + 2 * r * Math.cos(a.theta), py - 2 * r * Math.sin(a.theta)); ctx.stroke();
  ctx.restore();
}

// The people the robot sees, as small dots with their track ids (the partner's ringed), to pick oneself from.
function drawTracks(partner) {
  ctx.save(); ctx.font = "11px sans-serif";
  for (const t of partner.tracks) {
    const [px, py] = toCanvas(t.x, t.y);
    ctx.fillStyle = "#0072b2"; ctx.beginPath(); ctx.arc(px, py, 4, 0, 2 * Math.PI); ctx.fill();
    ctx.fillText("#" + t.id, px + 5, py - 5);
  }
  ctx.restore();
}

// "Does the robot know you?": identified, lost (for how long), and the tracks to say "that's me" with.
function renderPartner(p) {
  const box = $("partner");
  box.hidden = !p;
  if (!p) return;
  box.classList.toggle("lost", p.lost);
  $("partner-state").textContent = p.identified
    ? `The robot follows you (sure to ${Math.round(100 * p.confidence)} %).`
    : p.lost ? `The robot has lost you` + (p.lost_for_s !== null ? ` for ${Math.round(p.lost_for_s)} s` : "") +
        (p.tracks.length ? ": if you are one of the people it sees, say which." : ". It sees nobody now.")
      : "The robot is looking for you…";
  const select = $("partner-track"), chosen = select.value;
  select.innerHTML = "";
  for (const t of p.tracks) select.add(new Option(`#${t.id} at (${t.x.toFixed(1)}, ${t.y.toFixed(1)})`, String(t.id)));
  if ([...select.options].some((o) => o.value === chosen)) select.value = chosen;
  $("partner-me").disabled = $("partner-pick").disabled = !p.tracks.length;
}

function thatIsMe(trackId) { send({ type: "partner", track_id: trackId }); }

// --- frames -> the panels ---------------------------------------------------------------------------------
function onView(f) {
  state.frame = f; state.frames++;
  $("level").textContent = f.level;
  $("progress").textContent = (100 * f.progress).toFixed(1) + " %";
  $("robot-progress-box").hidden = f.robot_progress === undefined;
  if (f.robot_progress !== undefined) $("robot-progress").textContent = (100 * f.robot_progress).toFixed(1) + " %";
  document.querySelectorAll("#legend .l2").forEach((li) => { li.hidden = f.level < 2; });
  document.querySelectorAll("#legend .l3").forEach((li) => { li.hidden = f.level < 3; });
  $("legend-partner-searched").hidden = !f.robot_partner_searched;
  $("tools").hidden = !(f.tools && f.tools.length);
  const e = f.episode;
  $("elapsed").textContent = e ? e.elapsed.toFixed(1) + " s" : "–";
  $("phase").textContent = e ? e.phase : "no simulator";
  const banner = $("banner");
  const link = f.robot_link;  // the server's: how long since it last heard from the robot's side
  $("link").hidden = !(link && link.lost);
  if (link && link.lost) $("link").textContent = link.heard
    ? `robot link lost: nothing heard from the robot for ${link.silent_s.toFixed(0)} s`
    : `robot link lost: nothing heard from the robot since this page's server started ${link.silent_s.toFixed(0)} s ago`;
  if (e && e.found) {
    const who = e.found_by === "human" ? "you" : e.found_by === "robot" ? "the robot" : "someone";
    banner.textContent = `Object found by ${who}` + (e.found_time !== null ? ` after ${e.found_time.toFixed(1)} s` : "");
    banner.hidden = false;
  } else if (e && e.phase === "finished") {
    banner.textContent = "Episode finished"; banner.hidden = false;
  } else banner.hidden = true;
  renderInstructions(f.instructions || []);
  renderPartner(f.partner);
  renderProposal(f.proposal, f.proposal_answer);
  draw();
}

// The robot's proposal: what it says, its state, the answer buttons while open, and the planner's verdicts.
const PROPOSAL_STATES = { open: "waiting for your answer", accepted: "agreed", redrawn: "agreed on your drawing",
  rejected: "you rejected it", expired: "it expired unanswered", ended: "done: the robot will propose anew" };
function renderProposal(p, verdict) {
  $("proposal").hidden = !p;
  if (!p) return;
  $("proposal").dataset.id = p.id; $("proposal").dataset.state = p.state;
  $("proposal-says").textContent = `“${p.says}”`;
  const left = p.expires_in_s !== null ? ` (${Math.round(p.expires_in_s)} s left)` : "";
  $("proposal-state").textContent = PROPOSAL_STATES[p.state] + left;
  for (const id of ["proposal-accept", "proposal-reject", "proposal-redraw"]) $(id).disabled = p.state !== "open";
  $("proposal-agreed").textContent = ["accepted", "redrawn"].includes(p.state)
    ? (p.in_planner ? "In the robot's plan: it keeps out of your part." : "The robot has not yet put it in its plan…") : "";
  if (verdict && verdict.id === p.id && verdict.state === "refused") $("proposal-error").textContent = "refused: " + verdict.reason;
  if (p.state !== "open" && state.redraw) { state.redraw = null; $("proposal-redraw-hint").hidden = true; cancelArea(); }
}
function answer(kind, shape) {
  const id = $("proposal").dataset.id;
  $("proposal-error").textContent = "";
  send({ type: "answer", id, answer: kind, shape: shape || null });
}

function renderInstructions(list) {
  const ul = $("instructions");
  ul.innerHTML = "";
  for (const ins of list) {
    const li = document.createElement("li");
    li.className = ins.active ? "active" : "inactive";
    li.dataset.id = ins.id; li.dataset.kind = ins.kind;
    const answers = Object.entries(ins.statuses).map(([who, s]) => `${who}: ${s.state}${s.reason ? " (" + s.reason + ")" : ""}`);
    const text = document.createElement("span");
    const kind = document.createElement("span");
    kind.className = "kind"; kind.style.color = kindColour(ins.kind); kind.textContent = kindLabel(ins.kind);
    text.append(kind, " ");
    text.append(answers.length ? answers.join(", ") : "waiting for the robot…");
    if (ins.active) text.append(" — " + lifetimeText(ins));
    li.append(text);
    if (ins.active) {
      const b = document.createElement("button");
      b.textContent = "cancel"; b.className = "cancel";
      b.onclick = () => send({ type: "cancel", id: ins.id });
      li.append(b);
    }
    ul.append(li);
  }
}

// What is left of an instruction's life (the server counts it down: expires_in_s, null when it has no end).
function lifetimeText(ins) {
  if (ins.expires_in_s === null || ins.expires_in_s === undefined)
    return (state.kinds[ins.kind] || {}).until_done ? "until done or cancelled" : "until cancelled";
  return `${Math.round(ins.expires_in_s)} s left`;
}

// --- the socket --------------------------------------------------------------------------------------------
function send(obj) { if (state.ws && state.ws.readyState === WebSocket.OPEN) state.ws.send(JSON.stringify(obj)); }

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { $("connection").textContent = "connected"; $("connection").className = "good"; };
  ws.onclose = () => {
    $("connection").textContent = "disconnected — retrying"; $("connection").className = "bad";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.type === "map") onMap(msg);
    else if (msg.type === "config") onConfig(msg);
    else if (msg.type === "view") onView(msg);
    else if (msg.type === "result") onResult(msg);
    else if (msg.type === "control") $("control-message").textContent = (msg.ok ? "" : "refused: ") + msg.message;
    else if (msg.type === "study") onStudy(msg);
  };
}

function onConfig(c) {
  state.config = c;
  applyRate();
  onKinds(c.kinds || []);
  const setup = $("setup");
  setup.innerHTML = "";
  for (const s of c.setups) setup.add(new Option(s, s));
  setup.value = "collab_l3";
  $("study").hidden = !c.study;
  // The role comes with the token this page was opened with: the person's page may latch the e-stop, only the
  // operator's may release it or control the simulator (the server refuses, and says why).
  $("role").textContent = c.role;
  document.body.dataset.role = c.role;
  if (c.study) send({ type: "study", action: "state" });
}

function onResult(r) {
  if (r.request === "partner") { $("partner-error").textContent = r.ok ? `told the robot you are #${r.track_id}` : r.error; return; }
  if (r.request === "answer") { $("proposal-error").textContent = r.ok ? "" : r.error; return; }
  if (r.request === "estop") $("safety-message").textContent = r.ok ? "" : "refused: " + r.error;
  else $("error").textContent = r.ok ? "" : r.error;
  if (r.request === "estop" && r.ok) {
    state.estop = r.latched;
    $("estop").classList.toggle("latched", r.latched);
    $("estop").textContent = r.latched ? "E-STOP LATCHED" : "EMERGENCY STOP";
  }
}

// --- teleoperation: keyboard and gamepad -> HumanCommand{vx, vy} (map frame) ----------------------------------
const KEY_DIRECTIONS = {
  KeyW: [0, 1], ArrowUp: [0, 1], KeyS: [0, -1], ArrowDown: [0, -1],
  KeyA: [-1, 0], ArrowLeft: [-1, 0], KeyD: [1, 0], ArrowRight: [1, 0],
};

function command() {
  let vx = 0, vy = 0;
  for (const k of state.keys) { vx += KEY_DIRECTIONS[k][0]; vy += KEY_DIRECTIONS[k][1]; }
  let norm = Math.hypot(vx, vy);
  if (norm > 0) return [vx / norm * state.config.max_speed, vy / norm * state.config.max_speed];
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const pad of pads) {
    if (!pad || pad.axes.length < 2) continue;
    const sx = pad.axes[0], sy = -pad.axes[1]; // the stick's y grows downwards
    norm = Math.hypot(sx, sy);
    if (norm > DEADZONE) {
      const scale = Math.min(norm, 1) * state.config.max_speed / norm;
      return [sx * scale, sy * scale];
    }
  }
  return [0, 0];
}

function teleopTick() {
  const [vx, vy] = document.hasFocus() ? command() : [0, 0];
  if (vx || vy) { send({ type: "cmd", vx, vy }); state.zerosLeft = ZERO_REPEATS; }
  else if (state.zerosLeft > 0) { send({ type: "cmd", vx: 0, vy: 0 }); state.zerosLeft--; }
}

function stopNow() { state.keys.clear(); send({ type: "cmd", vx: 0, vy: 0 }); state.zerosLeft = ZERO_REPEATS; }

window.addEventListener("keydown", (e) => {
  if (!(e.code in KEY_DIRECTIONS) || ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName)) return;
  e.preventDefault();
  state.keys.add(e.code);
});
window.addEventListener("keyup", (e) => {
  if (!(e.code in KEY_DIRECTIONS)) return;
  state.keys.delete(e.code);
  if (!state.keys.size) stopNow();
});
window.addEventListener("blur", stopNow);
document.addEventListener("visibilitychange", () => { if (document.hidden) stopNow(); });
window.addEventListener("pagehide", stopNow);

// --- instruction tools: click to place, drag to set the radius; or click an area's corners -------------------------
// One button per kind the page can place and one legend entry per kind. In "Area" mode each click (or tap) is a
// corner; a double click, a click on the first corner or Enter closes the area, Escape or "Cancel area" drops it.
function onKinds(kinds) {
  state.kinds = {};
  const tools = $("tool-list"), legend = $("legend-kinds");
  tools.innerHTML = ""; legend.innerHTML = "";
  for (const k of kinds) {
    state.kinds[k.kind] = k;
    const li = document.createElement("li");
    li.className = "l3"; li.dataset.kind = k.kind;
    const swatch = document.createElement("span");
    swatch.className = "swatch"; swatch.style.background = k.colour;
    li.append(swatch, k.label);
    legend.append(li);
    if (!k.circle) continue;
    const b = document.createElement("button");
    b.className = "tool"; b.dataset.kind = k.kind; b.textContent = k.button; b.style.background = k.colour;
    b.classList.toggle("selected", k.kind === state.tool); // a reconnect rebuilds the tools: keep the choice
    b.onclick = () => {
      state.tool = state.tool === k.kind ? null : k.kind;
      document.querySelectorAll(".tool").forEach((o) => o.classList.toggle("selected", o.dataset.kind === state.tool));
      if (state.tool) $("lifetime").value = k.default_ttl_s; // the kind's lifetime, which the person may change
      cancelArea();
    };
    tools.append(b);
  }
  if (state.tool && !(state.tool in state.kinds)) state.tool = null;
}

function eventWorld(e) {
  const rect = canvas.getBoundingClientRect();
  return toWorld((e.clientX - rect.left) * canvas.width / rect.width, (e.clientY - rect.top) * canvas.height / rect.height);
}
function eventCanvas(e) {
  const rect = canvas.getBoundingClientRect();
  return [(e.clientX - rect.left) * canvas.width / rect.width, (e.clientY - rect.top) * canvas.height / rect.height];
}
function areaMode() { return state.redraw !== null || $("shape-polygon").checked; }
function lifetime() {
  // The lifetime as typed: the server checks it (a number, >= 0, <= its limit) and says what is wrong.
  const typed = $("lifetime").value.trim();
  return typed === "" ? null : Number(typed);
}
function place(shape) {
  if (state.redraw !== null && shape.kind === "polygon") {
    state.redraw = null; $("proposal-redraw-hint").hidden = true;
    answer("redraw", shape);
    return;
  }
  send({ type: "place", kind: state.tool, shape, ttl_s: lifetime() });
}
function cancelArea() { state.corners = []; draw(); }
// Close the area being drawn: corners a double click or a second tap put on top of each other count once.
function closeArea() {
  const corners = [];
  for (const c of state.corners) {
    const last = corners[corners.length - 1];
    if (!last || Math.hypot(...toCanvas(...c).map((v, i) => v - toCanvas(...last)[i])) > 4) corners.push(c);
  }
  state.corners = [];
  if (corners.length < 3) $("error").textContent = "an area needs at least 3 corners";
  else place({ kind: "polygon", points: corners });
  draw();
}

// Pointer events: the mouse, a finger on a touch screen and a pen alike (the canvas takes no touch scrolling).
canvas.addEventListener("pointerdown", (e) => {
  canvas.focus({ preventScroll: true }); // a scroll now would move the map under the pointer
  if (state.pickPartner && state.map) { e.preventDefault(); pickPartnerAt(eventWorld(e)); return; }
  if ((!state.tool && state.redraw === null) || !state.map) return;
  e.preventDefault();
  const [x, y] = eventWorld(e);
  if (areaMode()) {
    if (state.redraw === null && !state.kinds[state.tool].polygon) { $("error").textContent = `${kindLabel(state.tool)} takes a circle, not an area`; return; }
    const first = state.corners[0];
    if (state.corners.length >= 3) {
      const [fx, fy] = toCanvas(first[0], first[1]), [px, py] = eventCanvas(e);
      if (Math.hypot(px - fx, py - fy) <= CLOSE_PX) { closeArea(); return; }
    }
    if (state.corners.length >= MAX_CORNERS) { $("error").textContent = `an area has at most ${MAX_CORNERS} corners: close it`; return; }
    state.corners.push([x, y]);
    $("error").textContent = "";
    draw();
    return;
  }
  state.drag = { x, y, r: 0 };
});
// A double click closes the area where its two clicks put two corners on one spot (two quick clicks at two
// corners are two corners, however quick).
canvas.addEventListener("dblclick", () => {
  const n = state.corners.length;
  if (!areaMode() || n < 2) return;
  const [ax, ay] = toCanvas(...state.corners[n - 1]), [bx, by] = toCanvas(...state.corners[n - 2]);
  if (Math.hypot(ax - bx, ay - by) <= 4) closeArea();
});
// Move and release are watched on the whole window: a drag may leave the map.
window.addEventListener("pointermove", (e) => {
  if (!state.drag) return;
  const [x, y] = eventWorld(e);
  state.drag.r = Math.hypot(x - state.drag.x, y - state.drag.y);
  draw();
});
window.addEventListener("pointerup", () => {
  if (!state.drag) return;
  const d = state.drag;
  state.drag = null;
  const r = d.r < DRAG_THRESHOLD ? Math.max(CLICK_RADIUS, state.kinds[state.tool].min_radius) : d.r;
  place({ kind: "circle", x: d.x, y: d.y, r });
  draw();
});
window.addEventListener("pointercancel", () => { state.drag = null; draw(); });
window.addEventListener("keydown", (e) => {
  if ((!state.corners.length && state.redraw === null) || ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName)) return;
  if (e.key === "Escape") { cancelArea(); state.redraw = null; $("proposal-redraw-hint").hidden = true; }
  else if (e.key === "Enter") closeArea();
});
$("cancel-area").onclick = cancelArea;
$("proposal-accept").onclick = () => answer("accept");
$("proposal-reject").onclick = () => answer("reject");
$("proposal-redraw").onclick = () => {
  state.redraw = $("proposal").dataset.id; state.corners = [];
  $("proposal-redraw-hint").hidden = false; canvas.focus({ preventScroll: true });
};
// From the keyboard (or a screen reader): the chosen tool at typed coordinates, in metres on the map.
$("place-form").onsubmit = (e) => {
  e.preventDefault();
  if (!state.tool) { $("error").textContent = "pick an instruction first"; return; }
  const [x, y, r] = ["place-x", "place-y", "place-r"].map((id) => Number($(id).value));
  if (![x, y, r].every(Number.isFinite) || $("place-x").value === "" || $("place-y").value === "") {
    $("error").textContent = "give x, y and a radius in metres"; return;
  }
  place({ kind: "circle", x, y, r });
};
$("shape-circle").onchange = $("shape-polygon").onchange = cancelArea;

// --- study mode: demographics, the counterbalanced episodes, the two 7-point questions -----------------------------
function onStudy(s) {
  $("study-message").textContent = s.message || "";
  $("study-begin").hidden = s.active && !s.done;
  $("study-progress").hidden = !s.active || s.done || s.awaiting_survey;
  if (s.active && !s.done)
    $("study-where").textContent = `${s.participant}: setup ${s.setup_number}/${s.setups} (${s.setup}), ` +
      `episode ${s.episode_number}/${s.episodes} from ${s.origin}` + (s.running ? " — running" : "");
  if (s.active && s.done) $("study-message").textContent = "The study is complete. Thank you!";
  $("study-start").disabled = !!s.running;
  const survey = $("study-survey");
  survey.hidden = !(s.active && s.awaiting_survey);
  if (!survey.hidden && !survey.dataset.setup) {
    survey.dataset.setup = s.setup;
    survey.innerHTML = s.questions.map(([key, text]) => `<fieldset data-key="${key}"><legend>${text}</legend>` +
      [1, 2, 3, 4, 5, 6, 7].map((v) => `<label class="likert"><input type="radio" name="${key}" value="${v}" required>${v}</label>`).join("") +
      "</fieldset>").join("") + '<button type="submit">Submit</button>';
  }
  if (survey.hidden) delete survey.dataset.setup;
}
$("study-begin").onsubmit = (e) => {
  e.preventDefault();
  send({ type: "study", action: "begin", participant: $("study-participant").value,
    age: parseInt($("study-age").value, 10), knowledge: parseInt($("study-knowledge").value, 10) });
};
$("study-start").onclick = () => send({ type: "study", action: "start" });
$("study-survey").onsubmit = (e) => {
  e.preventDefault();
  const answer = { type: "study", action: "answer" };
  e.target.querySelectorAll("fieldset").forEach((fs) => {
    const checked = fs.querySelector("input:checked");
    answer[fs.dataset.key] = checked ? parseInt(checked.value, 10) : null;
  });
  send(answer);
};
// Refresh the study panel while an episode runs, so its end shows without a click.
setInterval(() => { if (state.config.study) send({ type: "study", action: "state" }); }, 1000);

// --- episode control and safety -----------------------------------------------------------------------------------
$("start").onclick = () => send({ type: "control", op: "reset", setup: $("setup").value, origin: $("origin").value,
  seed: parseInt($("seed").value || "0", 10), mode: $("mode").value });
$("pause").onclick = () => send({ type: "control", op: "pause" });
$("resume").onclick = () => send({ type: "control", op: "resume" });
// "Pick me on the map": the next click or tap names the nearest track within PICK_M metres.
const PICK_M = 2.0;
function pickPartnerAt([x, y]) {
  state.pickPartner = false;
  const tracks = (state.frame && state.frame.partner) ? state.frame.partner.tracks : [];
  let best = null;
  for (const t of tracks) { const d = Math.hypot(t.x - x, t.y - y); if (d <= PICK_M && (!best || d < best.d)) best = { d, t }; }
  if (best) thatIsMe(best.t.id);
  else $("partner-error").textContent = `nobody the robot sees within ${PICK_M} m of where you clicked`;
}
$("partner-me").onclick = () => { const v = $("partner-track").value; if (v !== "") thatIsMe(Number(v)); };
$("partner-pick").onclick = () => { state.pickPartner = true; $("partner-error").textContent = "click or tap yourself on the map"; };
$("estop").onclick = () => send({ type: "estop", latched: true });
$("release").onclick = () => send({ type: "estop", latched: false });

// The command goes out at the server's teleop rate (>= 10 Hz) while the person moves.
let teleopTimer = null;
function applyRate() {
  if (teleopTimer) clearInterval(teleopTimer);
  teleopTimer = setInterval(teleopTick, 1000 / state.config.teleop_hz);
}
applyRate();
connect();
