"""The scene stepper: PFNN characters, objects and interactions (the Neuranimation layer).

``step(spec, state, controls) -> (state, out)`` advances one 60 fps frame, as a recipe
(the stages in the order the code runs them, each a ``jax.named_scope`` in
:mod:`pfnn_jax.scene.step`):

1. the controller steps every character (:func:`pfnn_jax.controller.step`, vmapped); a
   running interaction that holds the character releases its stick;
2. objects integrate from last frame's state (:mod:`~pfnn_jax.scene.objects`): movable
   ones slide on the terrain with Coulomb friction and come to rest, standing on the
   terrain or on a box below; doors turn with damping, or follow a driving interaction;
3. interaction triggers and stage updates (a zone and a facing; time in the interaction)
   (:mod:`~pfnn_jax.scene.layers`);
4. clip sampling and pose blending: the interaction's clip is an additive layer on the
   locomotion pose, crossfaded in and out; an anchor places the pose at the object;
5. IK rigs (:mod:`~pfnn_jax.scene.rigs`): two-bone IK pulls hands and feet to the
   declared targets (weights ramp in and out at 2.5 per second, times each target's
   curve), FABRIK on the spine for a head target, the hips move to a hips target;
6. contact resolution (:mod:`~pfnn_jax.scene.resolve`): the character's collision spheres
   against every object; a static object pushes the character's root (its whole
   trajectory, not the pose), a movable one is pushed (shares split by mass, the push
   becomes its velocity), a hinged one (a door) turns;
7. pushed objects settle on their supports (no sinking, no hovering).

The declarations, the static ``SceneSpec`` and the ``SceneState`` live in
:mod:`~pfnn_jax.scene.spec`. Shapes are fixed when the spec is built (``make_scene``), so
everything jits and vmaps over independent scenes. Units: cm, seconds, radians; Y up.
"""

from pfnn_jax.scene.resolve import penetration
from pfnn_jax.scene.spec import (
                                 DT,
                                 Box,
                                 SceneSettings,
                                 SceneSpec,
                                 SceneState,
                                 Sphere,
                                 initial_state,
                                 limb_chains,
                                 make_scene,
)
from pfnn_jax.scene.step import rollout, step

__all__ = ["DT", "Box", "SceneSettings", "SceneSpec", "SceneState", "Sphere", "initial_state",
           "limb_chains", "make_scene", "penetration", "rollout", "step"]
