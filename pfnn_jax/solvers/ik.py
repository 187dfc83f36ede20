"""Inverse kinematics on joint positions: analytic two-bone IK and FABRIK.

All functions broadcast over leading batch dimensions (one chain or 100,000), contain
no data-dependent Python control flow, and are jit/vmap friendly. Positions are
(..., 3) in any consistent unit; the ``eps`` guards are absolute (in those units).

Two-bone IK (ozz-animation's ``IKTwoBoneJob`` shape): the mid joint bends about its
current hinge axis (the normal of the a-b-c plane), then the whole chain is rotated so
the end reaches the target and the mid joint lies in the plane of the pole. The result
is returned as positions and as world-space delta rotations (``qa`` about ``a``, ``qb``
about ``b``) with :func:`two_bone_local_corrections` turning them into corrections to
right-multiply onto the local rotations of a skeleton's joints a and b. The solve runs
on components (:mod:`pfnn_jax.geometry.components`) with angles as (sin, cos) pairs: no atan2,
sin or cos, one square root per chain of fallbacks, which XLA's CPU backend vectorises
(about 5x faster at 65,536 chains than the same maths on (..., 3) arrays).

FABRIK (Aristidou and Lasenby 2011, "FABRIK: a fast, iterative solver for the inverse
kinematics problem"): alternating backward (end to root) and forward (root to end)
passes of bone-length re-projection, a fixed iteration budget in a ``lax.while_loop``
that also stops when every chain in the batch is within ``tolerance`` (chains already
converged are masked), optional per-joint hinge/cone constraints and a pole.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from pfnn_jax.geometry import components as C
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.vec import unit, unit_or

EPS = 1e-6


def _norm(v, keepdims=False):
    return quat.safe_norm(v, keepdims=keepdims, eps=1e-12)


def _any_perpendicular(u):
    """A unit vector perpendicular to the unit vector u."""
    ax = jnp.where(jnp.abs(u[..., :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    p = jnp.cross(u, ax)
    return p / jnp.maximum(_norm(p, keepdims=True), 1e-12)


def _reject(v, u):
    """Component of v perpendicular to the unit vector u."""
    return v - jnp.sum(v * u, axis=-1, keepdims=True) * u


def _twist(u, p_from, p_to):
    """Rotation about unit axis u taking the direction of p_from's projection to p_to's."""
    a = _reject(p_from, u)
    b = _reject(p_to, u)
    ang = jnp.arctan2(jnp.sum(u * jnp.cross(a, b), axis=-1), jnp.sum(a * b, axis=-1))
    ok = (_norm(a) > EPS) & (_norm(b) > EPS)
    return quat.quat_from_axis_angle(u, jnp.where(ok, ang, 0.0))


def soften_distance(dist, chain_length, soften):
    """ozz/Holden-style soft IK: distances past ``soften * chain_length`` are compressed
    exponentially so the chain approaches straight smoothly instead of snapping.
    ``soften`` in (0, 1]; 1 disables softening."""
    da = soften * chain_length
    ds = chain_length - da
    active = (dist > da) & (ds > 1e-12)
    ds_safe = jnp.where(active, ds, 1.0)  # double-where: finite gradients when inactive
    excess = jnp.where(active, dist - da, 0.0)
    soft = da + ds_safe * (1.0 - jnp.exp(-excess / ds_safe))
    return jnp.where(active, soft, dist)


def _two_bone(a, b, c, target, pole, weight, soften, eps):
    """The two-bone solve on components (:mod:`pfnn_jax.components`): returns
    ``(qa, qb, reached)`` with qa, qb as (w, x, y, z) tuples. No transcendental calls:
    angles travel as (sin, cos) pairs and rotations are built from half angles."""
    l1 = C.norm(C.sub(b, a))
    l2 = C.norm(C.sub(c, b))
    length = l1 + l2
    d = C.sub(target, a)
    dist = C.norm(d)
    # Direction to the target, with fallbacks for a target at the root.
    zero, one = jnp.zeros_like(l1), jnp.ones_like(l1)
    u = C.first_direction((d, eps), (C.sub(c, a), EPS), (C.sub(b, a), EPS), (zero, one, zero))
    if isinstance(soften, (int, float)) and soften >= 1:
        dist_s = dist  # soften_distance(dist, length, 1) is dist
    else:
        dist_s = soften_distance(dist, length, soften)
    reach = jnp.clip(dist_s, jnp.abs(l1 - l2), length)
    reached = (dist <= length + eps) & (dist >= jnp.abs(l1 - l2) - eps)

    # Bend direction: pole, else the current bend, else any perpendicular.
    v = C.first_direction((C.reject(C.sub(pole, a), u), EPS), (C.reject(C.sub(b, a), u), EPS),
                          C.perpendicular(u))

    # Desired mid joint and end: law of cosines at a, in the factored form
    # 1 -+ cos = (..)(..) / (2 l1 reach) that stays exact for a straight or folded chain.
    inv_a = 1.0 / jnp.maximum(2.0 * l1 * reach, 1e-12)
    omc_a = jnp.maximum((l2 - l1 + reach) * (l1 + l2 - reach), 0.0) * inv_a
    opc_a = jnp.maximum((l1 + reach - l2) * (l1 + reach + l2), 0.0) * inv_a
    cos_a = jnp.clip(0.5 * (opc_a - omc_a), -1.0, 1.0)
    sin_a = jnp.sqrt(jnp.minimum(omc_a * opc_a, 1.0))
    b_goal = C.add(a, C.scale(C.add(C.scale(u, cos_a), C.scale(v, sin_a)), l1))
    c_goal = C.add(a, C.scale(u, reach))

    # 1. Bend the mid joint about its hinge axis to the desired interior angle. The
    #    angles are (sin, cos) pairs (|ba x bc|, ba . bc) and the law of cosines at b;
    #    the bend (current - desired) by the difference identities, precise near 0 and pi.
    ba = C.sub(a, b)
    bc = C.sub(c, b)
    normal = C.cross(C.sub(b, a), bc)  # the a-b-c plane normal, |.| = l1 l2 sin(angle)
    s_cur, c_cur = C.norm(normal), C.dot(ba, bc)
    inv_b = 1.0 / jnp.maximum(2.0 * l1 * l2, 1e-12)
    omc_b = jnp.maximum((reach - l1 + l2) * (reach + l1 - l2), 0.0) * inv_b
    opc_b = jnp.maximum((l1 + l2 - reach) * (l1 + l2 + reach), 0.0) * inv_b
    s_new, c_new = jnp.sqrt(omc_b * opc_b), 0.5 * (opc_b - omc_b)
    # current hinge: the a-b-c plane normal, when the chain is bent by more than ~0.01 deg
    # (relative test: a float-noise cross product of a straight chain has no direction)
    # A straight chain has no hinge: bend so the mid joint goes to the pole side (the end
    # swings to -v), which needs no 180-degree twist of the chain afterwards.
    along = C.where(l1 > EPS, C.sub(b, a), u)  # the upper bone, else u
    hinge = C.first_direction((normal, 2e-4 * jnp.maximum(l1 * l2, 1e-12)),
                              (C.cross(v, C.sub(b, a)), EPS), C.perpendicular(along))
    ch, sh = C.half_angle(s_cur * c_new - c_cur * s_new, c_cur * c_new + s_cur * s_new)
    degenerate = (l1 < eps) | (l2 < eps)
    qb = C.quat_axis_half(hinge, jnp.where(degenerate, 1.0, ch), jnp.where(degenerate, 0.0, sh))
    c_bent = C.add(b, C.quat_mul_vec(qb, bc))

    # 2. Swing the chain so the end points at the target, 3. twist it about u so the mid
    #    joint lies in the pole plane.
    # (If the end coincides with a, a folded chain, swing the upper bone directly; the
    # twist below is then the identity. The bend put c at distance reach from a.)
    fold = reach < eps
    qa1 = C.quat_between(C.where(fold, C.sub(b, a), C.sub(c_bent, a)),
                         C.where(fold, C.sub(b_goal, a), C.sub(c_goal, a)))
    # The twist about u taking the swung upper bone into the pole plane: in the frame
    # (v, u x v) of the plane normal to u the bone's direction is (b.v, -b.(v x u)) and
    # the goal's is (1, 0) (b_goal - a = l1 (cos_a u + sin_a v)).
    b_swung = C.quat_mul_vec(qa1, C.sub(b, a))
    tc_, ts_ = C.dot(b_swung, v), C.dot(b_swung, C.cross(v, u))
    ok = (tc_ * tc_ + ts_ * ts_ > EPS * EPS) & (l1 * sin_a > EPS)
    tc, ts = C.half_angle(ts_, tc_)
    qa2 = C.quat_axis_half(u, jnp.where(ok, tc, 1.0), jnp.where(ok, ts, 0.0))
    qa = C.quat_mul(qa2, qa1)

    if isinstance(weight, (int, float)) and weight == 1:
        return C.quat_normalize(qa), C.quat_normalize(qb), reached  # slerp(1, q, 1) = q
    w = jnp.asarray(weight, l1.dtype)
    return C.quat_power(qa, w), C.quat_power(qb, w), reached


def _split_inputs(*vs):
    return [C.split(v) for v in jnp.broadcast_arrays(*(jnp.asarray(v) for v in vs))]


def two_bone_ik_rotations(a, b, c, target, pole, *, weight=1.0, soften=1.0, eps=EPS):
    """Analytic two-bone IK as world-space delta rotations.

    Args:
      a, b, c: (..., 3) root (hip/shoulder), mid (knee/elbow) and end (ankle/wrist).
      target: (..., 3) where c should go; pole: (..., 3) a point the mid joint bends
        towards (the bend plane is the one through a, target and pole).
      weight: (...) in [0, 1], blends the corrections from identity (slerp).
      soften: (...) in (0, 1], see :func:`soften_distance`.
    Returns:
      qa (..., 4): rotation about a applied to the whole chain;
      qb (..., 4): rotation about b applied to the lower bone, *before* qa, so that
        ``b' = a + qa (b - a)`` and ``c' = b' + qa qb (c - b)``;
      reached (...): bool, the target lies within the chain's reach (and weight = 1
        would put c on it).
    Bone lengths are kept exactly; an unreachable target gives a straight chain pointing
    at it; a target at the root, a pole on the a-target line or zero-length bones give
    finite results.
    """
    qa, qb, reached = _two_bone(*_split_inputs(a, b, c, target, pole), weight, soften, eps)
    return C.stack(qa), C.stack(qb), reached


def two_bone_ik(a, b, c, target, pole, *, weight=1.0, soften=1.0, eps=EPS):
    """Two-bone IK on positions: returns the new mid and end positions ``(b_new, c_new)``.

    See :func:`two_bone_ik_rotations` for the arguments; ``a`` never moves.
    """
    a, b, c, target, pole = _split_inputs(a, b, c, target, pole)
    qa, qb, _ = _two_bone(a, b, c, target, pole, weight, soften, eps)
    b_new = C.add(a, C.quat_mul_vec(qa, C.sub(b, a)))
    c_new = C.add(b_new, C.quat_mul_vec(C.quat_mul(qa, qb), C.sub(c, b)))
    return C.stack(b_new), C.stack(c_new)


def two_joint_holden(a, b, c, target, fallback_axis, eps=1.0):
    """Holden's demo ``IK::two_joint`` (pfnn.cpp) as world-space deltas, batched.

    The chain bends in its current a-b-c plane (the network's knee direction); with a
    straight chain the bend axis is ``cross(fallback_axis, c - a)`` (pass the facing
    direction for a knee that bends forwards). The reach is clamped to
    [eps, l1 + l2 - eps] as in the demo (eps = 1 cm: never fully straight). Far fewer
    operations than :func:`two_bone_ik_rotations` (which takes a pole and handles every
    degenerate case), which matters per frame on a CPU.

    Returns (qa, qb) with the convention of :func:`two_bone_ik_rotations`.
    """
    def angle(u, v):
        return jnp.arccos(jnp.clip(jnp.sum(unit(u) * unit(v), -1), -1.0, 1.0))

    lc = jnp.linalg.norm(b - a, axis=-1)
    la = jnp.linalg.norm(b - c, axis=-1)
    lt = jnp.clip(jnp.linalg.norm(target - a, axis=-1), eps, jnp.maximum(lc + la - eps, eps))
    ac_ab_0 = angle(c - a, b - a)
    ba_bc_0 = angle(a - b, c - b)
    ac_at_0 = angle(c - a, target - a)
    ac_ab_1 = jnp.arccos(jnp.clip((la * la - lc * lc - lt * lt) / jnp.minimum(-2.0 * lc * lt, -1e-8), -1, 1))
    ba_bc_1 = jnp.arccos(jnp.clip((lt * lt - lc * lc - la * la) / jnp.minimum(-2.0 * lc * la, -1e-8), -1, 1))
    n0 = jnp.cross(b - a, c - a)
    straight = jnp.linalg.norm(n0, axis=-1, keepdims=True) < 1e-3 * (lc * la)[..., None]
    a0 = unit(jnp.where(straight, jnp.cross(fallback_axis, c - a), n0))
    n1 = jnp.cross(target - a, c - a)
    a1 = unit(jnp.where(jnp.linalg.norm(n1, axis=-1, keepdims=True) < 1e-6, a0, n1))
    r0 = quat.quat_from_axis_angle(-a0, ac_ab_1 - ac_ab_0)
    r1 = quat.quat_from_axis_angle(-a0, ba_bc_1 - ba_bc_0)
    r2 = quat.quat_from_axis_angle(-a1, ac_at_0)
    return quat.quat_mul(r2, r0), r1


def two_bone_local_corrections(grot_a, grot_b, qa, qb):
    """Turn world deltas (qa, qb) into corrections for local rotations.

    With ``lrot[a] <- lrot[a] * ca`` and ``lrot[b] <- lrot[b] * cb`` the new global
    rotations are ``qa grot_a`` and ``qa qb grot_b``, i.e. FK of the corrected pose
    moves b and c exactly as :func:`two_bone_ik` does.
    """
    ca = quat.quat_mul(quat.quat_inv(grot_a), quat.quat_mul(qa, grot_a))
    cb = quat.quat_mul(quat.quat_inv(grot_b), quat.quat_mul(qb, grot_b))
    return ca, cb


# --- FABRIK ------------------------------------------------------------------------------

NO_CONSTRAINT, HINGE, CONE = 0, 1, 2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JointConstraints:
    """Per-joint constraints of a FABRIK chain of N joints (arrays, broadcastable).

    The constraint of joint i (1 <= i <= N - 2) limits the direction of bone i -> i+1
    relative to the parent bone i-1 -> i; entries for joints 0 and N-1 are ignored.

    Attributes:
      kind: (..., N) int, NO_CONSTRAINT (0), HINGE (1) or CONE (2).
      axis: (..., N, 3) hinge axis in world space (unit); bone i stays in the plane
        normal to it, at a signed angle from the parent bone in [min_angle, max_angle]
        (right-hand rule about the axis).
      min_angle, max_angle: (..., N) hinge limits in radians.
      cone_angle: (..., N) maximum angle in radians between bone i and its parent bone.
    """

    kind: jax.Array
    axis: jax.Array
    min_angle: jax.Array
    max_angle: jax.Array
    cone_angle: jax.Array

    @staticmethod
    def none(n):
        return JointConstraints(
            kind=jnp.zeros((n,), jnp.int32), axis=jnp.tile(jnp.array([1.0, 0.0, 0.0]), (n, 1)),
            min_angle=jnp.full((n,), -jnp.pi), max_angle=jnp.full((n,), jnp.pi),
            cone_angle=jnp.full((n,), jnp.pi))

    def with_hinge(self, i, axis, min_angle, max_angle):
        axis = jnp.asarray(axis, jnp.float32)
        axis = unit(axis)
        return dataclasses.replace(
            self, kind=self.kind.at[..., i].set(HINGE), axis=self.axis.at[..., i, :].set(axis),
            min_angle=self.min_angle.at[..., i].set(min_angle),
            max_angle=self.max_angle.at[..., i].set(max_angle))

    def with_cone(self, i, angle):
        return dataclasses.replace(self, kind=self.kind.at[..., i].set(CONE),
                                   cone_angle=self.cone_angle.at[..., i].set(angle))


def _constrain(d, pd, kind, axis, lo, hi, cone):
    """Apply joint constraints to the unit bone direction d given unit parent dir pd."""
    # Cone: rotate d towards pd until the angle is at most ``cone``.
    cosang = jnp.sum(d * pd, -1, keepdims=True)
    perp = unit_or(_reject(d, pd), _any_perpendicular(pd), EPS)
    c = cone[..., None]
    d_cone = jnp.where(cosang < jnp.cos(c), jnp.cos(c) * pd + jnp.sin(c) * perp, d)
    # Hinge: project into the plane normal to the axis, clamp the signed angle.
    pd_p = unit_or(_reject(pd, axis), _any_perpendicular(axis), EPS)
    d_p = unit_or(_reject(d, axis), pd_p, EPS)
    ang = jnp.arctan2(jnp.sum(axis * jnp.cross(pd_p, d_p), -1), jnp.sum(pd_p * d_p, -1))
    ang = jnp.clip(ang, lo, hi)
    d_hinge = quat.quat_mul_vec(quat.quat_from_axis_angle(axis, ang), pd_p)
    k = kind[..., None]
    return jnp.where(k == HINGE, d_hinge, jnp.where(k == CONE, d_cone, d))


def _rotate_towards_pole(prev, cur, nxt, pole):
    """Rotate joint ``cur`` about the line prev -> nxt so it lies on the pole's side."""
    axis = unit_or(nxt - prev, jnp.zeros_like(prev), EPS)
    rel = cur - prev
    q = _twist(axis, rel, pole - prev)
    ok = _norm(nxt - prev) > EPS
    return jnp.where(ok[..., None], prev + quat.quat_mul_vec(q, rel), cur)


def _unbend(chain, lengths, dirs, pole):
    """Bend an exactly straight chain slightly (towards the pole, else any side).

    FABRIK keeps a collinear chain collinear forever, so it could never fold to reach a
    target on its own line (e.g. at the root); a small bend breaks the symmetry. Chains
    that are not straight are returned unchanged.
    """
    n = chain.shape[-2]
    if n < 3:
        return chain
    d0 = dirs[..., :1, :]
    off_line = _norm(jnp.cross(dirs, d0))  # (..., N-1)
    straight = jnp.all(off_line < 1e-4, axis=-1)
    side = _any_perpendicular(dirs[..., 0, :])
    if pole is not None:
        side = unit_or(_reject(pole - chain[..., 0, :], dirs[..., 0, :]), side, EPS)
    eps_len = 0.05 * jnp.min(jnp.where(lengths > 0, lengths, jnp.inf), axis=-1)
    eps_len = jnp.where(jnp.isfinite(eps_len), eps_len, 0.0)
    pts = [chain[..., 0, :]]
    for i in range(n - 1):
        nxt = chain[..., i + 1, :]
        if 1 <= i + 1 <= n - 2:
            nxt = nxt + eps_len[..., None] * side
        pts.append(pts[i] + lengths[..., i, None] * unit_or(nxt - pts[i], dirs[..., i, :], EPS))
    bent = jnp.stack(pts, axis=-2)
    return jnp.where(straight[..., None, None], bent, chain)


@functools.partial(jax.jit, static_argnames=("iterations",))
def fabrik(chain, target, *, iterations: int = 32, tolerance: float = 1e-3, pole=None,
           constraints: JointConstraints | None = None):
    """FABRIK on a chain of N >= 2 joint positions, root fixed, bone lengths kept.

    Args:
      chain: (..., N, 3) joint positions, root first.
      target: (..., 3) target of the last joint.
      iterations: maximum number of backward+forward passes (static). Most reachable
        targets converge in under 20; a target close to the root of a chain whose last
        bone is long can take a few hundred (FABRIK's known slow case).
      tolerance: absolute distance at which a chain counts as converged; converged
        chains stop changing (masked) and the loop ends when all have converged.
      pole: optional (..., 3) point that interior joints bend towards (chains of 3+).
        Meant for unconstrained chains: a hinge already fixes the bend plane.
      constraints: optional :class:`JointConstraints`.
    Jitted (``iterations`` static): an eager call compiles once per shape instead of
    dispatching the loop's set-up op by op (0.4 s a call at XLA's optimisation level 0).
    Returns:
      (chain_new (..., N, 3), residual (...)) with residual = |chain_new[-1] - target|.
      Unreachable targets (farther than the chain length) give a straight chain pointing
      at the target; a target at the root keeps a valid chain with finite values.
    """
    chain = jnp.asarray(chain)
    n = chain.shape[-2]
    if n < 2:
        raise ValueError(f"fabrik needs a chain of at least 2 joints, got {n}")
    if chain.shape[-1] != 3 or jnp.shape(target)[-1] != 3:
        raise ValueError(f"chain must be (..., N, 3) and target (..., 3); got {chain.shape}, "
                         f"{jnp.shape(target)}")
    batch = jnp.broadcast_shapes(chain.shape[:-2], jnp.shape(target)[:-1])
    chain = jnp.broadcast_to(chain, (*batch, n, 3))
    target = jnp.broadcast_to(jnp.asarray(target, chain.dtype), (*batch, 3))
    if pole is not None:
        pole = jnp.broadcast_to(jnp.asarray(pole, chain.dtype), (*batch, 3))

    root = chain[..., 0, :]
    bones = chain[..., 1:, :] - chain[..., :-1, :]
    lengths = _norm(bones)  # (..., N-1)
    # Fallback directions for coincident joints: the original bone directions, or up.
    up = jnp.broadcast_to(jnp.array([0.0, 1.0, 0.0], chain.dtype), bones.shape)
    rest_dirs = unit_or(bones, up, EPS)

    def solve_once(p):
        # Backward pass: end to root.
        q = [None] * n
        q[n - 1] = target
        for i in range(n - 2, -1, -1):
            q[i] = q[i + 1] + lengths[..., i, None] * unit_or(p[..., i, :] - q[i + 1],
                                                                -rest_dirs[..., i, :], EPS)
        # Forward pass: root to end, with constraints.
        r = [root]
        for i in range(n - 1):
            d = unit_or(q[i + 1] - r[i], rest_dirs[..., i, :], EPS)
            if constraints is not None and 1 <= i <= n - 2:
                pd = unit_or(r[i] - r[i - 1], rest_dirs[..., i - 1, :], EPS)
                d = _constrain(d, pd, constraints.kind[..., i], constraints.axis[..., i, :],
                               constraints.min_angle[..., i], constraints.max_angle[..., i],
                               constraints.cone_angle[..., i])
            r.append(r[i] + lengths[..., i, None] * d)
        if pole is not None and n >= 3:
            for i in range(1, n - 1):
                r[i] = _rotate_towards_pole(r[i - 1], r[i], r[i + 1], pole)
        return jnp.stack(r, axis=-2)

    def residual_of(p):
        return _norm(p[..., -1, :] - target)

    def cond(state):
        it, _, done = state
        return (it < iterations) & ~jnp.all(done)

    def body(state):
        it, p, done = state
        p_new = solve_once(p)
        p = jnp.where(done[..., None, None], p, p_new)
        return it + 1, p, residual_of(p) <= tolerance

    done0 = residual_of(chain) <= tolerance
    start = _unbend(chain, lengths, rest_dirs, pole)
    start = jnp.where(done0[..., None, None], chain, start)
    _, p, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), start, done0))

    # Unreachable: a straight chain from the root towards the target.
    dist = _norm(target - root)
    total = jnp.sum(lengths, axis=-1)
    u = unit_or(target - root, rest_dirs[..., 0, :], EPS)
    cum = jnp.concatenate([jnp.zeros_like(lengths[..., :1]), jnp.cumsum(lengths, -1)], -1)
    straight = root[..., None, :] + cum[..., None] * u[..., None, :]
    p = jnp.where((dist >= total)[..., None, None], straight, p)
    return p, residual_of(p)
