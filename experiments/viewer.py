"""A self-contained HTML viewer of a run: the character over the terrain with its path.

One file, no network access. With three.js installed (``make setup``), the page draws
with the playground's own stage (``experiments/playground/web/draw.js`` and
``viewer.js``, inlined with three.js and loaded as modules from blob URLs): shaded
capsules, the terrain as a mesh, shaded moving objects, shadows, the path a second back
and ahead (Holden's trajectory, every 10th frame), locked feet in red, IK targets as red
spheres. Without three.js it falls back to a 2D canvas drawing of the same data (a note
on the page says so). Play/pause, a frame slider and a speed menu; drag to orbit, wheel
to zoom; ``viewer.html#f=120`` opens paused at frame 120. After each draw the page sets
``<body data-frames-drawn="N">`` (tests read it back).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from pfnn_jax.base.atomic import write_text
from pfnn_jax.geometry.terrain import grid_xz

WEB = Path(__file__).resolve().parent / "playground" / "web"
# the playback controls, the same in the 3D and the 2D page (viewer.js / the 2D script read them)
BAR = """<div id="bar"><button id="play">Pause</button>
<input id="slider" type="range" min="0" value="0"><span id="fno"></span>
<select id="speed"><option value="0.25">0.25x</option><option value="0.5">0.5x</option>
<option value="1" selected>1x</option><option value="2">2x</option></select></div>"""
THREE_BUILD = WEB / "node_modules" / "three" / "build"

PAGE_3D = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
html,body{margin:0;height:100%;overflow:hidden;background:#cfd8e3;font:13px system-ui,sans-serif}
#view{position:absolute;inset:0;width:100%;height:100%}
#bar{position:fixed;left:0;right:0;bottom:0;padding:8px;background:#0008;display:flex;gap:10px;
align-items:center;color:#eef}
#slider{flex:1}#info{position:fixed;left:10px;top:10px;padding:8px 10px;white-space:pre;color:#e8eef6;
background:rgba(20,24,32,.72);border-radius:6px;pointer-events:none}
button,select{font:13px system-ui,sans-serif}
</style></head>
<body data-frames-drawn="0">
<canvas id="view"></canvas>
<div id="info">loading...</div>
__BAR__
<script>
const D = __DATA__;
window.VIEWER_DATA = D;
</script>
<script>const SRC = __SOURCES__;</script>
<script type="module">
// three.js, the stage and the viewer inlined above, loaded as modules from blob URLs
const u = (t) => URL.createObjectURL(new Blob([t], { type: "text/javascript" }));
try {
  const core = u(SRC.core);
  const three = u(SRC.three.replaceAll("./three.core.js", core));
  const draw = u(SRC.draw.replace('from "three"', `from "${three}"`));
  await import(u(SRC.viewer.replace('from "./draw.js"', `from "${draw}"`)));
} catch (e) {
  document.getElementById("info").textContent = `cannot draw: ${e.message} (needs WebGL)`;
}
</script></body></html>
"""


@functools.lru_cache(maxsize=1)
def three_sources() -> dict | None:
    """The inlined sources of the 3D page (three.js, draw.js, viewer.js), or None when
    three.js is not installed."""
    core, module = THREE_BUILD / "three.core.js", THREE_BUILD / "three.module.js"
    if not (core.is_file() and module.is_file()):
        return None
    return {"core": core.read_text(), "three": module.read_text(),
            "draw": (WEB / "draw.js").read_text(), "viewer": (WEB / "viewer.js").read_text()}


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
<div style="position:fixed;right:8px;top:6px;color:#99a">2D view: three.js is not installed (make setup)</div>
__BAR__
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


def _script_json(value) -> str:
    """JSON safe inside a <script> element: every "<" escaped (no "</script>" or "<!--")."""
    return json.dumps(value, separators=(",", ":")).replace("<", "\\u003c")


def write_viewer(path, *, gpos, rig, root_pos, contacts, lock, phase, terrain, title="pfnn-jax",
                 fps=60.0, boxes=None, targets=None, three=True):
    """Write the viewer page for a run (arrays as in ``trace.npz``) of a character on
    ``rig`` (its bones, and its heel/toe joints coloured while locked); atomic.

    ``boxes``: optional {"centre": (T, B, 3), "yaw": (T, B), "half": (B, 3), "names": [B]
    (optional, for their colours)} drawn as moving shaded boxes; ``targets``: optional
    {"pos": (T, E, 3), "w": (T, E)} IK targets drawn while their weight is > 0.
    ``three=False`` (or three.js not installed) writes the 2D canvas page."""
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
            "half": np.asarray(boxes["half"], np.float64).tolist(),
            "names": [str(n) for n in boxes.get("names", [])] or None},
        "targets": None if targets is None else {
            "pos": np.round(np.asarray(targets["pos"], np.float64), 1).ravel().tolist(),
            "w": np.round(np.asarray(targets["w"], np.float64), 2).ravel().tolist(),
            "n": int(np.asarray(targets["w"]).shape[-1])},
    }
    sources = three_sources() if three else None
    page = PAGE if sources is None else PAGE_3D.replace(
        "__SOURCES__", _script_json(sources))
    page = page.replace("__BAR__", BAR, 1)
    html = page.replace("__TITLE__", title.replace("&", "&amp;").replace("<", "&lt;"), 1).replace(
        "__DATA__", _script_json(data), 1)
    return write_text(path, html)
