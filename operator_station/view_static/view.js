// Operator view (operator_station/view.py): JPEG frames and JSON status over one WebSocket.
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
let imageUrl = null;
let socket = null;
let kind = "color";

function fmt(x, digits, unit) {
  return x === null || x === undefined ? "—" : x.toFixed(digits) + (unit ? " " + unit : "");
}

function setClass(el, base, cls) { el.className = base + " " + cls; }

function showFrame(blob) {
  const url = URL.createObjectURL(blob);
  const img = $("camera");
  img.onload = () => { if (imageUrl && imageUrl !== url) URL.revokeObjectURL(imageUrl); imageUrl = url; };
  img.src = url;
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
    if (typeof event.data !== "string") { showFrame(event.data); return; }
    const msg = JSON.parse(event.data);
    if (msg.type === "history") { historyS = msg.history_s; points = msg.points; drawPlot(); }
    else if (msg.type === "status") showStatus(msg);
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
connect();
