"""The character's body: the skeleton (forward kinematics), the Rig (joints, feet, legs,
effectors, the network's layout) and the layout of the network's vectors."""
