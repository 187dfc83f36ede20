// The playground page: draws the server's frames with three.js and sends the stick.
// One message a frame: {"type": "input", move, camera, run, strafe, crouch, interact}
// (experiments/playground/protocol.py); the server steps the scene, this page only draws.
import * as THREE from "three";

const canvas = document.getElementById("view");
const hudEl = document.getElementById("hud");
const reachEl = document.getElementById("reach");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
renderer.shadowMap.enabled = true;
renderer.shadowMap.type = THREE.PCFShadowMap;
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xcfd8e3);
scene.fog = new THREE.Fog(0xcfd8e3, 1500, 4000);
const camera = new THREE.PerspectiveCamera(50, 1, 5, 10000);
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.2));
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.position.set(300, 800, -200);
sun.castShadow = true;
sun.shadow.mapSize.set(2048, 2048);
Object.assign(sun.shadow.camera, { left: -600, right: 600, top: 600, bottom: -600, near: 10, far: 2500 });
scene.add(sun, sun.target);

const state = { hello: null, you: null, chars: new Map(), boxes: [], traj: [], frame: null, lastFrameAt: 0,
  frames: 0 };
window.playground = state; // for the tests and the curious: the newest frame is state.frame
const view = { yaw: Math.PI, pitch: 0.35, dist: 520, target: new THREE.Vector3(0, 90, 0) };
const keys = new Set();
let interactPressed = false;

function resize() {
  const w = window.innerWidth, h = window.innerHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener("resize", resize);
resize();

// --- the world, from the hello message ---------------------------------------------
function buildTerrain(t) {
  const nx = t.x.length, nz = t.z.length;
  const geo = new THREE.PlaneGeometry(1, 1, nx - 1, nz - 1);
  const pos = geo.attributes.position;
  for (let iz = 0; iz < nz; iz++) for (let ix = 0; ix < nx; ix++) {
    const k = iz * nx + ix;
    pos.setXYZ(k, t.x[ix], t.h[k], t.z[iz]);
  }
  geo.computeVertexNormals();
  const mat = new THREE.MeshStandardMaterial({ color: 0x9aa88a, roughness: 0.95, side: THREE.DoubleSide });
  const mesh = new THREE.Mesh(geo, mat);
  mesh.receiveShadow = true;
  scene.add(mesh);
  const grid = new THREE.GridHelper(4000, 40, 0x6b7a60, 0x7f8d74);
  grid.position.y = Math.min(...t.h) - 0.5;
  scene.add(grid);
}

const boxColours = { door: 0x9b6b43, box: 0xc98a3c, wall_left: 0xb9b2a6, wall_right: 0xb9b2a6 };
function buildBoxes(b) {
  state.boxes = b.names.map((name, i) => {
    const [hx, hy, hz] = b.half[i];
    const colour = boxColours[name] ?? (name.startsWith("chair") ? 0x5f7fa6 : 0xaaaaaa);
    const m = new THREE.Mesh(new THREE.BoxGeometry(2 * hx, 2 * hy, 2 * hz),
      new THREE.MeshStandardMaterial({ color: colour, roughness: 0.7 }));
    m.castShadow = m.receiveShadow = true;
    scene.add(m);
    return m;
  });
}

const boneMat = new THREE.MeshStandardMaterial({ color: 0xe8e2d8, roughness: 0.55 });
const youMat = new THREE.MeshStandardMaterial({ color: 0xf2b880, roughness: 0.5 });
const lockMat = new THREE.MeshStandardMaterial({ color: 0xe0403a, roughness: 0.4 });
const unit = new THREE.CylinderGeometry(1, 1, 1, 10);
const ball = new THREE.SphereGeometry(1, 12, 8);

function makeCharacter(mine) {
  const h = state.hello, group = new THREE.Group();
  const bones = [], joints = [];
  for (let j = 0; j < h.parents.length; j++) {
    const jm = new THREE.Mesh(ball, mine ? youMat : boneMat);
    jm.scale.setScalar(3.2);
    jm.castShadow = true;
    group.add(jm);
    joints.push(jm);
    if (h.parents[j] >= 0) {
      const bm = new THREE.Mesh(unit, mine ? youMat : boneMat);
      bm.castShadow = true;
      group.add(bm);
      bones.push([j, h.parents[j], bm]);
    }
  }
  scene.add(group);
  return { group, bones, joints };
}

const up = new THREE.Vector3(0, 1, 0), tmpA = new THREE.Vector3(), tmpB = new THREE.Vector3();
function poseCharacter(c, gpos, contacts) {
  const p = (j, v) => v.set(gpos[3 * j], gpos[3 * j + 1], gpos[3 * j + 2]);
  c.joints.forEach((m, j) => p(j, m.position));
  for (const [j, k, m] of c.bones) {
    p(j, tmpA); p(k, tmpB);
    const len = tmpA.distanceTo(tmpB);
    m.position.copy(tmpA).add(tmpB).multiplyScalar(0.5);
    m.scale.set(2.6, Math.max(len, 0.01), 2.6);
    m.quaternion.setFromUnitVectors(up, tmpA.sub(tmpB).normalize());
  }
  state.hello.feet.forEach((j, i) => {
    const locked = contacts[i] > 0.5;
    c.joints[j].material = locked ? lockMat : c.joints[j].userData.base ?? (c.joints[j].userData.base = c.joints[j].material);
    c.joints[j].scale.setScalar(locked ? 5 : 3.2);
  });
}

// the trajectory the network predicts (every 10th of its 120 points: past and future)
const trajPast = new THREE.MeshBasicMaterial({ color: 0x3060c0 });
const trajFuture = new THREE.MeshBasicMaterial({ color: 0x20a050 });
const trajGroup = new THREE.Group();
scene.add(trajGroup);
const trajMarks = [];
function drawTrajectory(tr) {
  const n = tr.pos.length / 3;
  while (trajMarks.length < n) {
    const i = trajMarks.length, past = i < n / 2;
    const m = new THREE.Mesh(ball, past ? trajPast : trajFuture);
    m.scale.setScalar(3);
    const arrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 18,
      past ? 0x3060c0 : 0x20a050, 6, 4);
    trajGroup.add(m, arrow);
    trajMarks.push([m, arrow]);
  }
  for (let i = 0; i < n; i++) {
    const [m, arrow] = trajMarks[i];
    m.position.set(tr.pos[3 * i], tr.pos[3 * i + 1] + 1, tr.pos[3 * i + 2]);
    arrow.position.copy(m.position);
    arrow.setDirection(tmpA.set(tr.dir[3 * i], 0, tr.dir[3 * i + 2]).normalize());
  }
}

// --- the socket --------------------------------------------------------------------
const ws = new WebSocket(`ws://${location.host}/ws`);
ws.onmessage = (ev) => {
  const m = JSON.parse(ev.data);
  if (m.type === "hello") {
    state.hello = m;
    state.you = m.you;
    buildTerrain(m.terrain);
    buildBoxes(m.boxes);
  } else if (m.type === "recorded") {
    state.recorded = m;
    state.recordedUntil = performance.now() + 4000;
  } else if (m.type === "full") {
    hudEl.textContent = `the playground is full (${m.players} players)`;
  } else if (m.type === "frame" && state.hello) {
    state.frame = m;
    state.frames += 1;
    state.lastFrameAt = performance.now();
    const seen = new Set();
    for (const c of m.chars) {
      let ch = state.chars.get(c.id);
      if (!ch) { ch = makeCharacter(c.id === m.you); state.chars.set(c.id, ch); }
      poseCharacter(ch, c.gpos, c.contacts);
      seen.add(c.id);
    }
    for (const [id, ch] of state.chars) if (!seen.has(id)) { scene.remove(ch.group); state.chars.delete(id); }
    m.boxes.yaw.forEach((yaw, i) => {
      const b = state.boxes[i];
      if (!b) return;
      b.position.set(m.boxes.pos[3 * i], m.boxes.pos[3 * i + 1], m.boxes.pos[3 * i + 2]);
      b.rotation.set(0, yaw, 0);
    });
    if (m.traj) drawTrajectory(m.traj);
    if (m.root) {
      view.target.lerp(new THREE.Vector3(m.root[0], m.root[1] + 90, m.root[2]), 0.15);
      sun.position.set(m.root[0] + 300, 800, m.root[2] - 200);
      sun.target.position.set(m.root[0], 0, m.root[2]);
    }
    showHud(m);
    sendInput();
  }
};
ws.onclose = () => { hudEl.textContent = "disconnected from the server"; };

function showHud(m) {
  const h = m.hud, you = m.chars.find((c) => c.id === m.you);
  hudEl.textContent = [
    `${h.model} (rig ${h.rig})   characters ${h.characters}`,
    `step ${h.step_ms.toFixed(2)} ms   ${h.fps.toFixed(1)} fps   p99 ${h.p99_interval_ms} ms   late ${h.late}`,
    `peak memory ${h.peak_mb} MB   refused ${h.refused}   resets ${h.resets}`,
    you ? `phase ${you.phase.toFixed(2)}   gait ${m.gait}${m.active ? "   doing: " + m.active : ""}` : "",
  ].join("\n");
  if (state.recorded && performance.now() < state.recordedUntil) {
    const r = state.recorded;
    reachEl.style.display = "block";
    reachEl.textContent = r.error ? `not recorded: ${r.error}` : `recorded ${r.frames} frames in ${r.path}`;
  } else if (m.reach && m.reach.length && !m.active) {
    reachEl.style.display = "block";
    reachEl.textContent = `E: ${m.reach.join(", ").replaceAll("_", " ")}`;
  } else reachEl.style.display = "none";
}

// --- input: keyboard, mouse, gamepad -------------------------------------------------
document.body.focus();
window.addEventListener("keydown", (e) => {
  keys.add(e.code);
  if (e.code === "KeyE") interactPressed = true;
  if (e.code === "KeyR" && ws.readyState === 1) ws.send(JSON.stringify({ type: "reset" }));
  if (e.code === "F9" && ws.readyState === 1) { ws.send(JSON.stringify({ type: "record" })); e.preventDefault(); }
  if (e.code.startsWith("Arrow") || e.code === "Space") e.preventDefault();
});
window.addEventListener("keyup", (e) => keys.delete(e.code));
window.addEventListener("blur", () => keys.clear());
let drag = null;
canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
canvas.addEventListener("pointerup", () => { drag = null; });
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  view.yaw -= (e.clientX - drag[0]) * 0.006;
  view.pitch = Math.min(1.3, Math.max(0.05, view.pitch + (e.clientY - drag[1]) * 0.004));
  drag = [e.clientX, e.clientY];
});
canvas.addEventListener("wheel", (e) => { view.dist = Math.min(2500, Math.max(150, view.dist * Math.exp(e.deltaY * 0.001))); });

function gamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected) return p;
  return null;
}

function stick() {
  // stick in the camera's frame: kx to the camera's right, ky forwards
  let kx = 0, ky = 0, run = 0, strafe = 0, crouch = 0, interact = interactPressed;
  if (keys.has("KeyW") || keys.has("ArrowUp")) ky += 1;
  if (keys.has("KeyS") || keys.has("ArrowDown")) ky -= 1;
  if (keys.has("KeyD") || keys.has("ArrowRight")) kx += 1;
  if (keys.has("KeyA") || keys.has("ArrowLeft")) kx -= 1;
  if (keys.has("ShiftLeft") || keys.has("ShiftRight")) run = 1;
  if (keys.has("KeyQ")) strafe = 1;
  if (keys.has("KeyC")) crouch = 1;
  const p = gamepad();
  if (p) {
    const dz = (v) => (Math.abs(v) < 0.15 ? 0 : v);
    if (dz(p.axes[0]) || dz(p.axes[1])) { kx = dz(p.axes[0]); ky = -dz(p.axes[1]); }
    view.yaw -= dz(p.axes[2] ?? 0) * 0.04;
    view.pitch = Math.min(1.3, Math.max(0.05, view.pitch + dz(p.axes[3] ?? 0) * 0.02));
    run = Math.max(run, p.buttons[7]?.value ?? 0);
    strafe = Math.max(strafe, p.buttons[6]?.value ?? 0);
    interact = interact || !!p.buttons[0]?.pressed;
  }
  const n = Math.hypot(kx, ky);
  if (n > 1) { kx /= n; ky /= n; }
  return { kx, ky, run, strafe, crouch, interact };
}

function sendInput() {
  if (ws.readyState !== 1) return;
  const s = stick();
  const fwd = new THREE.Vector3(-Math.sin(view.yaw), 0, -Math.cos(view.yaw));
  // the controller's camera frame: +x is the camera direction turned by -90 degrees
  // about Y (with the camera looking along +Z that is world +X, to the screen's left)
  ws.send(JSON.stringify({ type: "input", move: [-s.kx, s.ky], camera: [fwd.x, fwd.z],
    run: s.run, strafe: s.strafe, crouch: s.crouch, interact: s.interact }));
  interactPressed = false;
}

function render() {
  const t = view.target;
  camera.position.set(t.x + view.dist * Math.sin(view.yaw) * Math.cos(view.pitch),
    t.y + view.dist * Math.sin(view.pitch), t.z + view.dist * Math.cos(view.yaw) * Math.cos(view.pitch));
  camera.lookAt(t);
  renderer.render(scene, camera);
  requestAnimationFrame(render);
}
requestAnimationFrame(render);
