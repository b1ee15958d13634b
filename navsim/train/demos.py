"""Roll-outs that make the training data: the teacher's demonstrations and DAgger's learner roll-outs,
both executed kinematically, every state labelled with the teacher's action (any privileged navigator:
the trainer's is vla_bridge.teacher's, the tests' also the oracle).

A roll-out is a generator so that many of them can run in lock-step while one batched model call
answers all their queries (DAgger on a GPU): it yields each query's frame count and receives the action
to execute, or None to execute the teacher's."""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass

import numpy as np

from navsim.train.kinematic import EPISODE_LIMIT_S, Footprint, Pose2D, execute
from scenes.episode import Episode
from vla_bridge.actions import (
    FORWARD_AMOUNTS_CM,
    TURN_AMOUNTS_DEG,
    ActionKind,
    NavAction,
    forward,
    parse_action,
    turn,
)
from vla_bridge.history import FRAME_PERIOD_S
from vla_bridge.navigator import Navigator
from vla_bridge.observation import GeodesicOracle, Observation, PrivilegedState


@dataclass(frozen=True)
class EpisodeRecord:
    """One roll-out: every stored frame and, per query, how many frames existed and the oracle's answer."""

    episode_id: str
    scene_id: str
    instruction: str
    frames: np.ndarray  # (T, S, S, 3) uint8, the processor's size
    query_frame_counts: np.ndarray  # (Q,) frames stored when each query was asked (>= 1)
    labels: tuple[str, ...]  # (Q,) the oracle's sentence for each query
    success: bool  # stopped within the goal radius (geodesic)
    final_distance_m: float
    collisions: int
    learner_actions: int  # queries whose executed action came from the learner
    invalid_actions: int = 0  # learner texts that parsed to no action (executed as the fallback)


def _privileged(
    pose: Pose2D, floor_z_m: float, episode: Episode, geodesic: GeodesicOracle
) -> PrivilegedState:
    return PrivilegedState(
        position=np.array([pose.xy[0], pose.xy[1], floor_z_m]),
        yaw_rad=pose.yaw_rad,
        goal_position=np.asarray(episode.goal.position, dtype=float),
        goal_radius_m=episode.goal.radius_m,
        geodesic=geodesic,
    )


_PROBE_STEP = forward(FORWARD_AMOUNTS_CM[0])  # the shortest step, used to test a heading
_MIN_PROGRESS_M = 0.1  # a probe step must shorten the geodesic distance by this much to count


def _step_gain_m(footprint: Footprint, geodesic: GeodesicOracle, pose: Pose2D) -> float:
    """Geodesic gain of the shortest forward step from pose, or -inf when that step would bump."""
    step = execute(footprint, pose, _PROBE_STEP)
    if step.collided:
        return -math.inf
    return geodesic.distance_m(pose.xy) - geodesic.distance_m(step.poses[-1].xy)


def _turn_rank(
    footprint: Footprint, geodesic: GeodesicOracle, pose: Pose2D, action: NavAction
) -> tuple[float, bool, float]:
    """How good the turn `action` is: the gain of a short step after it (-inf when the turn or the step
    would bump), whether the turn itself can be made, and the smaller turn first."""
    turned = execute(footprint, pose, action)
    gain = -math.inf if turned.collided else _step_gain_m(footprint, geodesic, turned.poses[-1])
    return gain, not turned.collided, -action.amount


def _best_turn(footprint: Footprint, geodesic: GeodesicOracle, pose: Pose2D) -> NavAction:
    """The turn after which a short step is clear and gains the most; failing that, one that can at least
    be made (ties: the smaller turn)."""
    options = [turn(deg, left) for deg in TURN_AMOUNTS_DEG for left in (True, False)]
    return max(options, key=lambda a: _turn_rank(footprint, geodesic, pose, a))


def safe_expert(action: NavAction, footprint: Footprint, pose: Pose2D, geodesic: GeodesicOracle) -> NavAction:
    """The oracle's action made bump-free. The oracle checks only where the body's centre ends a step, so
    near furniture it can step into it, and after a sidestep turn it turns straight back. A blocked
    forward step becomes the longest clear one, else the best turn; a turn into a blocked heading becomes
    a short step when the current heading is clear and still gains, and a turn the head cannot make
    becomes the best turn."""
    if not action.parsed or action.kind is ActionKind.STOP:
        return action
    if action.kind is ActionKind.FORWARD:
        for cm in sorted((a for a in FORWARD_AMOUNTS_CM if a <= action.amount), reverse=True):
            if not execute(footprint, pose, forward(cm)).collided:
                return forward(cm)
        return _best_turn(footprint, geodesic, pose)
    gain, can_turn, _ = _turn_rank(footprint, geodesic, pose, action)
    if gain == -math.inf and _step_gain_m(footprint, geodesic, pose) > _MIN_PROGRESS_M:
        return _PROBE_STEP
    return action if can_turn else _best_turn(footprint, geodesic, pose)


def rollout(
    episode: Episode,
    render: Callable[[Pose2D], np.ndarray],
    footprint: Footprint,
    geodesic: GeodesicOracle,
    oracle: Navigator,
) -> Generator[list[np.ndarray], NavAction | None, EpisodeRecord]:
    """Yields the stored frames at each query (last = current) and executes what is sent back."""
    pose = Pose2D(np.asarray(episode.start_position[:2], dtype=float), float(episode.start_yaw_rad))
    floor_z = float(episode.start_position[2])
    frames = [render(pose)]
    counts: list[int] = []
    labels: list[str] = []
    elapsed_s, collisions, learner_actions, invalid, stopped = 0.0, 0, 0, 0, False
    oracle.reset(episode.instruction)
    while elapsed_s < EPISODE_LIMIT_S:
        planned = oracle.act(
            Observation((), episode.instruction, elapsed_s, _privileged(pose, floor_z, episode, geodesic))
        )
        expert = safe_expert(planned, footprint, pose, geodesic)
        counts.append(len(frames))
        labels.append(expert.to_text())
        chosen = yield frames
        action = expert if chosen is None else chosen
        learner_actions += chosen is not None
        invalid += chosen is not None and not chosen.parsed
        result = execute(footprint, pose, action)
        if result.stopped:
            stopped = True
            break
        collisions += result.collided
        frames.extend(render(p) for p in result.poses)
        pose = result.poses[-1] if result.poses else pose
        elapsed_s += result.elapsed_s if result.poses else FRAME_PERIOD_S  # a bump in place still takes time
    distance = float(geodesic.distance_m(pose.xy))
    return EpisodeRecord(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        instruction=episode.instruction,
        frames=np.stack(frames),
        query_frame_counts=np.asarray(counts, dtype=np.int32),
        labels=tuple(labels),
        success=stopped and distance <= episode.goal.radius_m,
        final_distance_m=distance,
        collisions=collisions,
        learner_actions=learner_actions,
        invalid_actions=invalid,
    )


def run_oracle(
    episode: Episode,
    render: Callable[[Pose2D], np.ndarray],
    footprint: Footprint,
    geodesic: GeodesicOracle,
    oracle: Navigator,
) -> EpisodeRecord:
    """A pure demonstration: every query answered by the oracle."""
    steps = rollout(episode, render, footprint, geodesic, oracle)
    try:
        next(steps)
        while True:
            steps.send(None)
    except StopIteration as done:
        return done.value


def learner_choice(text: str, rng: np.random.Generator, beta: float) -> NavAction | None:
    """DAgger's mixture: the oracle's action with probability beta, else the learner's parsed text."""
    return None if rng.random() < beta else parse_action(text)
