"""Compatibility shim: Brax 0.14.2 calls `jax.device_put_replicated`, which JAX 0.10 removed.

Upstream: google/brax#671. Remove this module once Brax no longer calls the function.
"""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def _device_put_replicated(tree, devices):
    """Stack each leaf once per device along a new leading axis, one slice on each device."""
    sharding = NamedSharding(Mesh(np.array(devices), ("replica",)), PartitionSpec("replica"))
    return jax.tree.map(
        lambda leaf: jax.device_put(jp.stack([jp.asarray(leaf)] * len(devices)), sharding), tree
    )


def install() -> None:
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = _device_put_replicated
