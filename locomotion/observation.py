"""The policy observation, written once for numpy (CPU runtime) and jax.numpy (MJX training).

`xp` is the array module; both pass the same quantities in the same frames, so the layout in
config.OBS_LAYOUT cannot drift between training and evaluation.
"""

from __future__ import annotations

from locomotion import config as cfg


def gravity_in_body(rot_body_to_world):
    """Unit gravity direction in the body frame: R^T (0, 0, -1), i.e. minus R's last row."""
    return -rot_body_to_world[2, :]


def policy_observation(xp, local_linvel, gyro, gravity, joint_pos, joint_vel, last_action, command):
    parts = (local_linvel, gyro, gravity, joint_pos - cfg.DEFAULT_POSE, joint_vel, last_action, command)
    return xp.concatenate([xp.asarray(p).reshape(-1) for p in parts])
