"""The training run's wall-clock budget: how long each fit may take so that the roll-outs after it (its
validation, later rounds' DAgger data) still fit before the time limit, and whether a DAgger round still
fits at all. A roll-out costs its waves (one scene per worker, its episodes in lock-step: collect), not
its episodes, so 10 scenes of 10 episodes cost about what 10 of 2 do."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from navsim.train.config import TrainConfig

FIT_MARGIN = 0.1  # of the time left for fitting, kept back for checkpoint writes and estimate errors
#: a learner roll-out's seconds per wave over a demonstration's, used until the first learner roll-out of
#: the run has been timed: an untrained learner walks until the step limit (about 91 queries an episode
#: against the teacher's 17), so its waves take longer
LEARNER_WAVE_COST = 2.2


def fit_deadline(
    now: float, end: float, steps: Sequence[int], round_index: int, rollouts_left_s: float = 0.0
) -> float:
    """When this round's optimisation must stop. Of the time left now (its data is collected), the
    roll-outs still to come are set aside at their estimated cost, then a margin; the rest is shared by
    this round and the later ones in proportion to their steps. Measured from now, not from the start, so
    that a slow collection still leaves the fit its share, and the roll-outs are not cut off by the
    caller's timeout before the checkpoint is written."""
    if not math.isfinite(end):
        return math.inf
    left_s = max(0.0, end - now - rollouts_left_s) * (1.0 - FIT_MARGIN)
    return now + left_s * steps[round_index] / sum(steps[round_index:])


def waves(scenes: int, workers: int) -> int:
    """How many rounds of one scene per worker a roll-out of `scenes` scenes takes (collect)."""
    return math.ceil(scenes / max(1, workers))


def rollouts_left_s(cfg: TrainConfig, round_index: int, learner_s_per_wave: float) -> float:
    """Estimated seconds of the learner roll-outs after round `round_index`'s fit: its validation, and each
    later round's DAgger scenes and validation."""
    later = cfg.dagger_rounds - round_index
    val_waves = waves(cfg.val_scenes, cfg.workers)
    dagger_waves = waves(cfg.dagger_scenes, cfg.workers)
    return learner_s_per_wave * (val_waves * (1 + later) + dagger_waves * later)


@dataclass
class Budget:
    """When the run must end (time.time(); inf: no limit) and the cost of a wave of learner roll-outs,
    estimated from the demonstrations until a learner roll-out has been timed."""

    end: float
    learner_s_per_wave: float

    @classmethod
    def start(cls, cfg: TrainConfig, started: float, demo_s: float, demo_scenes: int) -> Budget:
        return cls(started + cfg.time_limit_s, LEARNER_WAVE_COST * demo_s / waves(demo_scenes, cfg.workers))

    def measured(self, seconds: float, scenes: int, workers: int) -> None:
        """A learner roll-out of `scenes` scenes took `seconds`."""
        self.learner_s_per_wave = seconds / waves(scenes, workers)

    def fit_deadline(self, cfg: TrainConfig, round_index: int, now: float | None = None) -> float:
        now = time.time() if now is None else now
        left = rollouts_left_s(cfg, round_index, self.learner_s_per_wave)
        return fit_deadline(now, self.end, cfg.steps[: cfg.dagger_rounds + 1], round_index, left)

    def affords_round_after(self, cfg: TrainConfig, round_index: int, now: float | None = None) -> bool:
        """Whether the next DAgger round's roll-outs and everything after them still fit."""
        now = time.time() if now is None else now
        dagger_s = self.learner_s_per_wave * waves(cfg.dagger_scenes, cfg.workers)
        return now + dagger_s + rollouts_left_s(cfg, round_index + 1, self.learner_s_per_wave) <= self.end
