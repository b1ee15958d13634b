"""What one episode produced: events, actions, the sampled trajectory (stored in `episodes.jsonl`) and
the in-memory trace at control rate with the camera frames (consumed by the recorder, never stored)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

END_STOP = "stop"
END_FALL = "fall"
END_MAX_STEPS = "max_steps"
END_STUCK = "stuck"


@dataclass(frozen=True)
class CollisionEvent:
    """The onset of contact between a robot geom and a non-walkable scene geom."""

    time_s: float
    step: int
    robot_body: str
    scene_geom: str
    scene_object: str
    category: str
    force_n: float  # normal force magnitude at onset, from mj_contactForce
    position: tuple[float, float, float]


@dataclass(frozen=True)
class FallEvent:
    time_s: float
    step: int
    reason: str  # "height" or "tilt"
    base_height_m: float
    tilt_rad: float


@dataclass(frozen=True)
class ActionRecord:
    """One navigator query and what it became."""

    step: int  # control step at which the navigator was asked
    time_s: float
    text: str  # the model's raw text, or NaVILA's sentence for navigators that return actions directly
    kind: str
    amount: int
    parsed: bool
    command: tuple[float, float, float, float]  # vx m/s, vy m/s, wz rad/s, duration s
    latency_s: float  # the call's measured wall time
    distance_to_goal_m: float
    #: the simulated time that passed before the action started (a run with a latency; None: off)
    latency_applied_s: float | None = None
    #: (vx m/s, vy m/s, wz rad/s) the robot executed while the navigator thought (a run with a latency)
    thinking_command: tuple[float, float, float] | None = None
    #: the instruction's tokens the navigator cut from this query's prompt to fit its context
    instruction_tokens_dropped: int = 0


#: the records' fields a run without a latency leaves out of its JSON
_LATENCY_FIELDS = ("latency_applied_s", "thinking_command")


def _action(body: dict) -> ActionRecord:
    thinking = body.get("thinking_command")
    thinking = None if thinking is None else tuple(thinking)
    return ActionRecord(**{**body, "command": tuple(body["command"]), "thinking_command": thinking})


@dataclass
class EpisodeTrace:
    """Control-rate state and stored frames of one episode, for the recorder."""

    steps: list[int] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)  # (3,) base position
    quats_wxyz: list[np.ndarray] = field(default_factory=list)  # (4,) base orientation, MuJoCo order
    frames: list[tuple[int, float, np.ndarray]] = field(default_factory=list)  # (step, time_s, H x W x 3)


@dataclass
class EpisodeResult:
    """The metrics, the trajectory, the events, timings and memory of one finished episode."""

    episode_id: str
    scene_id: str
    metrics: dict
    end_reason: str
    trajectory: list[tuple[float, float, float, float, float]]  # (time_s, x, y, z, yaw_rad), sampled
    actions: list[ActionRecord]
    collisions: list[CollisionEvent]
    fall: FallEvent | None
    timings: dict[str, float]  # physics_s, controller_s, render_s, navigator_s, recording_s, world_s
    trace: EpisodeTrace | None = field(default=None, repr=False)
    #: (control step, MuJoCo qpos) at each stored frame, when kept: rendering is deterministic, so these
    #: give back the frames the navigator saw (navsim.run.replay), at a fraction of the frames' bytes
    frame_states: list[tuple[int, list[float]]] | None = None

    def to_json(self) -> dict:
        """The JSON body stored in `episodes.jsonl` (the trace is not stored, nor deep-copied on the way)."""
        body = asdict(replace(self, trace=None))
        body.pop("trace")
        if body["frame_states"] is None:
            body.pop("frame_states")
        for action in body["actions"]:
            for key in _LATENCY_FIELDS:
                if action[key] is None:  # a run without a latency stores what it always did
                    del action[key]
        return body

    @classmethod
    def from_json(cls, body: dict) -> EpisodeResult:
        return cls(
            episode_id=body["episode_id"],
            scene_id=body["scene_id"],
            metrics=body["metrics"],
            end_reason=body["end_reason"],
            trajectory=[tuple(p) for p in body["trajectory"]],
            actions=[_action(a) for a in body["actions"]],
            collisions=[
                CollisionEvent(**{**c, "position": tuple(c["position"])}) for c in body["collisions"]
            ],
            fall=FallEvent(**body["fall"]) if body.get("fall") else None,
            timings=body["timings"],
            frame_states=[(int(step), list(qpos)) for step, qpos in body["frame_states"]]
            if body.get("frame_states") is not None
            else None,
        )
