"""Quality metrics of a controller run (numpy, after the fact, on a trace).

Inputs are a trace as written by ``experiments.play`` (``trace.npz``): ``gpos`` (T, J, 3)
cm, ``contacts`` (T, 4) the network's (l heel, l toe, r heel, r toe), ``root_pos``
(T, 3), ``target_vel`` (T, 3) cm/frame, ``phase`` (T,) radians, the terrain and the
:class:`pfnn_jax.body.rig.Rig` (its contact joints, stance heights and bones).

* foot skating (the MANN metric's base): mean horizontal speed (cm/frame) of each heel
  and toe joint over the frames where its own contact is >= 0.5; split, after foot IK,
  into the frames whose foot is locked and the others (:func:`skating_by_lock`);
* contact height error: |joint height above the terrain - its stance height| (the rig's;
  8 cm heel, 4 cm toe for Holden's data on flat ground) while in contact;
* penetration: how far a heel/toe's sole (joint height - stance height) is below the
  terrain, over all frames;
* speed tracking: achieved root speed vs the target speed after 1 s of settling;
* bone lengths: deviation of each bone's length from its median over the run;
* non-finite frames, cadence (phase cycles per second) and mean speed;
* jitter: mean joint acceleration (cm/frame^2);
* time to stop: frames from each release of the stick until the root moves < 0.2
  cm/frame (:func:`time_to_stop`).
"""

from __future__ import annotations

import numpy as np

from pfnn_jax.body.rig import Rig

FPS = 60
REST_SPEED = 0.2  # cm/frame: the root is at rest below this


def _sample(terrain, x, z):
    return np.asarray(terrain.sample(np.asarray(x, np.float32), np.asarray(z, np.float32)))


def foot_skating(gpos, contacts, feet, threshold=0.5):
    """(per-joint cm/frame (4,), mean) of horizontal motion while in contact."""
    d = np.linalg.norm(np.diff(gpos[:, feet][..., [0, 2]], axis=0), axis=-1)  # (T-1, 4)
    on = contacts[1:] >= threshold
    per = np.array([d[on[:, k], k].mean() if on[:, k].any() else np.nan for k in range(len(feet))])
    return per, float(np.nanmean(per)) if np.isfinite(per).any() else float("nan")


def skating_by_lock(gpos, contacts, lock, feet, threshold=0.5):
    """Where the skating after foot IK comes from: of the heel / toe joint-frames in
    contact (as :func:`foot_skating` counts them), the share whose foot is fully locked
    (``lock`` (T, 2) per foot, left then right, >= 0.999 in the frame moved to) and the
    mean horizontal speed (cm/frame) of those and of the others (NaN where none)."""
    d = np.linalg.norm(np.diff(gpos[:, feet][..., [0, 2]], axis=0), axis=-1)  # (T-1, 4)
    on = contacts[1:] >= threshold
    full = np.repeat(np.asarray(lock)[1:] >= 0.999, 2, axis=1) & on  # (l heel, l toe, r heel, r toe)
    free = on & ~full
    mean = lambda m: float(d[m].mean()) if m.any() else float("nan")  # noqa: E731
    return {"locked_share": float(full.sum() / max(on.sum(), 1)), "locked": mean(full),
            "unlocked": mean(free)}


def contact_heights(gpos, contacts, terrain, feet, stance, threshold=0.5):
    """Absolute contact height errors (cm), flattened over in-contact joint-frames."""
    p = gpos[:, feet]
    h = p[..., 1] - _sample(terrain, p[..., 0], p[..., 2]) - np.asarray(stance)
    return np.abs(h[contacts >= threshold])


def penetration(gpos, terrain, feet, stance):
    """Depth (cm, >= 0) of each heel/toe sole below the terrain, (T, 4)."""
    p = gpos[:, feet]
    sole = p[..., 1] - np.asarray(stance)
    return np.maximum(_sample(terrain, p[..., 0], p[..., 2]) - sole, 0.0)


def speed_tracking(root_pos, target_vel, settle=FPS):
    """Achieved vs target root speed (cm/frame) after ``settle`` frames. ``along_target``
    is the root velocity projected on the target direction (signed: a character walking
    backwards when asked forwards scores negative, which the plain speed hides), over the
    frames where the target moves (> 0.1 cm/frame); ``backwards_fraction`` the share of
    those frames that move against it."""
    v = np.diff(root_pos[:, [0, 2]], axis=0)[settle:]
    tv = np.asarray(target_vel)[1:, [0, 2]][settle:]
    speed = np.linalg.norm(v, axis=-1)
    target = np.linalg.norm(tv, axis=-1)
    err = speed - target
    moving = target > 0.1
    along = np.sum(v * tv, -1) / np.maximum(target, 1e-9)
    out = {"achieved_cm_per_frame": float(speed.mean()) if speed.size else float("nan"),
           "target_cm_per_frame": float(target.mean()) if target.size else float("nan"),
           "mean_abs_error_cm_per_frame": float(np.abs(err).mean()) if err.size else float("nan"),
           "relative_error_moving": float(np.abs(err[moving]).mean() / target[moving].mean())
           if moving.any() else float("nan"),
           "along_target_cm_per_frame": float(along[moving].mean()) if moving.any() else float("nan"),
           "target_moving_cm_per_frame": float(target[moving].mean()) if moving.any() else float("nan"),
           "backwards_fraction": float((along[moving] < 0).mean()) if moving.any() else float("nan")}
    return out


def bone_lengths(gpos, parents):
    """(median length per bone (J,), |deviation| (T, J)); the root's entries are 0."""
    parents = np.asarray(parents)
    p = np.where(parents < 0, np.arange(len(parents)), parents)
    lengths = np.linalg.norm(gpos - gpos[:, p], axis=-1)
    med = np.median(lengths, axis=0)
    return med, np.abs(lengths - med)


def jitter(gpos):
    """Mean joint acceleration magnitude (cm/frame^2) over joints and frames."""
    g = np.asarray(gpos, np.float64)
    return float(np.linalg.norm(np.diff(g, 2, axis=0), axis=-1).mean()) if len(g) > 2 else float("nan")


def time_to_stop(root_pos, target_vel, rest=REST_SPEED, fps=FPS):
    """Seconds from each release of the stick (target speed falls below 0.1 cm/frame and
    stays there) until the root's speed first drops below ``rest``; NaN for a release
    after which the character never comes to rest before the stick moves again."""
    speed = np.linalg.norm(np.diff(np.asarray(root_pos)[:, [0, 2]], axis=0), axis=-1)
    target = np.linalg.norm(np.asarray(target_vel)[1:, [0, 2]], axis=-1)
    idle = target < 0.1
    out = []
    t = 1
    while t < len(idle):
        if idle[t] and not idle[t - 1]:
            end = t
            while end < len(idle) and idle[end]:
                end += 1
            rest_at = np.nonzero(speed[t:end] < rest)[0]
            out.append(float(rest_at[0]) / fps if rest_at.size else float("nan"))
            t = end
        t += 1
    return out


def time_to_start(root_pos, target_vel, fps=FPS):
    """Seconds from each press of the stick (target speed rises above 0.1 cm/frame) until
    the root moves at half the target speed along the target's direction; None where it
    never does before a release."""
    v = np.diff(np.asarray(root_pos)[:, [0, 2]], axis=0)
    tv = np.asarray(target_vel)[1:, [0, 2]]
    target = np.linalg.norm(tv, axis=-1)
    speed = np.sum(v * tv, -1) / np.maximum(target, 1e-9)
    moving = target > 0.1
    out, t = [], 1
    while t < len(moving):
        if moving[t] and not moving[t - 1]:
            end = t
            while end < len(moving) and moving[end]:
                end += 1
            ok = np.nonzero(speed[t:end] >= 0.5 * target[t:end])[0]
            out.append(float(ok[0]) / fps if ok.size else None)
            t = end
        t += 1
    return out


def time_to_turn(root_pos, target_vel, fps=FPS, fraction=0.9, min_turn_deg=30.0, max_s=2.0):
    """Seconds from each turn of the stick (the target's direction, steady for the 0.5 s
    before, changes by at least ``min_turn_deg`` within 0.25 s) until the root's velocity
    has turned ``fraction`` of the way from the old direction to the new one; None where
    it does not within ``max_s`` (or before the next turn). A turn the trace ends too soon
    after to judge is left out."""
    v = np.diff(np.asarray(root_pos, np.float64)[:, [0, 2]], axis=0)
    tv = np.asarray(target_vel, np.float64)[1:, [0, 2]]
    yaw_t = np.arctan2(tv[:, 0], tv[:, 1])
    yaw_v = np.arctan2(v[:, 0], v[:, 1])
    moving = np.linalg.norm(tv, axis=-1) > 0.1
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    calm, settle = int(0.5 * fps), int(0.25 * fps)
    out, t = [], calm
    while t < len(tv) - settle:
        steady = (np.all(np.abs(wrap(np.diff(yaw_t[t - calm:t]))) < np.radians(0.5))
                  and moving[t - calm:t].all())
        turn = wrap(yaw_t[t + settle] - yaw_t[t - 1])
        if not (steady and abs(wrap(yaw_t[t] - yaw_t[t - 1])) > np.radians(0.5)
                and abs(turn) >= np.radians(min_turn_deg)):
            t += 1
            continue
        old = yaw_t[t - 1]
        end = min(len(v), t + int(max_s * fps))
        done = wrap(yaw_v[t:end] - old) / turn >= fraction
        # before the next turn of the stick: the target must still point the new way
        same = np.abs(wrap(yaw_t[t + settle:end] - yaw_t[t + settle])) < np.radians(0.5)
        stop = t + settle + (int(np.argmin(same)) if not same.all() else len(same))
        hit = np.nonzero(done[:stop - t])[0]
        if hit.size or stop < len(v) or end == t + int(max_s * fps):  # (not cut off by the end)
            out.append(float(hit[0]) / fps if hit.size else None)
        t = max(stop, t + 1)
    return out


def diverged(root_pos, target_vel, fps=FPS, angle_deg=90.0, seconds=2.0):
    """A rollout that diverges: the root's velocity (over 0.5 s) points more than
    ``angle_deg`` away from the moving target's direction for more than ``seconds`` in a
    row (or any frame is non-finite, checked by the caller)."""
    root_pos, target_vel = np.asarray(root_pos), np.asarray(target_vel)
    lag = fps // 2
    v = (root_pos[lag:] - root_pos[:-lag])[:, [0, 2]]
    t = target_vel[lag:][:, [0, 2]]
    moving = (np.linalg.norm(t, axis=-1) > 0.2) & (np.linalg.norm(v, axis=-1) > 1e-3)
    cos = (v * t).sum(-1) / np.maximum(np.linalg.norm(v, axis=-1) * np.linalg.norm(t, axis=-1), 1e-9)
    away = moving & (cos < np.cos(np.radians(angle_deg)))
    run = best = 0
    for a in away:
        run = run + 1 if a else 0
        best = max(best, run)
    return bool(best > seconds * fps)


def summarize(trace, terrain, rig: Rig):
    """All metrics of a trace (dict of floats, JSON-ready) for a character on ``rig``."""
    feet, stance = rig.contact_joints, rig.contact_stance
    g = np.asarray(trace["gpos"], np.float64)
    finite = np.isfinite(g).all(axis=(1, 2)) & np.isfinite(np.asarray(trace["root_pos"])).all(-1)
    bad = int((~finite).sum())
    out = {"frames": int(g.shape[0]), "non_finite_frames": bad}
    if bad:
        g = g[finite]
        trace = {k: np.asarray(v)[finite] for k, v in trace.items()}
    c = np.asarray(trace["contacts"], np.float64)
    per, mean = foot_skating(g, c, feet)
    out["foot_skating_cm_per_frame"] = {"mean": mean, "l_heel": per[0], "l_toe": per[1],
                                        "r_heel": per[2], "r_toe": per[3]}
    if "gpos_raw" in trace:
        out["foot_skating_before_ik_cm_per_frame"] = foot_skating(np.asarray(trace["gpos_raw"]), c, feet)[1]
    if "lock" in trace:
        out["foot_skating_by_lock"] = skating_by_lock(g, c, trace["lock"], feet)
    e = contact_heights(g, c, terrain, feet, stance)
    out["contact_height_error_cm"] = {
        "mean": float(e.mean()) if e.size else float("nan"),
        "p95": float(np.percentile(e, 95)) if e.size else float("nan"),
        "max": float(e.max()) if e.size else float("nan"),
        "fraction_within_2cm": float((e <= 2.0).mean()) if e.size else float("nan")}
    pen = penetration(g, terrain, feet, stance)
    out["penetration_cm"] = {"mean": float(pen.mean()), "max": float(pen.max()),
                             "fraction_over_1cm": float((pen > 1.0).mean())}
    out["speed_tracking"] = speed_tracking(np.asarray(trace["root_pos"]),
                                           np.asarray(trace["target_vel"]))
    _, dev = bone_lengths(g, rig.parents)
    out["bone_length_error_cm"] = {"mean": float(dev[:, 1:].mean()), "max": float(dev.max())}
    ph = np.unwrap(np.asarray(trace["phase"], np.float64))
    secs = max(len(ph) - 1, 1) / FPS
    out["cadence_hz"] = float((ph[-1] - ph[0]) / (2 * np.pi) / secs)
    out["jitter_cm_per_frame2"] = jitter(g)
    stops = time_to_stop(np.asarray(trace["root_pos"]), np.asarray(trace["target_vel"]))
    done = [x for x in stops if np.isfinite(x)]
    out["time_to_stop_s"] = {"releases": len(stops), "never_stopped": len(stops) - len(done),
                             "max": max(done) if done else None,
                             "each": [x if np.isfinite(x) else None for x in stops]}
    return out
