"""Domain randomisation over the MJX model, one draw per training world (Brax DR wrapper API)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jp
from mujoco import mjx

from locomotion.train.joystick import Joystick

FOOT_FRICTION_RANGE = (0.4, 1.2)
LINK_MASS_SCALE_RANGE = (0.9, 1.1)
BASE_MASS_ADD_KG_RANGE = (-1.0, 1.0)
BASE_COM_SHIFT_M = 0.03
FRICTIONLOSS_SCALE_RANGE = (0.5, 2.0)
ARMATURE_SCALE_RANGE = (0.9, 1.1)
WALL_PROB = 0.6
WALL_DISTANCE_M_RANGE = (0.4, 3.0)
NO_WALL_DISTANCE_M = 1000.0


def _wall_pose(rng: jax.Array):
    """A vertical plane at a random bearing and distance from the start, its normal facing the start."""
    k_has, k_dist, k_bearing = jax.random.split(rng, 3)
    distance = jp.where(
        jax.random.bernoulli(k_has, WALL_PROB),
        jax.random.uniform(k_dist, (), minval=WALL_DISTANCE_M_RANGE[0], maxval=WALL_DISTANCE_M_RANGE[1]),
        NO_WALL_DISTANCE_M,
    )
    bearing = jax.random.uniform(k_bearing, (), minval=-math.pi, maxval=math.pi)
    direction = jp.array([jp.cos(bearing), jp.sin(bearing), 0.0])
    # Rotate the plane's normal (+z) by 90 degrees about the horizontal axis z x (-direction).
    axis = jp.array([direction[1], -direction[0], 0.0])
    quat = jp.concatenate([jp.array([math.sqrt(0.5)]), math.sqrt(0.5) * axis])
    return direction * distance + jp.array([0.0, 0.0, 0.5]), quat


def randomize(env: Joystick, model: mjx.Model, rng: jax.Array):
    """Returns (batched model, in_axes) for `rng` of shape (num_worlds, 2)."""
    idx = env.idx
    foot_ids = jp.array(env.foot_geom_ids)
    dof = jp.array(idx.joint_dof_adr)

    def one(key):
        keys = jax.random.split(key, 7)
        friction = model.geom_friction.at[foot_ids, 0].set(
            jax.random.uniform(keys[0], (), minval=FOOT_FRICTION_RANGE[0], maxval=FOOT_FRICTION_RANGE[1])
        )
        mass = model.body_mass * jax.random.uniform(
            keys[1], model.body_mass.shape, minval=LINK_MASS_SCALE_RANGE[0], maxval=LINK_MASS_SCALE_RANGE[1]
        )
        mass = mass.at[idx.base_body_id].add(
            jax.random.uniform(
                keys[2], (), minval=BASE_MASS_ADD_KG_RANGE[0], maxval=BASE_MASS_ADD_KG_RANGE[1]
            )
        )
        ipos = model.body_ipos.at[idx.base_body_id].add(
            jax.random.uniform(keys[3], (3,), minval=-BASE_COM_SHIFT_M, maxval=BASE_COM_SHIFT_M)
        )
        frictionloss = model.dof_frictionloss.at[dof].multiply(
            jax.random.uniform(
                keys[4],
                (dof.shape[0],),
                minval=FRICTIONLOSS_SCALE_RANGE[0],
                maxval=FRICTIONLOSS_SCALE_RANGE[1],
            )
        )
        armature = model.dof_armature.at[dof].multiply(
            jax.random.uniform(
                keys[5], (dof.shape[0],), minval=ARMATURE_SCALE_RANGE[0], maxval=ARMATURE_SCALE_RANGE[1]
            )
        )
        wall_pos, wall_quat = _wall_pose(keys[6])
        geom_pos = model.geom_pos.at[env.wall_geom_id].set(wall_pos)
        geom_quat = model.geom_quat.at[env.wall_geom_id].set(wall_quat)
        return friction, mass, ipos, frictionloss, armature, geom_pos, geom_quat

    friction, mass, ipos, frictionloss, armature, geom_pos, geom_quat = jax.vmap(one)(rng)
    fields = {
        "geom_friction": friction,
        "body_mass": mass,
        "body_ipos": ipos,
        "dof_frictionloss": frictionloss,
        "dof_armature": armature,
        "geom_pos": geom_pos,
        "geom_quat": geom_quat,
    }
    batched = model.tree_replace(fields)
    in_axes = jax.tree_util.tree_map(lambda _: None, model).tree_replace(dict.fromkeys(fields, 0))
    return batched, in_axes
