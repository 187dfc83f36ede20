"""Holden's PFNN runtime loop (``demo/pfnn.cpp``, pre_render + post_render) as a pure stepper.

``step(spec, state, control, terrain) -> (state, pose)`` advances one 60 fps frame;
``rollout`` scans it over T frames; both jit, and vmap over characters. Units are Holden's:
centimetres, per frame, radians; Y up; a trajectory of 120 points (0-59 past, 60 now,
61-119 future) of which every 10th enters the network (pfnn-reference.md section 1.9).

After the network the displayed pose goes through Holden's foot IK and contact locking
(:mod:`pfnn_jax.solvers.foot_ik`); as in the demo that changes the output pose only, never the
joint positions fed back to the network. Scripted stick input is in
:mod:`pfnn_jax.controller.stick`, the output metrics in :mod:`pfnn_jax.controller.metrics`; the command
``python -m experiments.play`` writes BVH, a trace, an HTML viewer and the metrics.
"""


from pfnn_jax.controller.frame import mix_directions, mix_yaws, rollout, step
from pfnn_jax.controller.spec import (
    LENGTH,
    NOW,
    Control,
    ControllerSpec,
    ControllerState,
    initial_state,
    make_spec,
    style_weights,
)
from pfnn_jax.controller.stepper import Stepper

__all__ = ["LENGTH", "NOW", "Control", "ControllerSpec", "ControllerState", "Stepper", "initial_state",
           "make_spec", "mix_directions", "mix_yaws", "rollout", "step", "style_weights"]
