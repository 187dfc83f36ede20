// The recorded viewer (viewer.html of `play`, `demo_scene` and the playground's
// recordings): plays the run embedded as window.VIEWER_DATA (experiments/viewer.py) on
// the playground's stage (draw.js). Play / pause, a frame slider, a speed menu, drag to
// orbit, wheel to zoom; viewer.html#f=120 opens paused at frame 120. After each draw the
// page sets <body data-frames-drawn="N"> (tests read it back).
import { Stage } from "./draw.js";

const D = window.VIEWER_DATA;
const T = D.frames, J = D.parents.length;
const stage = new Stage(document.getElementById("view"), { quality: "high" });  // no server shares the CPU
stage.orbitWithMouse();
stage.view.yaw = 0.6;
stage.view.dist = 450;
stage.buildTerrain(D.terrain);
const B = D.boxes ? D.boxes.half.length : 0;
if (B) stage.buildBoxes({ names: D.boxes.names, half: D.boxes.half });
const feet = [D.feet[0][0], D.feet[0][1], D.feet[1][0], D.feet[1][1]];
const character = stage.makeCharacter(D.parents, feet, true);
const E = D.targets ? D.targets.n : 0;

const slider = document.getElementById("slider"), btn = document.getElementById("play");
const info = document.getElementById("info"), fno = document.getElementById("fno");
slider.max = T - 1;
const H = new URLSearchParams(location.hash.slice(1));
let frame = Math.min(parseInt(H.get("f") || "0") || 0, T - 1), playing = !H.has("f");
let drawn = 0, last = null, acc = 0, snapped = false;

function draw() {
  const f = frame;
  const lock = D.lock.slice(2 * f, 2 * f + 2), c = D.contacts.slice(4 * f, 4 * f + 4);
  const contacts = [Math.max(c[0], lock[0]), Math.max(c[1], lock[0]), Math.max(c[2], lock[1]),
    Math.max(c[3], lock[1])];
  stage.poseCharacter(character, D.pos.slice(3 * J * f, 3 * J * (f + 1)), contacts);
  if (B) stage.setBoxes(D.boxes.centre.slice(3 * B * f, 3 * B * (f + 1)), D.boxes.yaw.slice(B * f, B * (f + 1)));
  if (E) stage.drawTargets(D.targets.pos.slice(3 * E * f, 3 * E * (f + 1)), D.targets.w.slice(E * f, E * (f + 1)));
  // the path as Holden's demo draws the trajectory: a second back to a second ahead,
  // every 10th frame (past blue, ahead green)
  const pos = [];
  let past = 0;
  for (let k = f - 60; k <= f + 50; k += 10) {
    if (k < 0 || k >= T) continue;
    if (k < f) past++;
    pos.push(D.root[3 * k], D.root[3 * k + 1], D.root[3 * k + 2]);
  }
  stage.drawTrajectory({ pos, dir: null }, past);
  const root = [D.root[3 * f], D.root[3 * f + 1], D.root[3 * f + 2]];
  stage.follow(root, snapped ? 0.2 : 1.0);
  snapped = true;
  stage.render();
  info.textContent = `${D.title}\nframe ${f + 1}/${T}  phase ${D.phase[f].toFixed(2)} rad\n` +
    `contacts ${c.map((x) => x.toFixed(2)).join(" ")}`;
  slider.value = f;
  fno.textContent = `${f + 1}/${T}`;
  drawn++;
  document.body.dataset.framesDrawn = drawn;
}

function tick(ts) {
  if (last !== null && playing) {
    acc += (ts - last) / 1000 * D.fps * parseFloat(document.getElementById("speed").value);
    const step = Math.floor(acc);
    acc -= step;
    frame = (frame + step) % T;
  }
  last = ts;
  draw();
  requestAnimationFrame(tick);
}
btn.textContent = playing ? "Pause" : "Play";
btn.onclick = () => { playing = !playing; btn.textContent = playing ? "Pause" : "Play"; };
slider.oninput = () => { frame = parseInt(slider.value); playing = false; btn.textContent = "Play"; draw(); };
draw();
requestAnimationFrame(tick);
