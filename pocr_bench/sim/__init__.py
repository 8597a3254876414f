"""Simulation: the keyframe environment, its PyBullet and SAPIEN backends, ManiSkill3 environments, parity."""
