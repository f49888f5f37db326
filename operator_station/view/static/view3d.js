// 3D view of the remote site (operator_station/view/remote_site.py), drawn with three.js
// (vendored in /static/vendor/three: no internet needed). The arm is built from the robot's
// description (hmi/<robot>/model, docs/protocol.md "model"): joint i's frame sits on its parent's
// at its placement and turns about its axis by q[state_index], so
//   T_i = T_parent · placement_i · motion(axis_i, q),
// links are cylinders between joint frames (a URDF link's <visual> boxes, cylinders and spheres
// instead, where it has them; mesh files are not drawn), the TCP frame carries its axes, the gripper's claws
// and the EE camera's view cone; table, block and target come from SceneState when present.
// Mouse: drag to orbit, right-drag (or shift-drag) to pan, wheel to zoom; "reset view".
import * as THREE from "three";
import {OrbitControls} from "three/addons/controls/OrbitControls.js";

const container = document.getElementById("scene3d");
const label = document.getElementById("scene3d-label");
const LINK_RADIUS_M = 0.022, JOINT_RADIUS_M = 0.034, JOINT_LENGTH_M = 0.08, CONE_DEPTH_M = 0.3;
const CLAW_OPEN_M = 0.065, CLAW_CLOSED_M = 0.045, CLAW_LENGTH_M = 0.07;  // half opening; the sim's claws
const COLORS = {link: 0x9aaabb, joint: 0x3b6ea8, claw: 0xdddddd, clawClosed: 0xff9f1c, block: 0xe8a33d,
  blockHeld: 0xffd166, target: 0x48d17a, cone: 0xf2e86d, table: 0x2b323b, grid: 0x465060};
const MODE_COLORS = {TRACK: "#5fd068", HOLD: "#f0b400", ESTOP: "#ff5a4f", FAULT: "#ff5a4f"};

const status = window.hmi3d = {renders: 0, model: null, poses: 0, error: null};

function fail(message) {
  status.error = message;
  label.textContent = "3D view unavailable: " + message;
}

let renderer;
try {
  renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
} catch (err) {
  fail(err.message);
  throw err;
}
renderer.setPixelRatio(window.devicePixelRatio);
container.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1c2026);
const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 50);
camera.up.set(0, 0, 1);  // the robot base frame: z up
const controls = new OrbitControls(camera, renderer.domElement);
controls.screenSpacePanning = true;
scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(2, -1.5, 4);
scene.add(sun);
scene.add(new THREE.AxesHelper(0.15));  // base frame

// One render per animation frame at most, and never more than half of the page's time: after a
// render that took r ms the next waits r ms. With a GPU that changes nothing; with software GL
// (a PC without one, headless Chromium) it keeps the page answering clicks and the e-stop button.
let renderPending = false, nextRenderAt = 0;
function requestRender() {
  if (renderPending) return;
  renderPending = true;
  const draw = () => requestAnimationFrame(() => {
    renderPending = false;
    const start = performance.now();
    renderer.render(scene, camera);
    renderer.getContext().finish();  // wait for the GL work, so that r is what the render cost
    const end = performance.now();
    nextRenderAt = end + (end - start);
    status.renders += 1;
  });
  const wait = nextRenderAt - performance.now();
  if (wait > 0) setTimeout(draw, wait); else draw();
}
controls.addEventListener("change", requestRender);
new ResizeObserver(() => {
  const w = container.clientWidth, h = container.clientHeight;
  if (!w || !h) return;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  requestRender();
}).observe(container);

const materials = {};
function material(color) {
  return materials[color] ??= new THREE.MeshStandardMaterial({color, roughness: 0.55, metalness: 0.2});
}

function placed(p) {  // an Object3D at a placement {xyz_m, wxyz}
  const node = new THREE.Group();
  node.position.set(...p.xyz_m);
  const [w, x, y, z] = p.wxyz;
  node.quaternion.set(x, y, z, w);
  return node;
}

function cylinder(a, b, radius, color) {  // a cylinder from point a to point b, or null if they meet
  const d = new THREE.Vector3().subVectors(b, a);
  const length = d.length();
  if (length < 1e-4) return null;
  const mesh = new THREE.Mesh(new THREE.CylinderGeometry(radius, radius, length, 20), material(color));
  mesh.position.copy(a).addScaledVector(d, 0.5);
  mesh.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), d.divideScalar(length));
  return mesh;
}

function link(xyz) {  // a link from a frame's origin to xyz in it: along its z first, then across (DH's d, a)
  const group = new THREE.Group();
  const corner = new THREE.Vector3(0, 0, xyz[2]), end = new THREE.Vector3(...xyz);
  for (const [a, b] of [[new THREE.Vector3(), corner], [corner, end]]) {
    const mesh = cylinder(a, b, LINK_RADIUS_M, COLORS.link);
    if (mesh) group.add(mesh);
  }
  const elbow = new THREE.Mesh(new THREE.SphereGeometry(LINK_RADIUS_M, 16, 12), material(COLORS.link));
  elbow.position.copy(corner);
  group.add(elbow);
  return group;
}

function viewCone(cam) {  // the EE camera's field of view as lines, in the camera frame (OpenCV: z forward)
  const x = cam.width_px / 2 / cam.fx_px * CONE_DEPTH_M, y = cam.height_px / 2 / cam.fy_px * CONE_DEPTH_M;
  const c = [[-x, -y], [x, -y], [x, y], [-x, y]].map(([u, v]) => new THREE.Vector3(u, v, CONE_DEPTH_M));
  const points = [];
  for (let i = 0; i < 4; i++) points.push(new THREE.Vector3(), c[i], c[i], c[(i + 1) % 4]);
  const lines = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(points),
    new THREE.LineBasicMaterial({color: COLORS.cone}));
  const body = new THREE.Mesh(new THREE.BoxGeometry(0.03, 0.03, 0.02), material(COLORS.cone));
  const group = placed(cam.mount);
  group.add(lines, body);
  return group;
}

let robot = null;   // the arm built from the newest description
let world = null;   // table, block and target
let defaultView = null;

function buildRobot(model) {
  if (robot) scene.remove(robot.root);
  const root = new THREE.Group();
  const motions = [];
  const segments = {};  // the cylinders on each joint's body (-1: the base), hidden where URDF visuals are drawn
  const frame = (parent) => (parent < 0 ? root : motions[parent]);
  const addLink = (parent, xyz) => {
    const group = link(xyz);
    (segments[parent] ??= []).push(group);
    frame(parent).add(group);
  };
  for (const j of model.joints) {
    const parent = frame(j.parent);
    addLink(j.parent, j.placement.xyz_m);
    const node = placed(j.placement);
    const axis = new THREE.Vector3(...j.axis);
    const housing = cylinder(axis.clone().multiplyScalar(-JOINT_LENGTH_M / 2), axis.clone().multiplyScalar(JOINT_LENGTH_M / 2),
      JOINT_RADIUS_M, COLORS.joint);
    const motion = new THREE.Group();
    motion.userData = {axis, type: j.type, index: j.state_index};
    node.add(housing, motion);
    parent.add(node);
    motions.push(motion);
  }
  const flange = placed(model.flange.placement), tcp = placed(model.tcp.placement);
  addLink(model.flange.parent, model.flange.placement.xyz_m);
  frame(model.flange.parent).add(flange);
  frame(model.tcp.parent).add(tcp);
  const toolAxis = new THREE.Vector3(0, 0, -1);  // the tool: the flange to the claws' base, along the TCP's z
  const tool = cylinder(toolAxis.clone().multiplyScalar(tcpDepth(model)), toolAxis.clone().multiplyScalar(CLAW_LENGTH_M),
    LINK_RADIUS_M * 0.8, COLORS.link);
  if (tool) tcp.add(tool);
  tcp.add(new THREE.AxesHelper(0.08));
  const claws = [-1, 1].map((side) => {
    const claw = new THREE.Mesh(new THREE.BoxGeometry(0.018, 0.01, CLAW_LENGTH_M), material(COLORS.claw));
    claw.userData.side = side;
    claw.position.set(0, side * CLAW_OPEN_M, -CLAW_LENGTH_M / 2);
    tcp.add(claw);
    return claw;
  });
  const palm = new THREE.Mesh(new THREE.BoxGeometry(0.018, 2 * CLAW_OPEN_M + 0.01, 0.012), material(COLORS.claw));
  palm.position.set(0, 0, -CLAW_LENGTH_M);
  tcp.add(palm);
  if (model.ee_camera) tcp.add(viewCone(model.ee_camera));
  status.visuals = 0;
  if (model.urdf) {
    for (const body of urdfVisuals(model, frame)) {
      status.visuals += 1;
      for (const group of segments[body] || []) group.visible = false;
    }
  }
  scene.add(root);
  robot = {root, motions, tcp, claws, model};
  buildWorld(model.cell);
  setJoints(model.home_q_rad, false);
  drawnPose = null;  // the new arm stands at home until the next pose
  root.updateMatrixWorld(true);
  defaultView = viewFor(root, model.cell);
  resetView();
  status.model = model.name;
  showLabel();
}

function numbers(text, n) {  // "x y z" → [x, y, z], zeros if it is not n finite numbers
  const v = (text || "").trim().split(/\s+/).map(Number);
  return v.length === n && v.every(Number.isFinite) ? v : new Array(n).fill(0);
}

function primitive(geometry) {  // a URDF <geometry> box, cylinder (along z) or sphere; null for a mesh file
  const mat = material(COLORS.link);
  const box = geometry?.querySelector("box"), cyl = geometry?.querySelector("cylinder");
  const sphere = geometry?.querySelector("sphere");
  if (box) return new THREE.Mesh(new THREE.BoxGeometry(...numbers(box.getAttribute("size"), 3)), mat);
  if (cyl) {
    const [r, length] = [numbers(cyl.getAttribute("radius"), 1)[0], numbers(cyl.getAttribute("length"), 1)[0]];
    const mesh = new THREE.Mesh(new THREE.CylinderGeometry(r, r, length, 24), mat);
    mesh.rotation.x = Math.PI / 2;
    return mesh;
  }
  if (sphere) return new THREE.Mesh(new THREE.SphereGeometry(numbers(sphere.getAttribute("radius"), 1)[0], 20, 14), mat);
  return null;
}

function* urdfVisuals(model, frame) {  // draws each link's <visual> primitives on its frame; yields the body
  const doc = new DOMParser().parseFromString(model.urdf, "application/xml");
  const at = Object.fromEntries(model.links.map((l) => [l.name, l]));
  for (const linkElement of doc.querySelectorAll("robot > link")) {
    const where = at[linkElement.getAttribute("name")];
    if (!where) continue;
    for (const visual of linkElement.querySelectorAll(":scope > visual")) {
      const mesh = primitive(visual.querySelector(":scope > geometry"));
      if (!mesh) continue;
      const origin = visual.querySelector(":scope > origin");
      const offset = new THREE.Group();
      offset.position.set(...numbers(origin?.getAttribute("xyz"), 3));
      const [r, p, y] = numbers(origin?.getAttribute("rpy"), 3);
      offset.rotation.set(r, p, y, "ZYX");  // URDF rpy: Rz(y) Ry(p) Rx(r)
      offset.add(mesh);
      const holder = placed(where.placement);
      holder.add(offset);
      frame(where.parent).add(holder);
      yield where.parent;
    }
  }
}

function tcpDepth(model) {  // distance flange → TCP along the tool axis (the tool's length)
  if (model.flange.parent !== model.tcp.parent) return 0;
  const f = placed(model.flange.placement), t = placed(model.tcp.placement);
  f.updateMatrix(); t.updateMatrix();
  const inTcp = new THREE.Vector3().setFromMatrixPosition(t.matrix.clone().invert().multiply(f.matrix));
  return -inTcp.z;
}

function buildWorld(cell) {
  if (world) scene.remove(world.group);
  const group = new THREE.Group();
  const [x0, x1] = cell.region_x_m, [y0, y1] = cell.region_y_m;
  const size = Math.max(x1 + 0.4, 1.0) * 1.6;
  const table = new THREE.Mesh(new THREE.PlaneGeometry(size, size),
    new THREE.MeshStandardMaterial({color: COLORS.table, roughness: 0.9}));
  table.position.set(size / 2 - 0.3, (y0 + y1) / 2, cell.table_z_m - 0.001);
  const grid = new THREE.GridHelper(size, Math.round(size / 0.1), COLORS.grid, COLORS.grid);
  grid.rotation.x = Math.PI / 2;
  grid.position.copy(table.position).setZ(cell.table_z_m);
  const [l, w, h] = cell.block_size_m;
  const block = new THREE.Mesh(new THREE.BoxGeometry(l, w, h), material(COLORS.block));
  const outline = [[-l / 2, -w / 2], [l / 2, -w / 2], [l / 2, w / 2], [-l / 2, w / 2]].map(([u, v]) => new THREE.Vector3(u, v, 0));
  const target = new THREE.LineLoop(new THREE.BufferGeometry().setFromPoints(outline),
    new THREE.LineBasicMaterial({color: COLORS.target}));
  block.visible = target.visible = false;  // until a SceneState says where they are
  group.add(table, grid, block, target);
  const pedestal = cylinder(new THREE.Vector3(0, 0, cell.table_z_m), new THREE.Vector3(), 2 * JOINT_RADIUS_M, COLORS.grid);
  if (pedestal && cell.table_z_m < 0) group.add(pedestal);  // the base above the table stands on one
  scene.add(group);
  world = {group, block, target, cell};
  drawnScene = null;  // block and target hidden until the next SceneState
}

function viewFor(root, cell) {  // from the front left, framing the arm at home and the cell's region
  const box = new THREE.Box3().setFromObject(root);
  box.expandByPoint(new THREE.Vector3(cell.region_x_m[1], cell.region_y_m[0], cell.table_z_m));
  box.expandByPoint(new THREE.Vector3(cell.region_x_m[1], cell.region_y_m[1], cell.table_z_m));
  const target = box.getCenter(new THREE.Vector3());
  const radius = box.getBoundingSphere(new THREE.Sphere()).radius;
  const distance = 1.1 * radius / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2));
  const eye = target.clone().add(new THREE.Vector3(1.0, -1.4, 0.75).normalize().multiplyScalar(distance));
  return {target, eye};
}

function resetView() {
  if (!defaultView) return;
  controls.target.copy(defaultView.target);
  camera.position.copy(defaultView.eye);
  controls.update();
  requestRender();
}

function setJoints(q, closed) {
  for (const m of robot.motions) {
    const value = q[m.userData.index];
    if (value === undefined) continue;
    if (m.userData.type === "revolute") m.quaternion.setFromAxisAngle(m.userData.axis, value);
    else m.position.copy(m.userData.axis).multiplyScalar(value);
  }
  for (const claw of robot.claws) {
    claw.position.y = claw.userData.side * (closed ? CLAW_CLOSED_M : CLAW_OPEN_M);
    claw.material = material(closed ? COLORS.clawClosed : COLORS.claw);
  }
}

// A standing arm (HOLD, ESTOP) still reports 50 times a second, its joints drifting by 1e-16:
// a pose is drawn only if it moves a joint by more than this (rad or m; 0.01 mm at 1 m, far
// below a pixel) from the pose drawn, or changes the gripper or the mode.
const DRAWN_Q_TOLERANCE = 1e-5;
let lastPose = null;
let drawnPose = null;  // the pose the view shows
function showPose(pose) {
  lastPose = pose;
  status.poses += 1;
  if (!robot) return;
  const same = drawnPose && drawnPose.gripper_closed === pose.gripper_closed && drawnPose.mode === pose.mode &&
    pose.q_rad.every((q, i) => Math.abs(q - drawnPose.q_rad[i]) <= DRAWN_Q_TOLERANCE);
  if (same) return;
  drawnPose = pose;
  setJoints(pose.q_rad, pose.gripper_closed);
  showLabel();
  requestRender();
}

let drawnScene = null;  // the scene drawn, as the text of what shows of it: a repeated one is not drawn again
function showScene(s) {
  if (!world) return;
  const shown = JSON.stringify([s.block_position_m, s.block_yaw_rad, s.grasped, s.target_position_m, s.target_yaw_rad]);
  if (shown === drawnScene) return;
  drawnScene = shown;
  const {block, target} = world;
  block.visible = target.visible = true;
  block.position.set(...s.block_position_m);
  block.rotation.set(0, 0, s.block_yaw_rad);
  block.material = material(s.grasped ? COLORS.blockHeld : COLORS.block);
  target.position.set(s.target_position_m[0], s.target_position_m[1], world.cell.table_z_m + 0.002);
  target.rotation.set(0, 0, s.target_yaw_rad);
  requestRender();
}

function showLabel() {
  const m = robot.model;
  const kind = m.kinematics === "dh" ? "DH" : "URDF";
  label.innerHTML = "";
  label.append(`${m.name} (${kind}${m.nominal_estimate ? ", nominal estimate" : ""}) · `);
  const mode = document.createElement("b");
  mode.textContent = lastPose ? lastPose.mode : "no state yet";
  mode.style.color = lastPose ? MODE_COLORS[lastPose.mode] : "#bbb";
  label.append(mode);
  if (lastPose) label.append(` · gripper ${lastPose.gripper_closed ? "closed" : "open"}`);
}

function onSite(msg) {
  if (msg.type === "model") buildRobot(msg);
  else if (msg.type === "pose") showPose(msg);
  else if (msg.type === "scene") showScene(msg);
}

document.getElementById("reset-view").addEventListener("click", resetView);
window.addEventListener("hmi-site", (event) => onSite(event.detail));
for (const kind of ["model", "pose", "scene"]) {  // what came before this module loaded
  if (window.hmiSite && window.hmiSite[kind]) onSite(window.hmiSite[kind]);
}
requestRender();
