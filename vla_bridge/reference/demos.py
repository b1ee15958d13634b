"""Roll-outs that make the training data: the teacher's demonstrations and DAgger's learner roll-outs,
both executed kinematically, every state labelled with the teacher's action (any privileged navigator:
the trainer's is reference.teacher's, the tests' also the oracle).

A roll-out is a generator so that many of them can run in lock-step while one batched model call
answers all their queries (DAgger on a GPU): it yields each query's frame count and receives the action
to execute, or None to execute the teacher's."""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass

import numpy as np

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
from vla_bridge.reference.kinematic import EPISODE_LIMIT_S, FreeSpace, Pose2D, execute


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


_PROBE_M = FORWARD_AMOUNTS_CM[0] / 100  # the shortest step, used to test a heading
_MIN_PROGRESS_M = 0.1  # a probe step must shorten the geodesic distance by this much to count


def _progress_m(grid: FreeSpace, geodesic: GeodesicOracle, xy: np.ndarray, yaw_rad: float) -> float:
    """Geodesic gain of the shortest forward step along yaw, or -inf when that step would bump."""
    end = xy + _PROBE_M * np.array([math.cos(yaw_rad), math.sin(yaw_rad)])
    if not grid.line_of_sight(xy, end):
        return -math.inf
    return geodesic.distance_m(xy) - geodesic.distance_m(end)


def _best_turn(grid: FreeSpace, geodesic: GeodesicOracle, pose: Pose2D) -> NavAction:
    """The turn after which a short step is clear and gains the most (ties: the smaller turn)."""
    options = [(deg, left) for deg in TURN_AMOUNTS_DEG for left in (True, False)]
    deg, left = max(
        options,
        key=lambda o: (
            _progress_m(grid, geodesic, pose.xy, pose.yaw_rad + math.radians(o[0] if o[1] else -o[0])),
            -o[0],
        ),
    )
    return turn(deg, left)


def safe_expert(action: NavAction, grid: FreeSpace, pose: Pose2D, geodesic: GeodesicOracle) -> NavAction:
    """The oracle's action made bump-free. The oracle checks only where a step ends, so near furniture it
    can step into it, and after a sidestep turn it turns straight back. A blocked forward step becomes
    the longest clear one, else the best clear turn; a turn into a blocked heading becomes a short step
    when the current heading is clear and still gains."""
    if not action.parsed or action.kind is ActionKind.STOP:
        return action
    xy, yaw = np.asarray(pose.xy, dtype=float), pose.yaw_rad
    if action.kind is ActionKind.FORWARD:
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        for cm in sorted((a for a in FORWARD_AMOUNTS_CM if a <= action.amount), reverse=True):
            if grid.line_of_sight(xy, xy + cm / 100 * heading):
                return forward(cm)
        return _best_turn(grid, geodesic, pose)
    sign = 1.0 if action.kind is ActionKind.TURN_LEFT else -1.0
    turned = yaw + sign * math.radians(action.amount)
    if (
        _progress_m(grid, geodesic, xy, turned) == -math.inf
        and _progress_m(grid, geodesic, xy, yaw) > _MIN_PROGRESS_M
    ):
        return forward(FORWARD_AMOUNTS_CM[0])
    return action


def rollout(
    episode: Episode,
    render: Callable[[Pose2D], np.ndarray],
    grid: FreeSpace,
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
        expert = safe_expert(planned, grid, pose, geodesic)
        counts.append(len(frames))
        labels.append(expert.to_text())
        chosen = yield frames
        action = expert if chosen is None else chosen
        learner_actions += chosen is not None
        invalid += chosen is not None and not chosen.parsed
        result = execute(grid, pose, action)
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
    grid: FreeSpace,
    geodesic: GeodesicOracle,
    oracle: Navigator,
) -> EpisodeRecord:
    """A pure demonstration: every query answered by the oracle."""
    steps = rollout(episode, render, grid, geodesic, oracle)
    try:
        next(steps)
        while True:
            steps.send(None)
    except StopIteration as done:
        return done.value


def learner_choice(text: str, rng: np.random.Generator, beta: float) -> NavAction | None:
    """DAgger's mixture: the oracle's action with probability beta, else the learner's parsed text."""
    return None if rng.random() < beta else parse_action(text)
