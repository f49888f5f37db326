// Operator view (operator_station/view/server.py): JPEG frames and JSON status over one WebSocket.
// The remote site's model, pose and scene go to the 3D view (view3d.js) as "hmi-site" events;
// an "ee_frame" text announces that the next binary message is the EE camera's JPEG.
"use strict";

const $ = (id) => document.getElementById(id);
const SERIES = [  // plot: two panels over the last history_s seconds
  {key: "hand_m_s", label: "hand speed (m/s)", color: "#ff9f1c", panel: 0, axis: "left"},
  {key: "ee_m_s", label: "EE speed (m/s)", color: "#2ec4b6", panel: 0, axis: "left"},
  {key: "K", label: "AMT scale K", color: "#e84cf0", panel: 1, axis: "left"},
  {key: "d_m", label: "distance d (m)", color: "#9ad0ff", panel: 1, axis: "right"},
];
let historyS = 10;
let points = [];
const imageUrls = {};
let socket = null;
let kind = "color";
let eeNext = null;  // metadata of the EE frame whose JPEG comes next
let eeMeta = null;  // metadata of the EE frame shown
const eeFrames = [];  // [seq, t_capture] of the last EE frames: the site's frame rate
const EE_STALE_S = 1.0;
window.hmiSite = {};

function fmt(x, digits, unit) {
  return x === null || x === undefined ? "—" : x.toFixed(digits) + (unit ? " " + unit : "");
}

function setClass(el, base, cls) { el.className = base + " " + cls; }

function showImage(id, blob) {
  const url = URL.createObjectURL(blob);
  const img = $(id);
  img.onload = () => { if (imageUrls[id] && imageUrls[id] !== url) URL.revokeObjectURL(imageUrls[id]); imageUrls[id] = url; };
  img.src = url;
}

function showEEFrame(meta, blob) {
  showImage("ee-camera", blob);
  eeMeta = meta;
  eeFrames.push([meta.seq, meta.t_capture]);
  while (eeFrames.length > 16) eeFrames.shift();
  showEECaption();
}

function showEECaption() {  // also on a timer: the age keeps growing when frames stop
  if (!eeMeta) return;
  const age = Date.now() / 1000 - eeMeta.t_capture;
  const [first, last] = [eeFrames[0], eeFrames[eeFrames.length - 1]];
  const span = last[1] - first[1];
  const fps = span > 0 ? (eeFrames.length - 1) / span : null;
  const caption = $("ee-caption");
  caption.textContent = `EE camera · age ${fmt(Math.max(0, age) * 1000, 0, "ms")} · ${fmt(fps, 1, "fps")} · ` +
    `JPEG q${eeMeta.quality}`;
  caption.title = `frame #${eeMeta.seq}, ${eeMeta.width_px}×${eeMeta.height_px}, ${eeMeta.bytes} bytes`;
  caption.className = "caption" + (age > EE_STALE_S ? " stale" : "");
}

function showStatus(s) {
  $("robot-id").textContent = "· robot " + s.robot_id;
  $("note").hidden = !s.note;
  $("note").textContent = s.note || "";
  const link = $("link");
  link.textContent = s.link === "none" ? "NO TELEMETRY" : "LINK " + s.link.toUpperCase();
  setClass(link, "pill", s.link === "up" ? "up" : (s.link === "down" ? "down" : "unknown"));
  const hand = s.hand || {};
  const tracking = $("tracking");
  if (hand.tracking === undefined) { tracking.textContent = "NO FRAMES"; setClass(tracking, "badge", "unknown"); }
  else { tracking.textContent = hand.tracking ? "TRACKING" : "LOST"; setClass(tracking, "badge", hand.tracking ? "tracking" : "lost"); }
  $("hand-speed").textContent = fmt(hand.speed_m_s, 3, "m/s");
  $("hand-grip").textContent = hand.grip_closed === undefined ? "—" :
    (hand.grip_closed ? "closed" : "open") + " " + fmt(hand.aperture_m * 1000, 0, "mm");
  const r = s.robot;
  const stale = s.link !== "up";
  const mode = $("mode");
  mode.textContent = r ? r.mode : "—";
  setClass(mode, "mode", (r ? r.mode : "unknown") + (stale ? " stale" : ""));
  $("reason").textContent = r ? r.reason + (stale ? " (last known: link down)" : "") : "";
  $("amt-scale").textContent = r ? fmt(r.amt_scale, 3) : "—";
  $("distance").textContent = r ? fmt(r.distance_m, 3, "m") : "—";
  $("gripper").textContent = r ? (r.gripper_closed ? "closed" : "open") : "—";
  $("clearance").textContent = !r ? "—" : (r.min_distance_m === null ? "not checked" :
    fmt(r.min_distance_m * 1000, 0, "mm") + " " + r.closest_pair);
  $("slowed").textContent = !r ? "—" : (r.slowed.length ? r.slowed.join(", ").replace("_", " ") : "no");
  $("hand-age").textContent = r ? fmt(r.hand_age_s === null ? null : r.hand_age_s * 1000, 0, "ms") : "—";
  $("ee-speed").textContent = r ? fmt(r.ee_speed_m_s, 3, "m/s") : "—";
  $("telemetry-age").textContent = s.telemetry_age_s === null ? "none yet" :
    fmt(s.telemetry_age_s * 1000, 0, "ms ago") + (s.states_rejected ? ` · ${s.states_rejected} bad dropped` : "");
  for (const b of ["estop", "release"]) $(b).disabled = !s.telemetry;
  addPoint(s.point);
}

function addPoint(p) {
  points.push(p);
  const t0 = p.t - historyS;
  while (points.length && points[0].t < t0) points.shift();
  drawPlot();
}

function range(values, floor) {
  const v = values.filter((x) => x !== null && x !== undefined);
  if (!v.length) return [0, floor];
  const hi = Math.max(...v), lo = Math.min(0, ...v);
  return [lo, Math.max(hi * 1.1, floor)];
}

function drawPanel(ctx, box, series, tEnd) {
  const [x0, y0, w, h] = box;
  ctx.strokeStyle = "#444"; ctx.lineWidth = 1; ctx.strokeRect(x0, y0, w, h);
  ctx.fillStyle = "#888"; ctx.font = "11px sans-serif";
  for (let s = 0; s <= historyS; s += 2) {  // time grid, seconds before now
    const x = x0 + w * (1 - s / historyS);
    ctx.beginPath(); ctx.moveTo(x, y0); ctx.lineTo(x, y0 + h); ctx.stroke();
    ctx.textAlign = s === 0 ? "right" : (s === historyS ? "left" : "center");
    ctx.fillText(s === 0 ? "now" : `-${s} s`, x, y0 + h + 12);
  }
  ctx.textAlign = "left";
  const axes = {};
  for (const axis of ["left", "right"]) {
    const on = series.filter((s) => s.axis === axis);
    if (!on.length) continue;
    axes[axis] = range(points.flatMap((p) => on.map((s) => p[s.key])), 0.05);
    const [lo, hi] = axes[axis];
    ctx.fillStyle = on[0].color;
    ctx.fillText(hi.toPrecision(2), axis === "left" ? x0 + 3 : x0 + w - 30, y0 + 11);
    ctx.fillText(lo.toPrecision(2), axis === "left" ? x0 + 3 : x0 + w - 30, y0 + h - 3);
  }
  series.forEach((s, i) => {
    const [lo, hi] = axes[s.axis];
    ctx.strokeStyle = s.color; ctx.lineWidth = 2; ctx.beginPath();
    let pen = false;
    for (const p of points) {
      const v = p[s.key];
      if (v === null || v === undefined) { pen = false; continue; }
      const x = x0 + w * (1 - (tEnd - p.t) / historyS), y = y0 + h * (1 - (v - lo) / (hi - lo));
      if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      pen = true;
    }
    ctx.stroke();
    ctx.fillStyle = s.color; ctx.fillText("■ " + s.label, x0 + 60 + 170 * i, y0 + 12);
  });
}

function drawPlot() {
  const canvas = $("plot"), ctx = canvas.getContext("2d");
  if (canvas.clientWidth && canvas.width !== canvas.clientWidth) canvas.width = canvas.clientWidth;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!points.length) return;
  const tEnd = points[points.length - 1].t;
  const h = (canvas.height - 40) / 2;
  for (const panel of [0, 1])
    drawPanel(ctx, [10, 4 + panel * (h + 18), canvas.width - 20, h], SERIES.filter((s) => s.panel === panel), tEnd);
}

function connect() {
  const sock = $("socket");
  socket = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  socket.binaryType = "blob";
  socket.onopen = () => {
    sock.textContent = "STATION UP"; setClass(sock, "pill", "up");
    socket.send(JSON.stringify({type: "view", kind}));
  };
  socket.onmessage = (event) => {
    if (typeof event.data !== "string") {
      if (eeNext) showEEFrame(eeNext, event.data); else showImage("camera", event.data);
      eeNext = null;
      return;
    }
    const msg = JSON.parse(event.data);
    if (msg.type === "history") { historyS = msg.history_s; points = msg.points; drawPlot(); }
    else if (msg.type === "status") showStatus(msg);
    else if (msg.type === "ee_frame") eeNext = msg;
    else if (["model", "pose", "scene"].includes(msg.type)) {
      window.hmiSite[msg.type] = msg;  // the newest of each, for view3d.js if it loads later
      window.dispatchEvent(new CustomEvent("hmi-site", {detail: msg}));
    }
  };
  socket.onclose = () => {
    sock.textContent = "STATION DOWN"; setClass(sock, "pill", "down");
    setTimeout(connect, 1000);
  };
}

async function estop(engage) {
  const out = $("estop-result");
  try {
    const reply = await fetch(engage ? "/api/estop" : "/api/release", {method: "POST"});
    const body = await reply.json();
    out.textContent = body.ok ? `${engage ? "E-stop" : "release"} sent (seq ${body.seq})` : "not sent: " + body.error;
  } catch (err) {
    out.textContent = "not sent: " + err;
  }
}

function chooseKind(k) {
  kind = k;
  for (const b of document.querySelectorAll(".toggle button")) b.classList.toggle("on", b.dataset.kind === k);
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify({type: "view", kind}));
}

$("estop").addEventListener("click", () => estop(true));
$("release").addEventListener("click", () => estop(false));
document.addEventListener("keydown", (e) => { if (e.key === "Escape") estop(true); });
for (const b of document.querySelectorAll(".toggle button")) b.addEventListener("click", () => chooseKind(b.dataset.kind));
setInterval(showEECaption, 250);
connect();
