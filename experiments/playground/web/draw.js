// The drawing code shared by the live playground (playground.js) and the recorded
// viewer.html of `play` / `demo_scene` (viewer.js): a three.js stage with the terrain as
// a mesh, shaded boxes, capsule characters (their locked feet in red), the trajectory
// (past blue, future green, with facing arrows), IK targets, a shadow-casting sun and an
// orbit camera. Units: cm, Y up; poses are flat [x, y, z, ...] joint positions.
import * as THREE from "three";

const BOX_COLOURS = { door: 0x9b6b43, box: 0xc98a3c, wall_left: 0xb9b2a6, wall_right: 0xb9b2a6 };
const SOFTWARE_DUTY = 0.25;  // on a software renderer the page draws at most this share of the time

// whether WebGL runs on the CPU (SwiftShader, llvmpipe): then a frame costs the same cores
// as the server's step, so the stage draws fewer triangles and fewer frames (see render)
export function softwareRenderer() {
  const gl = document.createElement("canvas").getContext("webgl2");
  if (!gl) return false;
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|softpipe|software/i.test(name);
}
const up = new THREE.Vector3(0, 1, 0), tmpA = new THREE.Vector3(), tmpB = new THREE.Vector3();
const tmpC = new THREE.Vector3(), tmpQ = new THREE.Quaternion(), tmpM = new THREE.Matrix4();
const IDENTITY = new THREE.Quaternion();
const COLOUR = { bone: new THREE.Color(0xe8e2d8), you: new THREE.Color(0xf2b880), lock: new THREE.Color(0xe0403a) };

export class Stage {
  // options.quality "high": full geometry, antialiasing and every frame even on a software
  // renderer (the recorded viewer, screenshots); otherwise a software renderer gets the
  // light profile
  constructor(canvas, options = {}) {
    this.canvas = canvas;
    const soft = (this.software = options.quality !== "high" && softwareRenderer());
    this.ball = new THREE.SphereGeometry(1, soft ? 6 : 12, soft ? 4 : 8);
    this.unit = new THREE.CylinderGeometry(1, 1, 1, soft ? 6 : 10);
    this.nextRenderAt = 0;  // software renderer: the earliest time of the next draw (ms)
    this.draws = [];  // the times of recent draws (ms), for drawsPerSecond
    const r = (this.renderer = new THREE.WebGLRenderer({ canvas, antialias: !soft, preserveDrawingBuffer: true }));
    r.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    r.shadowMap.enabled = true;
    r.shadowMap.type = THREE.PCFShadowMap;
    const scene = (this.scene = new THREE.Scene());
    scene.background = new THREE.Color(0xcfd8e3);
    scene.fog = new THREE.Fog(0xcfd8e3, 1500, 4000);
    this.camera = new THREE.PerspectiveCamera(50, 1, 5, 10000);
    scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.2));
    const sun = (this.sun = new THREE.DirectionalLight(0xffffff, 2.2));
    sun.position.set(300, 800, -200);
    sun.castShadow = true;
    sun.shadow.mapSize.set(soft ? 1024 : 2048, soft ? 1024 : 2048);
    Object.assign(sun.shadow.camera, { left: -600, right: 600, top: 600, bottom: -600, near: 10, far: 2500 });
    scene.add(sun, sun.target);
    this.view = { yaw: Math.PI, pitch: 0.35, dist: 520, target: new THREE.Vector3(0, 90, 0) };
    this.ground = [];
    this.boxes = [];
    this.characters = new Set();  // drawn as two instanced meshes (makeCharacter)
    this.balls = this.sticks = null;
    this.needsRender = true;  // something moved since the last render
    this.materials = {
      body: new THREE.MeshStandardMaterial({ color: 0xffffff, roughness: 0.55 }),  // x instance colour
      past: new THREE.MeshBasicMaterial({ color: 0x3060c0 }),
      future: new THREE.MeshBasicMaterial({ color: 0x20a050 }),
      target: new THREE.MeshBasicMaterial({ color: 0xff3030 }),
    };
    this.trajGroup = new THREE.Group();
    this.trajMarks = [];
    this.targetMarks = [];
    scene.add(this.trajGroup);
    this.resize();
    window.addEventListener("resize", () => this.resize());
  }

  resize() {
    const w = window.innerWidth, h = window.innerHeight;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  // the terrain: {x: [nx], z: [nz], h: [nz * nx]} sample centres and heights (cm)
  buildTerrain(t) {
    const nx = t.x.length, nz = t.z.length;
    const geo = new THREE.PlaneGeometry(1, 1, nx - 1, nz - 1);
    const pos = geo.attributes.position;
    for (let iz = 0; iz < nz; iz++) for (let ix = 0; ix < nx; ix++) {
      const k = iz * nx + ix;
      pos.setXYZ(k, t.x[ix], t.h[k], t.z[iz]);
    }
    geo.computeVertexNormals();
    const mesh = new THREE.Mesh(geo, new THREE.MeshStandardMaterial({ color: 0x9aa88a, roughness: 0.95,
      side: THREE.DoubleSide }));
    mesh.receiveShadow = true;
    const grid = new THREE.GridHelper(4000, 40, 0x6b7a60, 0x7f8d74);
    grid.position.y = Math.min(...t.h) - 0.5;
    this.scene.add(mesh, grid);
    this.ground = [mesh, grid];
    this.needsRender = true;
  }

  // boxes: {names: [B], half: [[hx, hy, hz], ...]}; placed each frame by setBoxes
  buildBoxes(b) {
    this.boxes = b.half.map((half, i) => {
      const [hx, hy, hz] = half, name = b.names ? b.names[i] : "";
      const colour = BOX_COLOURS[name] ?? (name.startsWith("chair") ? 0x5f7fa6 : 0xaaaaaa);
      const m = new THREE.Mesh(new THREE.BoxGeometry(2 * hx, 2 * hy, 2 * hz),
        new THREE.MeshStandardMaterial({ color: colour, roughness: 0.7 }));
      m.castShadow = m.receiveShadow = true;
      this.scene.add(m);
      return m;
    });
  }

  // centres: flat [x, y, z] per box; yaws: [B] radians about +Y
  setBoxes(centres, yaws) {
    yaws.forEach((yaw, i) => {
      const b = this.boxes[i];
      if (!b) return;
      b.position.set(centres[3 * i], centres[3 * i + 1], centres[3 * i + 2]);
      b.rotation.set(0, yaw, 0);
    });
    this.needsRender = true;
  }

  // everything a world built: the ground, the objects (characters are the caller's)
  clear() {
    const drop = (o) => { this.scene.remove(o); o.geometry?.dispose?.(); };
    this.ground.forEach(drop);
    this.boxes.forEach(drop);
    this.ground = [];
    this.boxes = [];
  }

  // a capsule character of a rig: parents [J], feet [heel, toe, heel, toe] joint indices.
  // Every character's joints are instances of ONE sphere mesh and its bones of ONE
  // cylinder mesh (instanced, coloured per instance), so a crowd of 64 costs a few draw
  // calls rather than thousands; render() packs the posed characters into them.
  makeCharacter(parents, feet, mine) {
    const c = { parents, feet, mine, joints: parents.map((_, j) => j),
      bones: parents.map((p, j) => [j, p]).filter(([, p]) => p >= 0), gpos: null, contacts: null };
    this.characters.add(c);
    this.needsRender = true;
    return c;
  }

  removeCharacter(c) { this.characters.delete(c); this.needsRender = true; }

  // gpos: flat joint positions; contacts: [4] foot contact weights (locked > 0.5)
  poseCharacter(c, gpos, contacts) {
    c.gpos = gpos;
    c.contacts = contacts;
    this.needsRender = true;
  }

  // the instanced meshes with room for `balls` joints and `sticks` bones (grown by doubling)
  _instances(balls, sticks) {
    const grow = (mesh, geo, n) => {
      if (mesh && mesh.instanceMatrix.count >= n) return mesh;
      if (mesh) { this.scene.remove(mesh); mesh.dispose(); }
      const m = new THREE.InstancedMesh(geo, this.materials.body, Math.max(64, 2 * n));
      m.castShadow = true;
      m.frustumCulled = false;  // the instances move every frame: no stale bounding sphere
      m.setColorAt(0, COLOUR.bone);
      this.scene.add(m);
      return m;
    };
    this.balls = grow(this.balls, this.ball, balls);
    this.sticks = grow(this.sticks, this.unit, sticks);
  }

  _packCharacters() {
    let nb = 0, ns = 0;
    for (const c of this.characters) if (c.gpos) { nb += c.joints.length; ns += c.bones.length; }
    this._instances(nb, ns);
    const B = this.balls, S = this.sticks, one = new THREE.Vector3(1, 1, 1);
    let ib = 0, is = 0;
    for (const c of this.characters) {
      if (!c.gpos) continue;
      const g = c.gpos, p = (j, v) => v.set(g[3 * j], g[3 * j + 1], g[3 * j + 2]);
      const colour = c.mine ? COLOUR.you : COLOUR.bone;
      const locked = new Map(c.feet.map((j, i) => [j, c.contacts && c.contacts[i] > 0.5]));
      for (const j of c.joints) {
        const lock = locked.get(j);
        tmpM.compose(p(j, tmpA), IDENTITY, one.setScalar(lock ? 5 : 3.2));
        B.setMatrixAt(ib, tmpM);
        B.setColorAt(ib++, lock ? COLOUR.lock : colour);
      }
      for (const [j, k] of c.bones) {
        p(j, tmpA); p(k, tmpB);
        const len = tmpA.distanceTo(tmpB);
        tmpC.copy(tmpA).add(tmpB).multiplyScalar(0.5);
        tmpQ.setFromUnitVectors(up, tmpA.sub(tmpB).normalize());
        tmpM.compose(tmpC, tmpQ, one.set(2.6, Math.max(len, 0.01), 2.6));
        S.setMatrixAt(is, tmpM);
        S.setColorAt(is++, colour);
      }
    }
    for (const m of [B, S]) {
      m.instanceMatrix.needsUpdate = true;
      if (m.instanceColor) m.instanceColor.needsUpdate = true;
    }
    B.count = ib;
    S.count = is;
  }

  // a trajectory: {pos: flat [x, y, z] points, dir: flat facing vectors or null};
  // the first `past` points are drawn blue, the rest green
  drawTrajectory(tr, past = tr.pos.length / 6) {
    this.needsRender = true;
    const n = tr.pos.length / 3;
    while (this.trajMarks.length < n) {
      const m = new THREE.Mesh(this.ball, this.materials.past);
      m.scale.setScalar(3);
      const arrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 18, 0x3060c0, 6, 4);
      this.trajGroup.add(m, arrow);
      this.trajMarks.push([m, arrow]);
    }
    this.trajMarks.forEach(([m, arrow], i) => {
      m.visible = arrow.visible = i < n;
      if (i >= n) return;
      const isPast = i < past;
      m.material = isPast ? this.materials.past : this.materials.future;
      arrow.setColor(isPast ? 0x3060c0 : 0x20a050);
      m.position.set(tr.pos[3 * i], tr.pos[3 * i + 1] + 1, tr.pos[3 * i + 2]);
      arrow.position.copy(m.position);
      if (tr.dir) arrow.setDirection(tmpA.set(tr.dir[3 * i], 0, tr.dir[3 * i + 2]).normalize());
      arrow.visible = !!tr.dir;
    });
  }

  // IK targets: flat [x, y, z] per effector, weights [E]; shown while the weight is > 0
  drawTargets(pos, w) {
    this.needsRender = true;
    while (this.targetMarks.length < w.length) {
      const m = new THREE.Mesh(this.ball, this.materials.target);
      this.scene.add(m);
      this.targetMarks.push(m);
    }
    this.targetMarks.forEach((m, e) => {
      m.visible = e < w.length && w[e] > 0;
      if (!m.visible) return;
      m.position.set(pos[3 * e], pos[3 * e + 1], pos[3 * e + 2]);
      m.scale.setScalar(2 + 4 * w[e]);
    });
  }

  // the camera and the sun follow a root [x, y, z] (eased by `ease` in [0, 1])
  follow(root, ease = 0.15) {
    this.view.target.lerp(new THREE.Vector3(root[0], root[1] + 90, root[2]), ease);
    this.sun.position.set(root[0] + 300, 800, root[2] - 200);
    this.sun.target.position.set(root[0], 0, root[2]);
  }

  // mouse drag orbits, the wheel zooms
  orbitWithMouse() {
    let drag = null;
    const v = this.view, cv = this.canvas;
    cv.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; cv.setPointerCapture(e.pointerId); });
    cv.addEventListener("pointerup", () => { drag = null; });
    cv.addEventListener("pointermove", (e) => {
      if (!drag) return;
      v.yaw -= (e.clientX - drag[0]) * 0.006;
      v.pitch = Math.min(1.3, Math.max(0.05, v.pitch + (e.clientY - drag[1]) * 0.004));
      drag = [e.clientX, e.clientY];
    });
    cv.addEventListener("wheel", (e) => { v.dist = Math.min(2500, Math.max(150, v.dist * Math.exp(e.deltaY * 0.001))); });
  }

  // the camera's horizontal forward direction [x, z]
  forward() { return [-Math.sin(this.view.yaw), -Math.cos(this.view.yaw)]; }

  // render only when a pose, an object or the camera changed since the last render (a
  // page whose server sends 60 frames a second draws at most 60 a second). On a software
  // renderer a draw takes the CPU the server steps on, so after a draw of d ms the next
  // waits (1 / SOFTWARE_DUTY - 1) d: the page draws at most a quarter of the time.
  renderIfChanged() {
    const now = performance.now();
    const v = this.view, key = [v.yaw, v.pitch, v.dist, v.target.x, v.target.y, v.target.z,
      this.canvas.width, this.canvas.height].join(" ");
    if (!this.needsRender && key === this._drawnView) return false;
    if (now < this.nextRenderAt) return false;
    this._drawnView = key;
    this.render();
    if (this.software) {  // the draw is done when a pixel can be read back
      const gl = this.renderer.getContext();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
      const end = performance.now();
      this.lastDrawMs = end - now;
      this.nextRenderAt = end + this.lastDrawMs * (1 / SOFTWARE_DUTY - 1);
    }
    return true;
  }

  // the frames a second worth sending this page: 60, or on a software renderer about
  // the rate it draws at (at least 10, so the HUD and the tests still follow the frames)
  wantedFps() {
    if (!this.software || !this.lastDrawMs) return 60;
    return Math.round(Math.min(60, Math.max(10, 1000 * SOFTWARE_DUTY / this.lastDrawMs)));
  }

  // draws in the last second
  drawsPerSecond() {
    const now = performance.now();
    while (this.draws.length && this.draws[0] < now - 1000) this.draws.shift();
    return this.draws.length;
  }

  render() {
    this._packCharacters();
    this.needsRender = false;
    this.draws.push(performance.now());
    const v = this.view, t = v.target;
    this.camera.position.set(t.x + v.dist * Math.sin(v.yaw) * Math.cos(v.pitch),
      t.y + v.dist * Math.sin(v.pitch), t.z + v.dist * Math.cos(v.yaw) * Math.cos(v.pitch));
    this.camera.lookAt(t);
    this.renderer.render(this.scene, this.camera);
  }
}
