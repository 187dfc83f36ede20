"""Metrics of a scene rollout: interaction events, penetrations, IK target errors, foot
skating and how far the box moved."""

from __future__ import annotations

import jax
import numpy as np

from pfnn_jax.body.rig import EFFECTORS
from pfnn_jax.controller.metrics import foot_skating
from pfnn_jax.scene.spec import limb_chains
from pfnn_jax.solvers.contacts import box_corners


def interaction_events(active, done, interactions):
    """Each interaction's first and last active frame and its result (``completed``,
    ``started`` or ``not reached``) from the per-frame active index (T,) and ``done``."""
    ev = []
    for i, it in enumerate(interactions):
        on = np.nonzero(active == i)[0]
        ev.append({"interaction": it.name, "object": it.obj,
                   "start_frame": int(on[0]) if on.size else None,
                   "end_frame": int(on[-1]) if on.size else None,
                   "result": "completed" if bool(done[i]) else ("started" if on.size else "not reached")})
    return ev


_box_corners = jax.jit(box_corners)  # one program (eagerly: about ten)


def scene_metrics(spec, outs, box0, box1, terrain):
    """Metrics of character 0's scene rollout ``outs`` (per-frame outputs of
    :func:`pfnn_jax.scene.step`): non-finite frames, the deepest character-object and
    object-terrain penetrations (cm), the IK targets' errors (cm) while their weight is
    (nearly) 1, foot skating (cm/frame) and the box's displacement from ``box0`` to ``box1``."""
    g = np.asarray(outs["gpos"][:, 0])
    finite = np.isfinite(g).all(axis=(1, 2))
    m = {"frames": int(g.shape[0]), "non_finite_frames": int((~finite).sum()),
         "deepest_character_object_penetration_cm": float(np.max(outs["penetration"]))}
    # object-terrain: each movable box's bottom against the terrain under its corners
    worst = 0.0
    mass, half = np.asarray(spec.box_mass), np.asarray(spec.box_half)
    for b in range(spec.n_boxes):
        if float(mass[b]) <= 0:
            continue
        pos, yaw = np.asarray(outs["box_pos"][:, b]), np.asarray(outs["box_yaw"][:, b])
        q = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.sin(yaw / 2), np.zeros_like(yaw)], -1)
        corners = np.asarray(_box_corners(pos.astype(np.float32), q.astype(np.float32), half[b]))
        bottom = corners[..., 1].min(-1)
        ground = np.asarray(terrain.sample(corners[..., 0], corners[..., 2])).max(-1)
        worst = max(worst, float(np.max(ground - bottom)))
    m["deepest_object_terrain_penetration_cm"] = max(worst, 0.0)
    # IK target errors while a target's weight is (nearly) 1
    tw = np.asarray(outs["ik_weights"][:, 0])
    tg = np.asarray(outs["ik_targets"][:, 0])
    rig = spec.ctrl.rig
    chains = {**limb_chains(rig), "hips": None}
    joint = {name: (ch[-1] if ch is not None else 0) for name, ch in chains.items()}
    errs = {}
    for e, name in enumerate(EFFECTORS):
        on = tw[:, e] > 0.99
        if name not in joint:
            continue
        if not on.any():
            continue
        d = np.linalg.norm(g[on, joint[name]] - tg[on, e], axis=-1)
        row = {"frames": int(on.sum()), "mean": float(d.mean()), "max": float(d.max())}
        ch = chains[name]
        if ch is not None:  # reachable: within the limb's length (less 1 cm) of its root joint
            a, b, c = ch
            reach = (np.linalg.norm(g[on, b] - g[on, a], axis=-1)
                     + np.linalg.norm(g[on, c] - g[on, b], axis=-1))
            ok = np.linalg.norm(tg[on, e] - g[on, a], axis=-1) <= reach - 1.0
            row["reachable_frames"] = int(ok.sum())
            row["max_reachable"] = float(d[ok].max()) if ok.any() else None
        errs[name] = row
    m["ik_target_error_cm"] = errs
    c = np.asarray(outs["contacts"][:, 0])
    m["foot_skating_cm_per_frame"] = foot_skating(g[finite], c[finite], rig.contact_joints)[1]
    m["box_displacement_cm"] = float(np.linalg.norm((box1 - box0)[[0, 2]]))
    return m
