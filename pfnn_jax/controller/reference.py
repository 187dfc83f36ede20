"""Slow, obvious numpy references for the fast kernels (one chain at a time).

They are written independently of the JAX versions (plain loops, float64, no shared
helpers) and serve two purposes: tests compare the kernels against them, and
``python -m experiments.bench`` reports the kernels' speed-up over them.
"""

from __future__ import annotations

import numpy as np


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v * 0.0


def two_bone_ik_numpy(a, b, c, target, pole):
    """Positions (b_new, c_new) of analytic two-bone IK for ONE chain (3-vectors)."""
    a, b, c, target, pole = (np.asarray(v, np.float64) for v in (a, b, c, target, pole))
    l1 = np.linalg.norm(b - a)
    l2 = np.linalg.norm(c - b)
    d = target - a
    dist = np.linalg.norm(d)
    u = _unit(d)
    reach = min(max(dist, abs(l1 - l2)), l1 + l2)
    v = (pole - a) - np.dot(pole - a, u) * u
    v = _unit(v)
    if l1 < 1e-12 or reach < 1e-12:
        cos_a = 1.0
    else:
        cos_a = np.clip((l1 * l1 + reach * reach - l2 * l2) / (2 * l1 * reach), -1.0, 1.0)
    sin_a = np.sqrt(max(0.0, 1.0 - cos_a * cos_a))
    b_new = a + l1 * (cos_a * u + sin_a * v)
    c_new = a + reach * u
    return b_new, c_new


def fabrik_numpy(chain, target, iterations=32, tolerance=1e-3):
    """FABRIK (Aristidou and Lasenby 2011) for ONE unconstrained chain (N, 3).

    Returns (chain_new, residual); unreachable targets give the straight chain.
    """
    p = np.array(chain, np.float64)
    target = np.asarray(target, np.float64)
    n = len(p)
    lengths = np.linalg.norm(p[1:] - p[:-1], axis=-1)
    root = p[0].copy()
    if np.linalg.norm(target - root) >= lengths.sum():
        u = _unit(target - root)
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        p = root + cum[:, None] * u
        return p, float(np.linalg.norm(p[-1] - target))
    for _ in range(iterations):
        if np.linalg.norm(p[-1] - target) <= tolerance:
            break
        p[-1] = target
        for i in range(n - 2, -1, -1):
            p[i] = p[i + 1] + lengths[i] * _unit(p[i] - p[i + 1])
        p[0] = root
        for i in range(n - 1):
            p[i + 1] = p[i] + lengths[i] * _unit(p[i + 1] - p[i])
    return p, float(np.linalg.norm(p[-1] - target))


# --- Holden's demo step (pfnn.cpp pre_render/post_render), one character, no foot IK ----


def _mix_directions_numpy(x, y, a):
    """glm: slerp of the two yaw rotations, applied to +Z."""
    ax, ay = np.arctan2(x[0], x[2]), np.arctan2(y[0], y[2])
    d = (ay - ax + np.pi) % (2 * np.pi) - np.pi  # slerp takes the short way
    yaw = ax + a * d
    return np.array([np.sin(yaw), 0.0, np.cos(yaw)])


def _rot_y_numpy(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _exp_numpy(v):
    """Holden's quat exp of a half-angle log: unit quaternion (w, x, y, z)."""
    a = np.linalg.norm(v)
    if a < 1e-8:
        return np.array([1.0, *v])
    return np.concatenate([[np.cos(a)], np.sin(a) * v / a])


def _quat_matrix_numpy(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def controller_step_numpy(net, s, move, run=0.0, strafe_target=0.0, crouch_target=0.0,
                          responsive=False, heights=None, *, rig):
    """One frame of Holden's demo loop written as his C++ is (loops over points and joints,
    float64), the network evaluated the way his cubic mode does: the four control points'
    weights blended into full matrices EVERY frame, then three matrix-vector products.

    ``net``: dict with control points ``W0..b2`` (K, out, in) and ``Xmean, Xstd, Ymean,
    Ystd``; ``s``: dict state (``pos`` (120, 3), ``dir`` (120, 3), ``gait`` (120, 6),
    ``heights`` (120,), ``target_vel``, ``target_dir``, ``strafe``, ``crouch``, ``phase``,
    ``joint_pos``/``joint_vel`` (J, 3)), updated in place. ``move`` (2,) the stick in
    the +Z camera frame; ``heights(x, z)`` the terrain (default flat 0); ``rig`` the
    network's :class:`pfnn_jax.body.rig.Rig` (J joints, the stick's walk / jog speeds; no
    default). Returns the (J, 3) joint positions and (J, 3, 3) global rotation
    matrices of the frame. Offsets into X / Y are computed here from J, as Holden's C++
    does, independently of :mod:`pfnn_jax.body.layout`.
    """
    L, N, J = 120, 60, rig.n_joints
    h_of = heights or (lambda x, z: 0.0)
    # targets
    speed = rig.walk_speed + (rig.jog_speed - rig.walk_speed) * run
    vel_new = speed * np.array([move[0], 0.0, move[1]])
    s["target_vel"] = s["target_vel"] + 0.9 * (vel_new - s["target_vel"])
    s["strafe"] = s["strafe"] + 0.9 * (strafe_target - s["strafe"])
    vn = np.linalg.norm(s["target_vel"])
    vdir = s["target_dir"] if vn < 1e-5 else s["target_vel"] / vn
    dnew = _mix_directions_numpy(vdir, np.array([0.0, 0.0, 1.0]), s["strafe"])
    s["target_dir"] = _mix_directions_numpy(s["target_dir"], dnew, 0.9)
    s["crouch"] = s["crouch"] + 0.9 * (crouch_target - s["crouch"])
    # gait at the current point
    target = np.zeros(6)
    if vn < 0.1:
        target[0] = 1.0 - min(max(vn / 0.1, 0.0), 1.0)
    elif s["crouch"] > 0.1:
        target[3] = s["crouch"]
    elif run > 0:
        target[2] = 1.0
    else:
        target[1] = 1.0
    s["gait"][N] = s["gait"][N] + 0.1 * (target - s["gait"][N])
    # future trajectory blend
    pos, dirs = s["pos"], s["dir"]
    blended = pos.copy()
    if responsive:
        bias_pos, bias_dir = 2.0, 5.0 + (3.0 - 5.0) * s["strafe"]
    else:
        bias_pos, bias_dir = 0.5 + 0.5 * s["strafe"], 2.0 + (0.5 - 2.0) * s["strafe"]
    for i in range(N + 1, L):
        t = (i - N) / N
        sp, sd = 1.0 - (1.0 - t) ** bias_pos, 1.0 - (1.0 - t) ** bias_dir
        d = pos[i] - pos[i - 1]
        blended[i] = blended[i - 1] + d + sp * (s["target_vel"] - d)
        dirs[i] = _mix_directions_numpy(dirs[i], s["target_dir"], sd)
        s["gait"][i] = s["gait"][N]
    pos[N + 1:] = blended[N + 1:]
    for i in range(N, L):
        pos[i, 1] = h_of(pos[i, 0], pos[i, 2])
    s["heights"][N] = sum(pos[i, 1] for i in range(0, L, 10)) / (L // 10)
    yaws = [np.arctan2(dd[0], dd[2]) for dd in dirs]
    root = np.array([pos[N, 0], s["heights"][N], pos[N, 2]])
    R = _rot_y_numpy(yaws[N])
    # inputs
    x = np.zeros(len(net["Xmean"]), np.asarray(net["Xmean"]).dtype)
    w = L // 10
    for i in range(0, L, 10):
        p = R.T @ (pos[i] - root)
        d = R.T @ dirs[i]
        x[w * 0 + i // 10], x[w * 1 + i // 10] = p[0], p[2]
        x[w * 2 + i // 10], x[w * 3 + i // 10] = d[0], d[2]
        for g in range(5):
            x[w * (4 + g) + i // 10] = s["gait"][i, g]
        x[w * 9 + i // 10] = 0.0
    prev = np.array([pos[N - 1, 0], s["heights"][N - 1], pos[N - 1, 2]])
    Rp = _rot_y_numpy(yaws[N - 1])
    o = w * 10
    for j in range(J):
        p = Rp.T @ (s["joint_pos"][j] - prev)
        v = Rp.T @ s["joint_vel"][j]
        x[o + j * 3:o + j * 3 + 3] = p
        x[o + J * 3 + j * 3:o + J * 3 + j * 3 + 3] = v
    o += J * 3 * 2
    for i in range(0, L, 10):
        Ri = _rot_y_numpy(yaws[i])
        pr = pos[i] + Ri @ np.array([25.0, 0.0, 0.0])
        pl = pos[i] + Ri @ np.array([-25.0, 0.0, 0.0])
        x[o + w * 0 + i // 10] = h_of(pr[0], pr[2]) - root[1]
        x[o + w * 1 + i // 10] = pos[i, 1] - root[1]
        x[o + w * 2 + i // 10] = h_of(pl[0], pl[2]) - root[1]
    # the network, Holden's cubic mode: blend full weight matrices, then mat-vec products
    k = net["W0"].shape[0]
    sph = (s["phase"] / (2 * np.pi)) * k
    mu, k1 = sph % 1.0, int(sph) % k
    ks = ((k1 + k - 1) % k, k1, (k1 + 1) % k, (k1 + 2) % k)

    def cubic(a):
        y0, y1, y2, y3 = (a[q] for q in ks)
        return ((-0.5 * y0 + 1.5 * y1 - 1.5 * y2 + 0.5 * y3) * mu ** 3
                + (y0 - 2.5 * y1 + 2.0 * y2 - 0.5 * y3) * mu ** 2
                + (-0.5 * y0 + 0.5 * y2) * mu + y1)

    h = (x - net["Xmean"]) / net["Xstd"]
    for layer in range(3):
        h = cubic(net[f"W{layer}"]) @ h + cubic(net[f"b{layer}"])
        if layer < 2:
            h = np.maximum(h, 0) + np.exp(np.minimum(h, 0)) - 1
    y = h * net["Ystd"] + net["Ymean"]
    # pose
    opos, ovel, orot = 8 + w // 2 * 4, 8 + w // 2 * 4 + J * 3, 8 + w // 2 * 4 + J * 6
    gpos, grot = np.zeros((J, 3)), np.zeros((J, 3, 3))
    for j in range(J):
        p = R @ y[opos + j * 3:opos + j * 3 + 3] + root
        v = R @ y[ovel + j * 3:ovel + j * 3 + 3]
        grot[j] = R @ _quat_matrix_numpy(_exp_numpy(y[orot + j * 3:orot + j * 3 + 3]))
        gpos[j] = (s["joint_pos"][j] + v) + 0.5 * (p - (s["joint_pos"][j] + v))
        s["joint_vel"][j] = v
    s["joint_pos"] = gpos.copy()
    # post_render: past shift, root update, future from the prediction, phase
    for i in range(N):
        pos[i], dirs[i] = pos[i + 1].copy(), dirs[i + 1].copy()
        s["gait"][i], s["heights"][i] = s["gait"][i + 1].copy(), s["heights"][i + 1]
    stand = (1.0 - s["gait"][N, 0]) ** 0.25
    pos[N] = pos[N] + stand * (R @ np.array([y[0], 0.0, y[1]]))
    dirs[N] = _rot_y_numpy(stand * -y[2]) @ dirs[N]
    Rn = _rot_y_numpy(np.arctan2(dirs[N, 0], dirs[N, 2]))
    half = w // 2
    for i in range(N + 1, L):
        m = ((i - N) / 10.0) % 1.0
        b = 8 + i // 10 - half
        px = (1 - m) * y[b] + m * y[b + 1]
        pz = (1 - m) * y[b + half] + m * y[b + half + 1]
        dx = (1 - m) * y[b + 2 * half] + m * y[b + 2 * half + 1]
        dz = (1 - m) * y[b + 3 * half] + m * y[b + 3 * half + 1]
        pos[i] = Rn @ np.array([px, 0.0, pz]) + pos[N]
        dd = Rn @ np.array([dx, 0.0, dz])
        dirs[i] = dd / np.linalg.norm(dd)
    s["phase"] = (s["phase"] + (stand * 0.9 + 0.1) * 2 * np.pi * y[3]) % (2 * np.pi)
    return gpos, grot


def controller_state_numpy(state):
    """The numpy reference's dict state from a :class:`ControllerState` (float64 copies)."""
    a = lambda v: np.array(v, np.float64)
    return {"pos": a(state.traj_pos), "dir": a(state.traj_dir), "gait": a(state.traj_gait),
            "heights": a(state.traj_height), "target_vel": a(state.target_vel),
            "target_dir": a(state.target_dir), "strafe": float(state.strafe),
            "crouch": float(state.crouch), "phase": float(state.phase),
            "joint_pos": a(state.joint_pos), "joint_vel": a(state.joint_vel)}


def pfnn_forward_reference(params, x, phase):
    """Slow, obvious numpy reference: per sample, Holden's cubic formula on the four
    selected control points (y1 + mu(...) form), full weight matrices, ELU.

    params: numpy-convertible dict; x (B, n_in); phase (B,) radians -> (B, n_out) float64.
    """
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    n = sum(1 for k in p if k.startswith("W"))
    k_ctrl = p["W0"].shape[0]
    x = np.asarray(x, np.float64)
    phase = np.asarray(phase, np.float64)
    out = np.empty((len(x), p[f"W{n - 1}"].shape[1]))
    # the weights are built once per distinct phase and applied to each of its samples
    phases, which = np.unique(phase, return_inverse=True)
    for j, ph in enumerate(phases):
        s = (ph % (2 * np.pi)) / (2 * np.pi) * k_ctrl
        mu = s - np.floor(s)
        k1 = int(np.floor(s)) % k_ctrl
        k0, k2, k3 = (k1 - 1) % k_ctrl, (k1 + 1) % k_ctrl, (k1 + 2) % k_ctrl

        def cubic(a, k0=k0, k1=k1, k2=k2, k3=k3, mu=mu):
            y0, y1, y2, y3 = a[k0], a[k1], a[k2], a[k3]
            return (y1 + mu * (0.5 * y2 - 0.5 * y0)
                    + mu**2 * (y0 - 2.5 * y1 + 2.0 * y2 - 0.5 * y3)
                    + mu**3 * (1.5 * y1 - 1.5 * y2 + 0.5 * y3 - 0.5 * y0))

        weights = [(cubic(p[f"W{i}"]), cubic(p[f"b{i}"])) for i in range(n)]
        for r in np.flatnonzero(which.reshape(-1) == j):
            h = x[r]
            for i, (w, bias) in enumerate(weights):
                h = w @ h + bias
                if i < n - 1:
                    h = np.maximum(h, 0) + np.exp(np.minimum(h, 0)) - 1
            out[r] = h
    return out
