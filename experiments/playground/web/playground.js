// The playground page: draws the server's frames with the shared stage (draw.js, three.js)
// and sends the stick. Sixty messages a second: {"type": "input", move, camera, run, strafe,
// crouch, interact, style} (experiments/playground/protocol.py); the server steps the scene,
// this page only draws.
import { Stage } from "./draw.js";

const canvas = document.getElementById("view");
const hudEl = document.getElementById("hud");
const keysEl = document.getElementById("keys");
const reachEl = document.getElementById("reach");
// ?quality=high draws in full even on a software renderer (screenshots)
const stage = new Stage(canvas, { quality: new URLSearchParams(location.search).get("quality") });
const view = stage.view;

const state = { hello: null, you: null, chars: new Map(), frame: null, lastFrameAt: 0, frames: 0, stage };
window.playground = state; // for the tests and the curious: the newest frame is state.frame
const keys = new Set();
let interactPressed = false;

// what one hello built: the ground, the objects, the characters (a switch rebuilds them)
function clearWorld() {
  stage.clear();
  for (const ch of state.chars.values()) stage.removeCharacter(ch);
  state.chars.clear();
}
Object.defineProperty(state, "ground", { get: () => stage.ground });

// --- the socket --------------------------------------------------------------------
const ws = new WebSocket(`ws://${location.host}/ws`);
ws.onmessage = (ev) => {
  const m = JSON.parse(ev.data);
  if (m.type === "hello") {
    clearWorld();  // a second hello: the page switched the model or the terrain
    state.hello = m;
    state.you = m.you;
    keysEl.textContent = keysEl.dataset.keys ?? (keysEl.dataset.keys = keysEl.textContent);
    if (!m.crouch) keysEl.textContent = keysEl.textContent.replace("C crouch", "(no crouch: not in this network's data)");
    state.style = Math.min(state.style ?? 0, Math.max((m.styles ?? []).length - 1, 0));
    if ((m.styles ?? []).length > 1)
      keysEl.textContent += `   1-${Math.min(m.styles.length, 9)} style`;
    stage.buildTerrain(m.terrain);
    stage.buildBoxes(m.boxes);
  } else if (m.type === "recorded") {
    state.recorded = m;
    state.recordedUntil = performance.now() + 4000;
  } else if (m.type === "full") {
    hudEl.textContent = `the playground is full (${m.players} players)`;
  } else if (m.type === "frame" && state.hello && m.world === state.hello.world) {
    state.frame = m;
    state.frames += 1;
    state.lastFrameAt = performance.now();
    const seen = new Set(), c = m.chars, mm = int32s(c.gpos_mm), n = 3 * c.joints;
    c.ids.forEach((id, k) => {
      let ch = state.chars.get(id);
      if (!ch) {
        ch = stage.makeCharacter(state.hello.parents, state.hello.feet, id === m.you);
        state.chars.set(id, ch);
      }
      stage.poseCharacter(ch, Float32Array.from(mm.subarray(k * n, (k + 1) * n), (v) => v * 0.1), c.contacts[k]);
      seen.add(id);
    });
    for (const [id, ch] of state.chars) if (!seen.has(id)) { stage.removeCharacter(ch); state.chars.delete(id); }
    stage.setBoxes(m.boxes.pos, m.boxes.yaw);
    if (m.traj) stage.drawTrajectory(m.traj);
    if (m.root) stage.follow(m.root);
    showHud(m);
  }
};
// base 64 of little-endian int32 (the frame's gpos_mm) -> Int32Array (every platform a
// browser runs on is little-endian)
function int32s(b64) {
  const bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Int32Array(bytes.buffer);
}
ws.onclose = () => { hudEl.textContent = "disconnected from the server"; };

function showHud(m) {
  const h = m.hud, k = m.chars.ids.indexOf(m.you), you = k >= 0 ? { phase: m.chars.phase[k] } : null;
  const hl = state.hello;
  hudEl.textContent = [
    `${h.model} (rig ${h.rig})   characters ${h.characters}${h.switching ? "   switching..." : ""}`,
    hl.models.length > 1 || hl.terrains.length > 1
      ? `M model ${hl.choice.model + 1}/${hl.models.length}   T terrain: ${hl.terrains[hl.choice.terrain] ?? "-"} (${hl.choice.terrain + 1}/${hl.terrains.length})` : "",
    `step ${h.step_ms.toFixed(2)} ms   ${h.fps.toFixed(1)} fps   p99 ${h.p99_interval_ms} ms   late ${h.late}`,
    `memory ${h.rss_mb} MB (peak ${h.peak_mb})   refused ${h.refused}   resets ${h.resets}`,
    `page draws ${stage.drawsPerSecond()}/s${stage.software ? ` (software WebGL, ${Math.round(stage.lastDrawMs ?? 0)} ms a draw: a quarter of the time at most)` : ""}`,
    you ? `phase ${you.phase.toFixed(2)}   gait ${m.gait}${m.active ? "   doing: " + m.active : ""}` : "",
    (hl.styles ?? []).length ? `style ${hl.styles[state.style ?? 0]} (${(state.style ?? 0) + 1}/${hl.styles.length})` : "",
  ].filter((line) => line).join("\n");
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
  // 1..9: a network trained with styles walks in its style 1..9 (blended over 0.5 s)
  const digit = /^Digit([1-9])$/.exec(e.code);
  if (digit && state.hello && Number(digit[1]) <= (state.hello.styles ?? []).length) state.style = Number(digit[1]) - 1;
  if (e.code === "F9" && ws.readyState === 1) { ws.send(JSON.stringify({ type: "record" })); e.preventDefault(); }
  const hl = state.hello;  // M / T: the next model / terrain the server offers
  if (hl && ws.readyState === 1 && !e.repeat) {
    if (e.code === "KeyM" && hl.models.length > 1)
      ws.send(JSON.stringify({ type: "switch", model: (hl.choice.model + 1) % hl.models.length }));
    if (e.code === "KeyT" && hl.terrains.length > 1)
      ws.send(JSON.stringify({ type: "switch", terrain: (hl.choice.terrain + 1) % hl.terrains.length }));
  }
  if (e.code.startsWith("Arrow") || e.code === "Space") e.preventDefault();
});
window.addEventListener("keyup", (e) => keys.delete(e.code));
window.addEventListener("blur", () => keys.clear());
stage.orbitWithMouse();

function gamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected) return p;
  return null;
}

function stick() {
  // stick in the camera's frame: kx to the camera's right, ky forwards
  let kx = 0, ky = 0, run = 0, strafe = 0, crouch = 0, responsive = 0, interact = interactPressed;
  if (keys.has("KeyW") || keys.has("ArrowUp")) ky += 1;
  if (keys.has("KeyS") || keys.has("ArrowDown")) ky -= 1;
  if (keys.has("KeyD") || keys.has("ArrowRight")) kx += 1;
  if (keys.has("KeyA") || keys.has("ArrowLeft")) kx -= 1;
  if (keys.has("ShiftLeft") || keys.has("ShiftRight")) run = 1;
  if (keys.has("KeyQ")) strafe = 1;
  if (keys.has("KeyC")) crouch = 1;
  if (keys.has("KeyV")) responsive = 1;
  const p = gamepad();
  if (p) {
    const dz = (v) => (Math.abs(v) < 0.15 ? 0 : v);
    if (dz(p.axes[0]) || dz(p.axes[1])) { kx = dz(p.axes[0]); ky = -dz(p.axes[1]); }
    view.yaw -= dz(p.axes[2] ?? 0) * 0.04;
    view.pitch = Math.min(1.3, Math.max(0.05, view.pitch + dz(p.axes[3] ?? 0) * 0.02));
    run = Math.max(run, p.buttons[7]?.value ?? 0);
    strafe = Math.max(strafe, p.buttons[6]?.value ?? 0);
    interact = interact || !!p.buttons[0]?.pressed;
    if (p.buttons[8]?.pressed) responsive = 1;  // Back, as in Holden's demo
  }
  const n = Math.hypot(kx, ky);
  if (n > 1) { kx /= n; ky /= n; }
  return { kx, ky, run, strafe, crouch, responsive, interact };
}

function sendInput() {
  if (ws.readyState !== 1) return;
  const s = stick();
  const fwd = stage.forward();
  // the controller's camera frame: +x is the camera direction turned by -90 degrees
  // about Y (with the camera looking along +Z that is world +X, to the screen's left)
  const msg = { type: "input", move: [-s.kx, s.ky], camera: fwd,
    run: s.run, strafe: s.strafe, crouch: s.crouch, responsive: s.responsive, interact: s.interact,
    fps: stage.wantedFps() };
  if ((state.hello?.styles ?? []).length) msg.style = state.style ?? 0;
  ws.send(JSON.stringify(msg));
  interactPressed = false;
}

// the stick goes out 60 times a second whatever the page draws (each input also tells the
// server this page is keeping up, and the frame rate it wants)
setInterval(sendInput, 1000 / 60);

function render() {
  if (stage.renderIfChanged()) {  // (the tests wait for a draw of a frame they know)
    state.rendered = (state.rendered ?? 0) + 1;
    state.drawnFrame = state.frame ? state.frame.frame : -1;
  }
  requestAnimationFrame(render);
}
requestAnimationFrame(render);
