"""Solvers on poses: IK (two-bone, FABRIK), foot IK, pose blending, contact resolution."""
