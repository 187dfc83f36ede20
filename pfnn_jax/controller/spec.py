"""The controller's static model (:class:`ControllerSpec`, built by :func:`make_spec`), its
per-character state (:class:`ControllerState`, reset by :func:`initial_state`) and the
stick input (:class:`Control`). Trajectory constants come from the layout
(:mod:`pfnn_jax.body.layout`): 120 points, the current one at 60."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import host
from pfnn_jax.body.layout import N_GAITS, WINDOW
from pfnn_jax.body.rig import Rig
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.models import phase as phase_lib
from pfnn_jax.solvers import foot_ik

NOW = WINDOW  # the current point of the trajectory
LENGTH = 2 * WINDOW  # trajectory points: 0 .. NOW - 1 past, NOW now, NOW + 1 .. future


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static model: network parameters (control points), normalisation, phase mode,
    the :class:`pfnn_jax.body.rig.Rig` (joints, roles, X / Y layout, stance heights, the stick's
    walk and jog speeds) and Holden's constants. ``table`` holds the 50 precomputed
    phases for the table modes and, under ``coefficients``, each entry's coefficients over
    the control points (vmapped characters multiply through those:
    :func:`pfnn_jax.models.network.table_forward`)."""

    params: dict
    xmean: jax.Array
    xstd: jax.Array
    ymean: jax.Array
    ystd: jax.Array
    table: dict | None = None
    mode: str = dataclasses.field(default="cubic", metadata={"static": True})
    velocity_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    direction_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    strafe_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    crouch_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    gait_smooth: float = dataclasses.field(default=0.1, metadata={"static": True})
    joint_smooth: float = dataclasses.field(default=0.5, metadata={"static": True})
    # a network with styles: the style weights move towards the stick's style by at most
    # this much a frame, so a switch from one style to another takes 0.5 s at 60 fps
    style_rate: float = dataclasses.field(default=1.0 / 30.0, metadata={"static": True})
    # how a blend of styles (during a switch) reaches the network: "inputs" (the blended
    # weights are the input's style block) or "outputs" (the network is evaluated at the
    # two largest styles' own one-hot codes and its outputs are blended by their
    # weights; a pure style is evaluated exactly once, as with "inputs"). make_spec's
    # default: outputs for the FiLM variant, whose modulation at blended codes is off
    # what it was trained on, inputs otherwise
    style_blend: str = dataclasses.field(default="inputs", metadata={"static": True})
    use_foot_ik: bool = dataclasses.field(default=True, metadata={"static": True})
    ik: foot_ik.FootIKConfig = dataclasses.field(default=foot_ik.FootIKConfig(),
                                                 metadata={"static": True})
    rig: Rig = dataclasses.field(default=None, metadata={"static": True})  # make_spec sets it
    # the network: a PFNN (exact cubic, or Holden's table modes above) or any model of
    # pfnn_jax.models.baselines, evaluated exactly with its own interpolation
    kind: str = dataclasses.field(default="pfnn", metadata={"static": True})
    interpolation: str = dataclasses.field(default="cubic", metadata={"static": True})
    gating_idx: tuple | None = dataclasses.field(default=None, metadata={"static": True})


def make_spec(params, norm, mode="cubic", *, rig: Rig, use_foot_ik=True,
              ik: foot_ik.FootIKConfig | None = None, kind="pfnn", interpolation="cubic",
              gating_idx=None, style_blend=None):
    """A spec from control points and Holden's four normalisation vectors.

    ``mode``: ``cubic`` (exact Catmull-Rom over the 4 control points, the training
    function), ``holden_cubic`` (his cubic mode: cubic over the table entries 0/12/25/37),
    ``linear`` (10 table entries) or ``constant`` (50). ``rig``: the network's rig
    (``load_network``'s ``info["rig"]``: a network is always made for one rig, so
    there is no default); its sizes must fit the weights. ``use_foot_ik`` toggles the
    demo's foot IK (its Start button; on by default, as in the demo); ``ik`` its
    constants (the rig's legs and stance heights are filled in,
    :func:`pfnn_jax.solvers.foot_ik.config_for`). ``kind`` / ``interpolation``: a network
    trained as another model of :mod:`pfnn_jax.models.baselines` or with another phase
    interpolation (the ablations), evaluated exactly (``mode`` cubic); ``gating_idx``:
    MANN's gating columns or the FiLM variant's style columns (by default the rig's,
    :func:`pfnn_jax.models.baselines.condition_indices`). ``style_blend``: ``inputs`` or
    ``outputs`` (see :class:`ControllerSpec`; None: outputs for ``pfnn_film``, else
    inputs). ``kind="matching"``: ``params``
    is a motion-matching database (:func:`pfnn_jax.models.matching.build`) searched in
    place of a network."""
    if kind == "matching":  # motion matching (pfnn_jax.models.matching): a database, no weights
        from pfnn_jax.models import matching

        matching.check(params, rig, "controller")
    else:
        n_in = np.shape(params["W0"])[-1] - (2 if kind == "mlp_phase" else 0)
        rig.check_dims(n_in, np.shape(params["W2"])[-2], "controller")
    exact_only = kind != "pfnn" or interpolation != "cubic"
    if exact_only and mode != "cubic":
        raise ValueError(f"controller: mode {mode!r} is for PFNNs trained with the cubic; "
                         f"a {kind} / {interpolation} network is evaluated exactly (mode cubic)")
    if np.shape(norm["Xmean"])[-1] != rig.layout.x_dim or np.shape(norm["Ymean"])[-1] != rig.layout.y_dim:
        raise ValueError(f"controller: normalisation sizes {np.shape(norm['Xmean'])} / "
                         f"{np.shape(norm['Ymean'])} do not fit rig {rig.name!r}")
    p = {k: host.to_device(v, None if kind == "matching" else np.float32) for k, v in params.items()}
    if mode not in ("cubic", "linear", "constant", "holden_cubic"):
        raise ValueError(f"unknown phase mode {mode!r}: cubic, holden_cubic, linear or constant")
    table = None
    if mode != "cubic":  # Holden's 50 phases (holden_cubic: files 0, 12, 25, 37 as control points)
        table = phase_lib.precompute_table(p)
        k = jax.tree_util.tree_leaves(p)[0].shape[0]
        table["coefficients"] = phase_lib.table_coefficients(phase_lib.HOLDEN_TABLE_SIZE, k)
    f = lambda k: host.to_device(norm[k])
    style_blend = style_blend or ("outputs" if kind == "pfnn_film" else "inputs")
    if style_blend not in ("inputs", "outputs"):
        raise ValueError(f"controller: style_blend {style_blend!r}: inputs or outputs")
    if style_blend == "outputs" and mode != "cubic":
        raise ValueError(f"controller: style_blend outputs evaluates the network exactly (mode cubic), "
                         f"not mode {mode!r}")
    if gating_idx is None and kind in ("mann", "mann_manifold", "pfnn_film"):
        from pfnn_jax.models import baselines

        gating_idx = baselines.condition_indices(kind, rig)
    return ControllerSpec(p, f("Xmean"), f("Xstd"), f("Ymean"), f("Ystd"), table, mode,
                          use_foot_ik=use_foot_ik, ik=foot_ik.config_for(rig, ik), rig=rig,
                          kind=kind, interpolation=interpolation, style_blend=style_blend,
                          gating_idx=None if gating_idx is None else tuple(int(i) for i in gating_idx))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerState:
    """Per-character dynamic state (all jax arrays).

    The trajectory is kept one array per axis (the array convention's one exception,
    :mod:`pfnn_jax`): ``traj_x`` / ``traj_y`` / ``traj_z`` (120,) positions, ``traj_dx`` /
    ``traj_dy`` / ``traj_dz`` (120,) unit horizontal directions, ``traj_gait_by_kind``
    (6, 120) stand, walk, jog, crouch, jump, bump (as Holden's ``Trajectory`` keeps its
    gaits), because vmapped over characters a (..., 120, 3) array puts the three
    components on the minor axis, where a CPU cannot vectorise the step's elementwise
    work, and a (..., 3, 120) one is carried through a scan in a layout of XLA's choosing
    that every frame's new trajectory is transposed into (``bench --suite controller``
    measures it; docs/performance.md). The properties ``traj_pos`` (..., 120, 3),
    ``traj_dir`` and ``traj_gait`` (..., 120, 6) give the conventional layout,
    ``traj_pos_by_axis`` / ``traj_dir_by_axis`` (..., 3, 120) the stacked one.
    traj_height (120,), target_vel (3,), target_dir (3,),
    strafe (), crouch (), phase () radians, joint_pos (J, 3), joint_vel (J, 3) world,
    joint_rot (J, 4) global rotations, foot: the foot-lock state (:class:`FootIKState`),
    style (S,) the style weights the network is given (S = 0 without styles), model: the
    model's own state (``{}`` for a network; ``{"manifold": (2 M,)}`` for a network whose
    layout has M learned phase channels, the phase manifold it is given, advanced each
    frame by its own prediction; motion matching's row playing and its transition
    offset, :func:`pfnn_jax.models.matching.initial_state`).
    """

    traj_x: jax.Array
    traj_y: jax.Array
    traj_z: jax.Array
    traj_dx: jax.Array
    traj_dy: jax.Array
    traj_dz: jax.Array
    traj_gait_by_kind: jax.Array
    traj_height: jax.Array
    target_vel: jax.Array
    target_dir: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    phase: jax.Array
    joint_pos: jax.Array
    joint_vel: jax.Array
    joint_rot: jax.Array
    foot: foot_ik.FootIKState
    style: jax.Array
    model: dict = dataclasses.field(default_factory=dict)

    @property
    def traj_pos_by_axis(self) -> jax.Array:
        """(..., 3, 120) trajectory positions x / y / z, cm."""
        return jnp.stack([self.traj_x, self.traj_y, self.traj_z], -2)

    @property
    def traj_dir_by_axis(self) -> jax.Array:
        """(..., 3, 120) trajectory directions x / y / z."""
        return jnp.stack([self.traj_dx, self.traj_dy, self.traj_dz], -2)

    @property
    def traj_pos(self) -> jax.Array:
        """(..., 120, 3) trajectory positions, cm."""
        return jnp.swapaxes(self.traj_pos_by_axis, -1, -2)

    @property
    def traj_dir(self) -> jax.Array:
        """(..., 120, 3) trajectory directions (unit, horizontal)."""
        return jnp.swapaxes(self.traj_dir_by_axis, -1, -2)

    @property
    def traj_gait(self) -> jax.Array:
        """(..., 120, 6) gait weights: stand, walk, jog, crouch, jump, bump."""
        return jnp.swapaxes(self.traj_gait_by_kind, -1, -2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Control:
    """Stick input: move (2,) in [-1, 1] (x right, y forward, camera frame), camera_dir
    (3,) horizontal, run in [0, 1] (Holden's right trigger: speed walk + (jog - walk) run
    cm/frame with the rig's speeds, 2.5 + 5 run for Holden's; jog gait when > 0), strafe
    in [0, 1], crouch target 0/1, responsive 0/1; style (S,) the style weights asked for
    (a one-hot row of the rig's ``styles``; None keeps the character's style), for a
    network trained with styles."""

    move: jax.Array
    camera_dir: jax.Array
    run: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    responsive: jax.Array
    style: jax.Array | None = None

    @staticmethod
    def make(move=(0.0, 0.0), camera_dir=(0.0, 0.0, 1.0), run=0.0, strafe=0.0, crouch=0.0,
             responsive=0.0, style=None):
        f = host.to_device
        return Control(f(move), f(camera_dir), f(run), f(strafe), f(crouch), f(responsive),
                       None if style is None else f(style))


def style_weights(rig: Rig, name: str, where: str = "style") -> np.ndarray:
    """(S,) the one-hot style weights of style ``name`` of ``rig`` (for ``Control.style``)."""
    return np.eye(len(rig.styles), dtype=np.float32)[rig.style_index(name, where)]



def initial_state(spec: ControllerSpec, position=(0.0, 0.0, 0.0), terrain: Heightmap | None = None,
                  style: int = 0):
    """Holden's reset: every trajectory point at ``position`` facing +Z, standing, phase 0,
    the pose of Ymean placed at the root; a network with styles starts in its style number
    ``style`` (of ``rig.styles``). One jitted computation: run eagerly, its few dozen
    operations would each compile and keep an executable resident."""
    return _initial_state(spec, host.to_device(position), terrain, host.to_device(style, np.int32))


@jax.jit
def _initial_state(spec, position, terrain, style):
    pos = position
    if terrain is not None:
        pos = pos.at[1].set(terrain.sample(pos[0], pos[2]))
    along = lambda v: jnp.full((LENGTH,), v, jnp.float32)  # one trajectory axis, constant
    gait = jnp.zeros((N_GAITS, LENGTH)).at[0].set(1.0)
    lay, J = spec.rig.layout, spec.rig.n_joints
    jp = spec.ymean[lay.y_joint_pos:lay.y_joint_pos + 3 * J].reshape(J, 3) + pos
    return ControllerState(
        traj_x=along(pos[0]), traj_y=along(pos[1]), traj_z=along(pos[2]), traj_dx=along(0.0),
        traj_dy=along(0.0), traj_dz=along(1.0), traj_gait_by_kind=gait,
        traj_height=along(pos[1]), target_vel=jnp.zeros(3),
        target_dir=jnp.array([0.0, 0.0, 1.0]), strafe=jnp.float32(0.0),
        crouch=jnp.float32(0.0), phase=jnp.float32(0.0), joint_pos=jp,
        joint_vel=jnp.zeros((J, 3)), joint_rot=quat.identity((J,)),
        foot=foot_ik.initial_state(spec.ik, jp),
        style=jax.nn.one_hot(style, len(spec.rig.styles), dtype=jnp.float32),
        model=_initial_model_state(spec))


def _initial_model_state(spec):
    if spec.kind == "matching":
        from pfnn_jax.models import matching

        return matching.initial_state(spec.rig)
    lay = spec.rig.layout
    if lay.n_phases:  # the data's mean manifold (Xmean's block) until the network moves it
        return {"manifold": spec.xmean[lay.x_manifold:lay.x_manifold + 2 * lay.n_phases]}
    return {}


