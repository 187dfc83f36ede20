"""A self-contained HTML viewer of a run: the skeleton over the terrain with its path.

One file, no network access: the data is embedded as JSON and drawn on a 2D canvas with
a small perspective camera that follows the character (drag to orbit, wheel to zoom).
Play/pause, a frame slider and a speed menu; feet turn orange while locked; objects as
wireframe boxes and IK targets as red crosses when given. ``viewer.html#f=120`` opens
paused at frame 120. After its first draw the page sets ``<body data-frames-drawn="N">``
(tests read it back).
"""

from __future__ import annotations

import json

import numpy as np

from pfnn_jax.io.atomic import write_text
from pfnn_jax.terrain import grid_xz

PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
canvas{display:block}body{margin:0;overflow:hidden;background:#1d2126;color:#dde;font:13px sans-serif}
#bar{position:fixed;left:0;right:0;bottom:0;padding:8px;background:#0008;display:flex;gap:10px;align-items:center}
#slider{flex:1}#info{position:fixed;left:8px;top:6px;white-space:pre}button,select{font:13px sans-serif}
</style></head>
<body data-frames-drawn="0">
<canvas id="view"></canvas>
<div id="info"></div>
<div id="bar"><button id="play">Pause</button>
<input id="slider" type="range" min="0" value="0"><span id="fno"></span>
<select id="speed"><option value="0.25">0.25x</option><option value="0.5">0.5x</option>
<option value="1" selected>1x</option><option value="2">2x</option></select></div>
<script>
const D = __DATA__;
const cv = document.getElementById('view'), cx = cv.getContext('2d');
const slider = document.getElementById('slider'), btn = document.getElementById('play');
const info = document.getElementById('info'), fno = document.getElementById('fno');
const T = D.frames, J = D.parents.length;
slider.max = T - 1;
const H = new URLSearchParams(location.hash.slice(1));  // e.g. viewer.html#f=120 (paused there)
let frame = Math.min(parseInt(H.get('f') || '0') || 0, T - 1), playing = !H.has('f');
let yaw = 0.6, pitch = 0.35, dist = 450, drawn = 0, last = null, acc = 0;
function resize(){ cv.width = innerWidth; cv.height = innerHeight; }
addEventListener('resize', resize); resize();
function P(f, j){ const k = (f*J + j)*3; return [D.pos[k], D.pos[k+1], D.pos[k+2]]; }
function camera(f){
  const r = [D.root[f*3], D.root[f*3+1] + 90, D.root[f*3+2]];
  const eye = [r[0] + dist*Math.cos(pitch)*Math.sin(yaw), r[1] + dist*Math.sin(pitch),
               r[2] + dist*Math.cos(pitch)*Math.cos(yaw)];
  const fw = norm(sub(r, eye)), rt = norm(cross(fw, [0,1,0])), up = cross(rt, fw);
  return {eye, fw, rt, up};
}
function sub(a,b){return [a[0]-b[0],a[1]-b[1],a[2]-b[2]];}
function dot(a,b){return a[0]*b[0]+a[1]*b[1]+a[2]*b[2];}
function cross(a,b){return [a[1]*b[2]-a[2]*b[1],a[2]*b[0]-a[0]*b[2],a[0]*b[1]-a[1]*b[0]];}
function norm(a){const n=Math.hypot(a[0],a[1],a[2])||1;return [a[0]/n,a[1]/n,a[2]/n];}
function proj(c, p){
  const d = sub(p, c.eye), z = dot(d, c.fw);
  if (z < 1) return null;
  const s = 0.9*cv.height / z;
  return [cv.width/2 + dot(d, c.rt)*s, cv.height/2 - dot(d, c.up)*s, z];
}
function line(c, a, b){
  const p = proj(c, a), q = proj(c, b);
  if (!p || !q) return;
  cx.beginPath(); cx.moveTo(p[0], p[1]); cx.lineTo(q[0], q[1]); cx.stroke();
}
function terrainLines(c){
  const t = D.terrain, n = t.nx, m = t.nz;
  const lo = t.hmin, span = Math.max(t.hmax - t.hmin, 1);
  for (let i = 0; i < m; i++) for (let j = 0; j < n; j++) {
    const h = t.h[i*n + j], p = [t.x[j], h, t.z[i]];
    const g = Math.round(70 + 90*(h - lo)/span);
    cx.strokeStyle = `rgb(${g},${g+10},${g+20})`;
    if (j + 1 < n) line(c, p, [t.x[j+1], t.h[i*n + j + 1], t.z[i]]);
    if (i + 1 < m) line(c, p, [t.x[j], t.h[(i+1)*n + j], t.z[i+1]]);
  }
}
function draw(){
  const f = frame, c = camera(f);
  cx.fillStyle = '#1d2126'; cx.fillRect(0, 0, cv.width, cv.height);
  cx.lineWidth = 1; terrainLines(c);
  cx.strokeStyle = '#4fa3ff'; cx.lineWidth = 2;  // path
  for (let k = 1; k < T; k++) {
    const a = [D.root[(k-1)*3], D.root[(k-1)*3+1] + 1, D.root[(k-1)*3+2]];
    const b = [D.root[k*3], D.root[k*3+1] + 1, D.root[k*3+2]];
    line(c, a, b);
  }
  if (D.boxes) {  // objects: wireframe boxes (yaw about +Y)
    const B = D.boxes.half.length;
    cx.lineWidth = 2; cx.strokeStyle = '#e0b050';
    for (let b = 0; b < B; b++) {
      const k = (f*B + b)*3, c0 = [D.boxes.centre[k], D.boxes.centre[k+1], D.boxes.centre[k+2]];
      const y = D.boxes.yaw[f*B + b], h = D.boxes.half[b], cs = Math.cos(y), sn = Math.sin(y);
      const V = [];
      for (const sx of [-1, 1]) for (const sy of [-1, 1]) for (const sz of [-1, 1]) {
        const lx = sx*h[0], lz = sz*h[2];
        V.push([c0[0] + cs*lx + sn*lz, c0[1] + sy*h[1], c0[2] - sn*lx + cs*lz]);
      }
      for (const [a, b2] of [[0,1],[2,3],[4,5],[6,7],[0,2],[1,3],[4,6],[5,7],[0,4],[1,5],[2,6],[3,7]])
        line(c, V[a], V[b2]);
    }
  }
  if (D.targets) {  // IK targets while active
    cx.strokeStyle = '#ff5050'; cx.lineWidth = 2;
    for (let e = 0; e < D.targets.n; e++) {
      if (D.targets.w[f*D.targets.n + e] <= 0) continue;
      const k = (f*D.targets.n + e)*3, p = [D.targets.pos[k], D.targets.pos[k+1], D.targets.pos[k+2]];
      line(c, [p[0]-6, p[1], p[2]], [p[0]+6, p[1], p[2]]);
      line(c, [p[0], p[1]-6, p[2]], [p[0], p[1]+6, p[2]]);
    }
  }
  cx.lineWidth = 4; cx.strokeStyle = '#f2f2f2';
  for (let j = 1; j < J; j++) line(c, P(f, D.parents[j]), P(f, j));
  for (let s = 0; s < 2; s++) {  // feet: orange while locked
    const lk = D.lock[f*2 + s];
    cx.fillStyle = `rgb(${Math.round(120 + 135*lk)},${Math.round(200 - 60*lk)},${Math.round(255 - 235*lk)})`;
    for (const j of D.feet[s]) {
      const p = proj(c, P(f, j));
      if (p) { cx.beginPath(); cx.arc(p[0], p[1], 5, 0, 7); cx.fill(); }
    }
  }
  info.textContent = `${D.title}\\nframe ${f+1}/${T}  phase ${(D.phase[f]).toFixed(2)} rad\\n` +
    `contacts ${[0,1,2,3].map(k => D.contacts[f*4+k].toFixed(2)).join(' ')}`;
  slider.value = f; fno.textContent = `${f+1}/${T}`;
  drawn++; document.body.dataset.framesDrawn = drawn;
}
function tick(ts){
  if (last !== null && playing) {
    acc += (ts - last) / 1000 * D.fps * parseFloat(document.getElementById('speed').value);
    const step = Math.floor(acc); acc -= step; frame = (frame + step) % T;
  }
  last = ts; draw(); requestAnimationFrame(tick);
}
btn.textContent = playing ? 'Pause' : 'Play';
btn.onclick = () => { playing = !playing; btn.textContent = playing ? 'Pause' : 'Play'; };
slider.oninput = () => { frame = parseInt(slider.value); playing = false; btn.textContent = 'Play'; draw(); };
let drag = null;
cv.onmousedown = e => drag = [e.clientX, e.clientY];
onmouseup = () => drag = null;
onmousemove = e => { if (!drag) return; yaw -= (e.clientX - drag[0])*0.01;
  pitch = Math.min(1.4, Math.max(0.05, pitch + (e.clientY - drag[1])*0.01)); drag = [e.clientX, e.clientY]; };
cv.onwheel = e => { dist = Math.min(3000, Math.max(100, dist*(1 + e.deltaY*0.001))); };
draw(); requestAnimationFrame(tick);
</script></body></html>
"""


def terrain_patch(terrain, root_pos, margin=300.0, max_lines=60):
    """Heights on a grid covering the path plus ``margin`` cm, at most ``max_lines`` per side."""
    x, z = grid_xz(terrain)
    lo, hi = root_pos.min(0) - margin, root_pos.max(0) + margin
    xi = np.nonzero((x >= lo[0]) & (x <= hi[0]))[0]
    zi = np.nonzero((z >= lo[2]) & (z <= hi[2]))[0]
    if len(xi) < 2:
        xi = np.array([0, len(x) - 1])
    if len(zi) < 2:
        zi = np.array([0, len(z) - 1])
    xi = xi[np.linspace(0, len(xi) - 1, min(max_lines, len(xi))).astype(int)]
    zi = zi[np.linspace(0, len(zi) - 1, min(max_lines, len(zi))).astype(int)]
    h = np.asarray(terrain.heights)[np.ix_(zi, xi)]
    return {"x": np.round(x[xi], 1).tolist(), "z": np.round(z[zi], 1).tolist(),
            "h": np.round(h, 1).ravel().tolist(), "nx": len(xi), "nz": len(zi),
            "hmin": float(h.min()), "hmax": float(h.max())}


def write_viewer(path, *, gpos, rig, root_pos, contacts, lock, phase, terrain, title="pfnn-jax",
                 fps=60.0, boxes=None, targets=None):
    """Write the viewer page for a run (arrays as in ``trace.npz``) of a character on
    ``rig`` (its bones, and its heel/toe joints coloured while locked); atomic.

    ``boxes``: optional {"centre": (T, B, 3), "yaw": (T, B), "half": (B, 3)} drawn as
    moving wireframe boxes; ``targets``: optional {"pos": (T, E, 3), "w": (T, E)} IK
    targets drawn as crosses while their weight is > 0."""
    gpos = np.asarray(gpos, np.float64)
    root_pos = np.asarray(root_pos, np.float64)
    parents = rig.parents
    lh, lt, rh, rt = rig.contact_joints
    feet = ((lh, lt), (rh, rt))
    data = {
        "title": title, "fps": fps, "frames": int(gpos.shape[0]),
        "parents": [int(p) for p in parents], "feet": [list(f) for f in feet],
        "pos": np.round(gpos, 1).ravel().tolist(), "root": np.round(root_pos, 1).ravel().tolist(),
        "contacts": np.round(np.asarray(contacts, np.float64), 2).ravel().tolist(),
        "lock": np.round(np.asarray(lock, np.float64), 2).ravel().tolist(),
        "phase": np.round(np.asarray(phase, np.float64), 3).tolist(),
        "terrain": terrain_patch(terrain, root_pos),
        "boxes": None if boxes is None else {
            "centre": np.round(np.asarray(boxes["centre"], np.float64), 1).ravel().tolist(),
            "yaw": np.round(np.asarray(boxes["yaw"], np.float64), 3).ravel().tolist(),
            "half": np.asarray(boxes["half"], np.float64).tolist()},
        "targets": None if targets is None else {
            "pos": np.round(np.asarray(targets["pos"], np.float64), 1).ravel().tolist(),
            "w": np.round(np.asarray(targets["w"], np.float64), 2).ravel().tolist(),
            "n": int(np.asarray(targets["w"]).shape[-1])},
    }
    html = PAGE.replace("__TITLE__", title.replace("<", "&lt;")).replace(
        "__DATA__", json.dumps(data, separators=(",", ":")).replace("</", "<\\/"))
    return write_text(path, html)
