"""pfnn-jax: Phase-Functioned Neural Networks and interaction rigs in JAX.

Array convention (the one stated for the whole package):

* leading batch dimensions first; joints on axis -2; components last (the one exception:
  the controller's trajectory is stored one array per component, ``traj_x`` .. ``traj_dz``
  and ``traj_gait_by_kind`` (one row per gait), so that a CPU vectorises across its
  points; properties give it in the conventional layout);
* quaternions are (w, x, y, z), unit length, acting on column vectors;
* Y is up; the rest pose faces +Z with the character's left at +X (Holden's data);
* lengths are in the units of the data: Holden's features are in centimetres
  (CMU units times 5.6444), and his per-frame quantities are per 1/60 s frame;
* phases are radians in [0, 2 pi) in the API (Holden's database stores cycles [0, 1));
* names carry space and kind: ``lrot``/``lpos`` local (the parent joint's frame),
  ``grot``/``gpos`` global; other positions and directions are in world space unless the
  name ends in ``_cs`` (character space: the root's frame, as the network sees them).

Layers: each folder imports only from the folders before it in this list, and
``io`` and ``controller`` not from each other (``tests/test_layers.py``):

1. ``base``: errors, atomic writes, host transfers, compile options, dispatch, ``cond``;
2. ``geometry``: quaternions, vectors, component forms, the terrain's heightmap;
3. ``body``: the skeleton, the Rig, the X / Y layout;
4. ``runtime``: compile cache, memory readings, run records;
5. ``models``: the PFNN and its phase function, the baselines, dropout, native Adam;
6. ``solvers``: IK, foot IK, blending, contacts;
7. ``io`` (file formats) and ``controller`` (Holden's runtime loop);
8. ``scene``: the scene stepper, interactions, scene files.
"""

from pfnn_jax.body import skeleton
from pfnn_jax.body.skeleton import Skeleton, fk, global_to_local, mirror_map
from pfnn_jax.geometry import quat
from pfnn_jax.models import network, phase
from pfnn_jax.models.network import PFNN, init_pfnn, pfnn_forward
from pfnn_jax.models.phase import catmull_rom_weights, phase_function
from pfnn_jax.solvers import ik
from pfnn_jax.solvers.ik import fabrik, two_bone_ik, two_bone_ik_rotations, two_bone_local_corrections

__all__ = [
    "PFNN", "Skeleton", "catmull_rom_weights", "fabrik", "fk", "global_to_local", "ik",
    "init_pfnn", "mirror_map", "network", "pfnn_forward", "phase", "phase_function", "quat",
    "skeleton", "two_bone_ik", "two_bone_ik_rotations", "two_bone_local_corrections",
]

__version__ = "0.1.0"
