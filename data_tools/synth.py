"""The embedded default dataset: procedural locomotion on Holden's 31-joint skeleton.

    python -m data_tools.synth --out DIR [--minutes M] [--seed S]

Writes ``clipNNN.bvh`` (60 fps, CMU units, so Holden's scale 5.6444 turns them into
centimetres like his data), Holden-format labels beside each (``.phase``, ``.gait`` with
his 8 columns, ``_footsteps.txt``), ``clipNNN_terrain.txt`` (the heightmap the clip
walks on, in Holden's text format: rows of heights in cm, ``HSCALE`` cm per sample) and
``synth.json`` (what was generated). Same seed, same bytes.

How a clip is made (all in the character's own units, cm and 60 fps frames):

1. a control script of segments (stand, walk, jog, crouch-walk) with target speeds and
   turning rates, integrated into a smooth root trajectory with starts, stops and turns;
2. a phase that advances at a gait- and speed-dependent cadence (and slowly while
   standing, as in Holden's labels); the right foot touches down at phase 0 and the
   left at 0.5 (the order of Holden's ``_footsteps.txt``);
3. footprints on the terrain at each touch-down, planted during stance and carried on
   an arc during swing, with the hips following the terrain under the feet;
4. the legs solved with the project's own two-bone IK (``pfnn_jax.solvers.ik``) as corrections
   to local rotations, the feet aligned to the facing, the spine, arms and head animated
   from the phase (arm swing opposite to the legs, lean with speed and crouch).

Ground truth: phase and contacts come from the generator (the footstep schedule).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import atomic, outputs
from pfnn_jax.base.errors import InputError, guard
from pfnn_jax.body.skeleton import CMU31_NAMES, CMU31_PARENTS, fk
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import HOLDEN_HSCALE, bilinear
from pfnn_jax.geometry.vec import rotate_yaw
from pfnn_jax.io import bvh
from pfnn_jax.solvers import ik

CM_PER_UNIT = 5.6444  # Holden's to_meters: CMU units -> centimetres
FPS = 60.0
HSCALE = HOLDEN_HSCALE  # cm per heightmap sample (Holden's hscale)

# Rest offsets in cm: a 175 cm character facing +Z, left at +X, arms in a T-pose.
_OFF = {
    "Hips": (0, 95, 0), "LHipJoint": (0, 0, 0), "LeftUpLeg": (9, -6, 0), "LeftLeg": (0, -42, 0),
    "LeftFoot": (0, -41, 0), "LeftToeBase": (0, -2, 13),
    "LowerBack": (0, 2, 0), "Spine": (0, 14, 0), "Spine1": (0, 14, 0), "Neck": (0, 10, 0),
    "Neck1": (0, 6, 0), "Head": (0, 8, 0),
    "LeftShoulder": (3, 8, 0), "LeftArm": (14, 0, 0), "LeftForeArm": (28, 0, 0),
    "LeftHand": (26, 0, 0), "LeftFingerBase": (4, 0, 0), "LeftHandIndex1": (4, 0, 0),
    "LThumb": (2, 0, 3),
}


def rest_offsets():
    off = []
    for n in CMU31_NAMES:
        if n in _OFF:
            off.append(_OFF[n])
        else:
            twin = n.replace("Right", "Left").replace("RHip", "LHip").replace("RThumb", "LThumb")
            x, y, z = _OFF[twin]
            off.append((-x, y, z))
    return np.asarray(off, np.float32)


J = {n: i for i, n in enumerate(CMU31_NAMES)}

# gait name -> (speed range cm/frame, cadence cycles/s at the low/high speed, duty factor,
#               swing height cm, hips drop cm)
GAITS = {
    "stand": ((0.0, 0.0), (0.9, 0.9), 1.0, 0.0, 0.0),
    "walk": ((1.2, 2.4), (0.8, 1.05), 0.62, 8.0, 5.0),
    "jog": ((3.5, 6.0), (1.3, 1.55), 0.34, 12.0, 10.0),
    "crouch": ((0.8, 1.6), (0.7, 0.9), 0.65, 9.0, 32.0),
}
GAIT_COL8 = {"stand": 0, "walk": 1, "jog": 2, "crouch": 4}  # Holden's .gait columns


@dataclasses.dataclass
class Script:
    """Per-frame control: gait index, target speed (cm/frame), turn rate (rad/frame)."""

    gait: np.ndarray
    speed: np.ndarray
    turn: np.ndarray


def make_script(rng, n_frames):
    names = list(GAITS)
    gait = np.zeros(n_frames, int)
    speed = np.zeros(n_frames)
    turn = np.zeros(n_frames)
    t = 0
    first = True
    while t < n_frames:
        g = "stand" if first else rng.choice(names, p=[0.2, 0.4, 0.25, 0.15])
        first = False
        dur = int(rng.uniform(1.5, 3.0) * FPS) if g == "stand" else int(rng.uniform(3, 8) * FPS)
        lo, hi = GAITS[g][0]
        s = rng.uniform(lo, hi)
        tr = 0.0 if g == "stand" else rng.choice([0.0, 0.0, 1.0, -1.0]) * rng.uniform(0.3, 1.2) / FPS
        end = min(n_frames, t + dur)
        gait[t:end] = names.index(g)
        speed[t:end] = s
        turn[t:end] = tr
        t = end
    return Script(gait, speed, turn)


def _smooth(x, halflife):
    """Critically damped-ish exponential smoothing along time (frames)."""
    a = 1.0 - 0.5 ** (1.0 / max(halflife, 1e-6))
    out = np.empty_like(x, dtype=np.float64)
    acc = x[0]
    for i, v in enumerate(x):
        acc = acc + a * (v - acc)
        out[i] = acc
    return out


def make_terrain(rng, kind, size=256):
    """Heightmap (size, size) in cm: 'flat' zeros, or 'rough' smooth bumps and slopes."""
    if kind == "flat":
        return np.zeros((size, size))
    y, x = np.mgrid[0:size, 0:size] * HSCALE
    h = np.zeros((size, size))
    for _ in range(6):
        kx, ky = rng.uniform(-1, 1, 2) * 2 * np.pi / rng.uniform(150, 600)
        h += rng.uniform(1.5, 5.0) * np.sin(kx * x + ky * y + rng.uniform(0, 2 * np.pi))
    return h - h.mean()


def terrain_height(hmap, x, z):
    """Bilinear height at world x, z (cm); the map is centred on the origin, sample (i, j)
    at ((j - n / 2) HSCALE, (i - n / 2) HSCALE): half a sample from the runtime
    :class:`~pfnn_jax.geometry.terrain.Heightmap`'s centres, as this data has always been made."""
    n = hmap.shape[0]
    return bilinear(hmap, x / HSCALE + n / 2, z / HSCALE + n / 2)


@functools.partial(jax.jit, static_argnums=())
def _pose_kernel(lrot, lpos, targets, poles, foot_rot):
    """Leg IK (two-bone, as local corrections) and world foot orientation.

    lrot (T, J, 4), lpos (T, J, 3) base pose; targets (T, 2, 3) ankle targets (left,
    right); poles (T, 2, 3); foot_rot (T, 2, 4) desired global foot rotations.
    """
    parents = CMU31_PARENTS
    for side, (up, mid, end) in enumerate(((2, 3, 4), (7, 8, 9))):
        grot, gpos = fk(lrot, lpos, parents)
        qa, qb, _ = ik.two_bone_ik_rotations(gpos[:, up], gpos[:, mid], gpos[:, end],
                                             targets[:, side], poles[:, side])
        ca, cb = ik.two_bone_local_corrections(grot[:, up], grot[:, mid], qa, qb)
        lrot = lrot.at[:, up].set(quat.quat_mul(lrot[:, up], ca))
        lrot = lrot.at[:, mid].set(quat.quat_mul(lrot[:, mid], cb))
        grot, _ = fk(lrot, lpos, parents)
        lrot = lrot.at[:, end].set(quat.quat_inv_mul(grot[:, mid], foot_rot[:, side]))
    grot, gpos = fk(lrot, lpos, parents)
    return lrot, gpos


def _axis_q(axis, ang):
    return np.asarray(quat.quat_from_axis_angle(jnp.asarray(axis, jnp.float32),
                                                jnp.asarray(ang, jnp.float32)))


def generate_clip(rng, n_frames, terrain_kind):
    """One clip: returns (lrot (T, J, 4), lpos (T, J, 3), phase (T,), gait8 (T, 8),
    footsteps [(a, b)], contacts (T, 2) left/right stance, heightmap)."""
    hmap = make_terrain(rng, terrain_kind)
    sc = make_script(rng, n_frames)
    names = list(GAITS)
    gw = np.zeros((n_frames, len(names)))
    gw[np.arange(n_frames), sc.gait] = 1.0
    gw = np.stack([_smooth(gw[:, k], 12) for k in range(len(names))], 1)  # gait blend
    speed = _smooth(sc.speed, 15)
    turn = _smooth(sc.turn, 20)
    # integrate the root; beyond 3 m from the centre the character steers back (a smooth
    # extra turn towards the centre), so it stays on the 10 m heightmap without sliding
    lim = 0.25 * hmap.shape[0] * HSCALE
    yaw = np.zeros(n_frames)
    root = np.zeros((n_frames, 2))
    y, p = rng.uniform(-np.pi, np.pi), np.zeros(2)
    steer = 0.0
    for t in range(n_frames):
        r = np.hypot(*p)
        if r > lim:
            to_c = np.arctan2(-p[0], -p[1])
            err = np.arctan2(np.sin(to_c - y), np.cos(to_c - y))
            want = np.clip(err * 0.05, -0.04, 0.04) * min(1.0, (r - lim) / 50.0 + 0.3)
            steer += 0.2 * (want - steer)
        else:
            steer *= 0.9
        y += turn[t] + steer
        dx, _, dz = rotate_yaw(y, np.array([0.0, 0.0, speed[t]]))
        p = p + np.array([dx, dz])
        yaw[t], root[t] = y, p

    # cadence and phase (cycles); the right foot touches down at integer phases
    lo_s = np.array([GAITS[g][0][0] for g in names])
    hi_s = np.array([GAITS[g][0][1] for g in names])
    lo_c = np.array([GAITS[g][1][0] for g in names])
    hi_c = np.array([GAITS[g][1][1] for g in names])
    frac = np.clip((speed[:, None] - lo_s) / np.maximum(hi_s - lo_s, 1e-6), 0, 1)
    cadence = np.sum(gw * (lo_c + frac * (hi_c - lo_c)), 1)
    cycles = np.concatenate([[0.0], np.cumsum(cadence / FPS)[:-1]]) + rng.uniform(0, 1)
    phase = np.mod(cycles, 1.0)
    duty = np.sum(gw * np.array([GAITS[g][2] for g in names]), 1)
    swing_h = np.sum(gw * np.array([GAITS[g][3] for g in names]), 1)
    drop = np.sum(gw * np.array([GAITS[g][4] for g in names]), 1)

    # footstep schedule: foot f touches down at cycles = k + 0.5 f (f = 0 right, 1 left)
    feet_pos = np.zeros((n_frames, 2, 3))  # left, right ankle targets
    contact = np.zeros((n_frames, 2), bool)
    touchdowns = {0: [], 1: []}  # right, left: frames
    for f, side_x, col in ((0, -9.0, 1), (1, 9.0, 0)):  # right foot at -x, left at +x
        local = np.mod(cycles - 0.5 * f, 1.0)  # 0 at touch-down
        stance = local < duty
        td = np.nonzero(np.diff(np.floor(cycles - 0.5 * f)) > 0)[0] + 1
        touchdowns[f] = td.tolist()
        # footprint of each step: under the hip at touch-down, slightly ahead
        prints = {}
        for k in td.tolist() + [0]:
            # touch down half a stance ahead of the hips: the hips pass over mid-stance
            ahead = 0.45 * speed[k] * duty[k] / max(cadence[k], 1e-6) * FPS
            fx, _, fz = rotate_yaw(yaw[k], np.array([side_x, 0.0, ahead]))
            px, pz = root[k, 0] + fx, root[k, 1] + fz
            prints[k] = np.array([px, terrain_height(hmap, px, pz), pz])
        is_td = np.zeros(n_frames, bool)
        is_td[td] = True
        last_td = np.maximum.accumulate(np.where(is_td, np.arange(n_frames), 0))
        nxt = np.full(n_frames, -1)
        for a in reversed(td.tolist()):
            nxt[:a] = a
        for t in range(n_frames):
            p0 = prints[last_td[t]]
            if stance[t] or nxt[t] < 0:
                pos = p0
            else:
                p1 = prints[nxt[t]]
                s = np.clip((local[t] - duty[t]) / max(1.0 - duty[t], 1e-6), 0, 1)
                s = 0.5 - 0.5 * np.cos(np.pi * s)
                pos = (1 - s) * p0 + s * p1 + np.array([0.0, swing_h[t] * np.sin(np.pi * s), 0.0])
            feet_pos[t, col] = pos
            contact[t, col] = stance[t]
    ground = 0.5 * (feet_pos[:, 0, 1] + feet_pos[:, 1, 1])
    ground = _smooth(ground, 8)

    # base pose: hips follow the root, bob twice per cycle, lean with speed and crouch
    rest = rest_offsets()
    T = n_frames
    lpos = np.broadcast_to(rest, (T, 31, 3)).copy()
    # the hips are lowest at the touch-downs (twice per cycle), more so when jogging
    bob = -(1.5 + 0.6 * speed) * np.cos(4 * np.pi * cycles) * (1 - gw[:, 0])
    crouch = gw[:, names.index("crouch")]
    breathe = 0.4 * np.sin(2 * np.pi * 0.3 * np.arange(T) / FPS)  # idle motion: never frozen
    lpos[:, 0] = np.stack([root[:, 0], 95.0 - drop - 3.0 + bob + breathe + ground, root[:, 1]], -1)
    lrot = np.zeros((T, 31, 4), np.float32)
    lrot[..., 0] = 1.0
    sway = 0.06 * np.sin(2 * np.pi * cycles) * (1 - gw[:, 0])
    hips_q = _axis_q([0, 1, 0], yaw + sway)
    lean = 0.05 + 0.03 * speed + 0.5 * crouch
    lrot[:, J["Hips"]] = np.asarray(quat.quat_mul(hips_q, _axis_q([1, 0, 0], 0.3 * lean)))
    lrot[:, J["Spine"]] = _axis_q([1, 0, 0], 0.4 * lean)
    lrot[:, J["Spine1"]] = np.asarray(quat.quat_mul(_axis_q([0, 1, 0], -1.5 * sway),
                                                    _axis_q([1, 0, 0], 0.3 * lean)))
    lrot[:, J["Neck"]] = _axis_q([1, 0, 0], -0.6 * lean)
    swing_amp = (0.25 + 0.05 * speed) * (1 - gw[:, 0])
    arm_l = swing_amp * np.cos(2 * np.pi * cycles)  # left arm forward when the right leg is
    for name, sgn, arm in (("LeftArm", 1.0, arm_l), ("RightArm", -1.0, -arm_l)):
        # arm down from the T-pose (about Z), then swing about X (positive = forwards)
        down = _axis_q([0, 0, 1], -sgn * 1.35)
        lrot[:, J[name]] = np.asarray(quat.quat_mul(_axis_q([1, 0, 0], -arm), down))
        fore = name.replace("Arm", "ForeArm")
        bend = 0.3 + 0.4 * swing_amp + 0.6 * crouch + 0.3 * np.maximum(arm, 0)
        lrot[:, J[fore]] = _axis_q([0, 1, 0], -sgn * bend)

    # leg IK targets: ankle joint above the footprint; knees bend forwards
    targets = feet_pos + np.array([0.0, 6.0, 0.0])
    fwd = np.stack([np.sin(yaw), np.zeros(T), np.cos(yaw)], -1)
    hip_w = lpos[:, 0]
    side = np.stack([np.cos(yaw), np.zeros(T), -np.sin(yaw)], -1)  # character +x (left)
    down = np.array([0.0, -40.0, 0.0])
    poles = np.stack([hip_w + 60 * fwd + 9 * side + down, hip_w + 60 * fwd - 9 * side + down], 1)
    pitch = np.zeros((T, 2))
    for col, f in ((0, 1), (1, 0)):
        local = np.mod(cycles - 0.5 * f, 1.0)
        pitch[:, col] = np.where(local > duty, -0.5 * np.sin(np.pi * np.clip(
            (local - duty) / np.maximum(1 - duty, 1e-6), 0, 1)), 0.0)
    yq = _axis_q([0, 1, 0], yaw)
    foot_rot = np.stack([np.asarray(quat.quat_mul(yq, _axis_q([1, 0, 0], -pitch[:, c])))
                         for c in range(2)], 1)
    pad = bvh.bucket(T)

    def padded(a, fill=0.0):
        out = np.full((pad, *a.shape[1:]), fill, np.float32)
        out[:T] = a
        return out

    lr = padded(lrot)
    lr[T:, :, 0] = 1.0
    lrot_ik, gpos = _pose_kernel(jnp.asarray(lr), jnp.asarray(padded(lpos)), jnp.asarray(padded(targets)),
                                 jnp.asarray(padded(poles)), jnp.asarray(padded(foot_rot, 0.5)))
    lrot_ik = np.asarray(lrot_ik)[:T]
    gait8 = np.zeros((T, 8))
    for k, g in enumerate(names):
        gait8[:, GAIT_COL8[g]] += gw[:, k]
    steps = []
    right, left = touchdowns[0], touchdowns[1]
    for a in right:
        b = next((x for x in left if x > a), None)
        steps.append((a, b))
    return lrot_ik, lpos.astype(np.float32), phase, gait8, steps, contact, hmap


# A LAFAN1-style 22-joint skeleton (Ubisoft's LAFAN1 names and hierarchy), retargeted
# from the generated CMU poses by copying the global transforms of these CMU joints:
# (name, parent index, CMU joint)
LAFAN1_FROM_CMU = (
    ("Hips", -1, "Hips"), ("LeftUpLeg", 0, "LeftUpLeg"), ("LeftLeg", 1, "LeftLeg"),
    ("LeftFoot", 2, "LeftFoot"), ("LeftToe", 3, "LeftToeBase"), ("RightUpLeg", 0, "RightUpLeg"),
    ("RightLeg", 5, "RightLeg"), ("RightFoot", 6, "RightFoot"), ("RightToe", 7, "RightToeBase"),
    ("Spine", 0, "LowerBack"), ("Spine1", 9, "Spine"), ("Spine2", 10, "Spine1"), ("Neck", 11, "Neck"),
    ("Head", 12, "Head"), ("LeftShoulder", 11, "LeftShoulder"), ("LeftArm", 14, "LeftArm"),
    ("LeftForeArm", 15, "LeftForeArm"), ("LeftHand", 16, "LeftHand"),
    ("RightShoulder", 11, "RightShoulder"), ("RightArm", 18, "RightArm"),
    ("RightForeArm", 19, "RightForeArm"), ("RightHand", 20, "RightHand"))
SKELETONS = ("cmu31", "lafan1")
MAX_MINUTES = 600


def _to_lafan1(lrot, lpos):
    """A CMU clip (cm) as a LAFAN1-style BvhClip (cm, 60 fps): the same motion."""
    grot, gpos = fk(jnp.asarray(lrot), jnp.asarray(lpos), CMU31_PARENTS)
    src = [J[c] for _, _, c in LAFAN1_FROM_CMU]
    return bvh.clip_from_global([n for n, _, _ in LAFAN1_FROM_CMU], [p for _, p, _ in LAFAN1_FROM_CMU],
                                np.asarray(gpos)[:, src], np.asarray(grot)[:, src], fps=FPS)


def write_dataset(out, minutes=10.0, seed=0, clip_seconds=60.0, skeleton="cmu31"):
    """Generate the dataset into ``out`` (see the module docstring) on Holden's CMU
    skeleton (file units, scale 5.6444) or, with ``skeleton="lafan1"``, on a LAFAN1-style
    22-joint skeleton (centimetres). Returns the summary."""
    if skeleton not in SKELETONS:
        raise InputError(f"skeleton: one of {SKELETONS}, got {skeleton!r}")
    with outputs.staged(Path(out), "synth", recognise=lambda p: (p / "synth.json").is_file()) as tmp:
        return _write_dataset(tmp, minutes, seed, clip_seconds, skeleton)


def _write_dataset(out: Path, minutes, seed, clip_seconds, skeleton):
    rng = np.random.default_rng(seed)
    n_clips = max(1, math.ceil(minutes * 60 / clip_seconds))
    rest = rest_offsets()
    channels = tuple(("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
                     if i == 0 else ("Zrotation", "Yrotation", "Xrotation") for i in range(31))
    end_sites = {J[n]: np.zeros(3) for n in ("LeftToeBase", "RightToeBase", "Head",
                                              "LeftHandIndex1", "LThumb", "RightHandIndex1",
                                              "RThumb")}
    summary = {"seed": seed, "minutes": minutes, "fps": FPS, "skeleton": skeleton, "clips": []}
    for c in range(n_clips):
        kind = "flat" if c % 2 == 0 else "rough"
        n = int(clip_seconds * FPS)
        lrot, lpos, phase, gait8, steps, contact, hmap = generate_clip(rng, n, kind)
        name = f"clip{c:03d}"
        if skeleton == "lafan1":
            bvh.write_bvh(out / f"{name}.bvh", _to_lafan1(lrot, lpos))
        else:
            clip = bvh.BvhClip(names=CMU31_NAMES, parents=CMU31_PARENTS, offsets=rest,
                               channels=channels, end_sites=end_sites, frame_time=1.0 / FPS,
                               lrot=lrot, lpos=lpos)
            bvh.write_bvh(out / f"{name}.bvh", clip, scale=CM_PER_UNIT)
        labelled = np.zeros(n, bool)
        if steps:
            labelled[steps[0][0]:steps[-1][0] + 1] = True
        ph = np.where(labelled, phase, 0.0)
        atomic.write_text(out / f"{name}.phase", "".join(f"{v:.5f}\n" for v in ph))
        atomic.write_text(out / f"{name}.gait", "".join(" ".join(f"{v:.5f}" for v in row) + "\n"
                                                  for row in gait8))
        atomic.write_text(out / f"{name}_footsteps.txt",
                    "".join(f"{a} {b}\n" if b is not None else f"{a}\n" for a, b in steps))
        atomic.write_text(out / f"{name}_terrain.txt", "\n".join(" ".join(f"{v:.3f}" for v in row)
                                                             for row in hmap) + "\n")
        summary["clips"].append({"name": name, "frames": n, "terrain": kind,
                                 "footsteps": len(steps),
                                 "gait_fractions": dict(zip(GAITS, np.round(
                                     gait8[:, [0, 1, 2, 4]].mean(0), 3).tolist(), strict=True))})
    atomic.write_text(out / "synth.json", json.dumps(summary, indent=1))
    return summary


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clip-seconds", type=float, default=60.0)
    ap.add_argument("--skeleton", default="cmu31", choices=SKELETONS)
    a = ap.parse_args(argv)
    if not (0 < a.minutes <= MAX_MINUTES) or not (5 <= a.clip_seconds <= 3600):
        ap.error(f"--minutes must be in (0, {MAX_MINUTES}] (about 10 s of generation a minute on "
                 "2 cores) and --clip-seconds in [5, 3600]")
    s = write_dataset(a.out, a.minutes, a.seed, a.clip_seconds, a.skeleton)
    print(f"wrote {len(s['clips'])} clips ({a.minutes} min at 60 fps) to {a.out}")


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("synth", lambda: _main(argv))


if __name__ == "__main__":
    raise SystemExit(main())
