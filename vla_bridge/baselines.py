"""Navigators that need no model: what a collapsed model does (forward only) and chance (random)."""

from __future__ import annotations

import zlib

import numpy as np

from vla_bridge.actions import FORWARD_AMOUNTS_CM, STOP, TURN_AMOUNTS_DEG, NavAction, forward, turn
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation

#: every action NaVILA can write, in a fixed order (the random navigator draws from it)
ALL_ACTIONS: tuple[NavAction, ...] = (
    *(forward(cm) for cm in FORWARD_AMOUNTS_CM),
    *(turn(deg, left=True) for deg in TURN_AMOUNTS_DEG),
    *(turn(deg, left=False) for deg in TURN_AMOUNTS_DEG),
    STOP,
)


class ForwardOnlyNavigator(Navigator):
    """Always the same forward step, never stops: the behaviour of a model pruned into collapse."""

    def __init__(self, amount_cm: int = FORWARD_AMOUNTS_CM[0]):
        self.action = forward(amount_cm)

    def act(self, observation: Observation) -> NavAction:
        return self.action


class RandomNavigator(Navigator):
    """Uniform over NaVILA's actions. Reseeded at each reset from (seed, instruction), so an episode's
    actions do not depend on which episodes ran before it in the process (resumed runs match)."""

    def __init__(self, seed: int = 0):
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, instruction: str) -> None:
        self._rng = np.random.default_rng([self.seed, zlib.crc32(instruction.encode("utf-8"))])

    def act(self, observation: Observation) -> NavAction:
        return ALL_ACTIONS[int(self._rng.integers(len(ALL_ACTIONS)))]
