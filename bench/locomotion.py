"""How the committed walking policy does on CPU MuJoCo: speed tracking (forward, turn, stand), falls
under random commands, in reversals and against a wall, the policy's step time and the realtime factor.

    python -m bench.locomotion [--quick] [--policy PATH] [--update-card]

Prints each figure and ends with one JSON line. Speeds are measured over 0.1 s windows (five
control steps, about half a trot cycle) of base displacement along the start heading, so the
figure is the walking speed rather than the within-stride sway of the trunk.
"""

from __future__ import annotations

import os

# One core: the realtime factor is a per-core figure; keep BLAS from spreading the MLP.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from bench.entry import description  # noqa: E402
from locomotion import config as cfg  # noqa: E402
from locomotion import robot  # noqa: E402
from locomotion.command import COMMAND_RATE_LIMITS, VelocityCommand  # noqa: E402
from locomotion.controller import VelocityController, step  # noqa: E402
from locomotion.policy import DEFAULT_POLICY_PATH, card_path  # noqa: E402

NAVILA_VX_MPS = 0.5
NAVILA_WZ_RADPS = math.pi / 6
SETTLE_S = 0.5  # standing still before a timed command, as between two navigator actions
SPEED_WINDOW_STEPS = 5
SPEED_SKIP_S = 0.5
FORWARD_S, TURN_S, STAND_S = 1.5, 1.0, 5.0
RANDOM_EPISODE_S = 20.0
RANDOM_PERTURBATION = 0.10
RANDOM_COMMAND_INTERVAL_S = (0.5, 4.0)
WALL_S = 3.0
# Without the controller's command rate limit, the random episodes' falls (7 in 1,200 over seeds 0-5) all
# came when a fast turning command with some sideways speed gave way to a slow one whose sideways speed had
# the other sign: this case, alone.
TRANSITION_FAST = ((0.8, 1.0), (0.15, 0.3), (0.7, 1.0))  # |vx|, |vy|, |wz| ranges of the first command
TRANSITION_SLOW_VX = (0.0, 0.4)
TRANSITION_S = (2.5, 3.0)  # how long each of the two commands is held
WALL_DISTANCE_M = 0.6  # from the base centre to the wall face along the walking direction
WALL_MAX_ANGLE_DEG = 60.0
WALL_HALF_SIZE_M = (0.1, 3.0, 0.5)

BARS = {
    "forward_distance_m": (0.65, 0.85),
    "forward_speed_rms_error_mps": (0.0, 0.05),
    "lateral_drift_m_per_m": (0.0, 0.05),
    "turn_angle_deg": (25.0, 35.0),
    "turn_position_drift_m": (0.0, 0.10),
    "stand_drift_m": (0.0, 0.03),
    "policy_step_us": (0.0, 100.0),
    "realtime_factor": (50.0, math.inf),
}


@dataclass
class World:
    model: mujoco.MjModel
    data: mujoco.MjData
    controller: VelocityController

    @classmethod
    def build(
        cls, spec: mujoco.MjSpec, policy_path: Path, position=(0.0, 0.0, 0.0), yaw_rad: float = 0.0
    ) -> World:
        robot.attach_robot(spec, position, yaw_rad)
        model = spec.compile()
        data = mujoco.MjData(model)
        robot.reset_standing(model, data)
        return cls(model, data, VelocityController(model, data, policy_path))

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        robot.reset_standing(self.model, self.data)
        self.controller.reset(self.data)

    def run(self, command: VelocityCommand, duration_s: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Positions (n+1, 3) and yaws (n+1,) at each control step boundary; whether it fell."""
        n = round(duration_s / cfg.CONTROL_DT_S)
        index = self.controller.index
        positions, yaws = [index.base_position(self.data)], [index.base_yaw_rad(self.data)]
        fell = False
        for _ in range(n):
            step(self.model, self.data, self.controller, command)
            positions.append(index.base_position(self.data))
            yaws.append(index.base_yaw_rad(self.data))
            fell = fell or index.has_fallen(self.data)
        return np.array(positions), np.unwrap(np.array(yaws)), fell


def forward_figures(world: World) -> dict[str, float]:
    world.reset()
    world.run(VelocityCommand(), SETTLE_S)
    positions, yaws, _ = world.run(VelocityCommand(vx_mps=NAVILA_VX_MPS), FORWARD_S)
    heading = np.array([math.cos(yaws[0]), math.sin(yaws[0])])
    left = np.array([-heading[1], heading[0]])
    delta = positions[:, :2] - positions[0, :2]
    along, across = delta @ heading, delta @ left
    w = SPEED_WINDOW_STEPS
    speed = (along[w:] - along[:-w]) / (w * cfg.CONTROL_DT_S)
    start = round(SPEED_SKIP_S / cfg.CONTROL_DT_S)
    speed_after = speed[start:]
    distance = float(along[-1])
    return {
        "forward_distance_m": distance,
        "forward_speed_rms_error_mps": float(np.sqrt(np.mean((speed_after - NAVILA_VX_MPS) ** 2))),
        "lateral_drift_m_per_m": float(abs(across[-1]) / max(distance, 1e-6)),
    }


def turn_figures(world: World) -> dict[str, float]:
    out = {}
    for sign, name in ((1.0, "turn_angle_deg"), (-1.0, "turn_right_angle_deg")):
        world.reset()
        world.run(VelocityCommand(), SETTLE_S)
        positions, yaws, _ = world.run(VelocityCommand(wz_radps=sign * NAVILA_WZ_RADPS), TURN_S)
        out[name] = float(sign * math.degrees(yaws[-1] - yaws[0]))
        drift = float(np.max(np.linalg.norm(positions[:, :2] - positions[0, :2], axis=1)))
        out["turn_position_drift_m"] = max(out.get("turn_position_drift_m", 0.0), drift)
    return out


def stand_figures(world: World) -> dict[str, float]:
    world.reset()
    positions, _, fell = world.run(VelocityCommand(), STAND_S)
    return {
        "stand_drift_m": float(np.max(np.linalg.norm(positions[:, :2] - positions[0, :2], axis=1))),
        "stand_fell": bool(fell),
    }


def random_episode_figures(
    world: World, n_episodes: int, duration_s: float = RANDOM_EPISODE_S, seed: int = 0
) -> dict:
    """Random training-range commands, robot masses and all frictions scaled by 1 +- 10 %."""
    rng = np.random.default_rng(seed)
    model = world.model
    bodies = robot.robot_body_ids(model)
    mass0, inertia0, friction0 = model.body_mass.copy(), model.body_inertia.copy(), model.geom_friction.copy()
    falls = 0
    for _ in range(n_episodes):
        scale = rng.uniform(1 - RANDOM_PERTURBATION, 1 + RANDOM_PERTURBATION, size=len(bodies))
        model.body_mass[bodies] = mass0[bodies] * scale
        model.body_inertia[bodies] = inertia0[bodies] * scale[:, None]
        model.geom_friction[:] = friction0 * rng.uniform(1 - RANDOM_PERTURBATION, 1 + RANDOM_PERTURBATION)
        world.reset()
        elapsed, fell = 0.0, False
        while elapsed < duration_s - 1e-9 and not fell:
            vx, vy, wz = rng.uniform(cfg.COMMAND_MIN, cfg.COMMAND_MAX)
            hold = min(rng.uniform(*RANDOM_COMMAND_INTERVAL_S), duration_s - elapsed)
            _, _, fell = world.run(VelocityCommand(vx, vy, wz), hold)
            elapsed += hold
        falls += int(fell)
    model.body_mass[:], model.body_inertia[:], model.geom_friction[:] = mass0, inertia0, friction0
    return {"random_episodes": n_episodes, "random_falls": falls}


def transition_figures(world: World, n_trials: int, seed: int = 2) -> dict:
    """Fast forward with a turn and some sideways speed, then slow with the sideways speed reversed."""
    rng = np.random.default_rng(seed)
    falls = 0
    for _ in range(n_trials):
        vx, vy, wz = (rng.uniform(*r) for r in TRANSITION_FAST)
        side, turn = rng.choice([-1, 1]), rng.choice([-1, 1])
        world.reset()
        _, _, fast_fell = world.run(VelocityCommand(vx, side * vy, turn * wz), TRANSITION_S[0])
        slow = VelocityCommand(
            rng.uniform(*TRANSITION_SLOW_VX), -side * rng.uniform(*TRANSITION_FAST[1]), rng.uniform(-1, 1)
        )
        _, _, slow_fell = world.run(slow, TRANSITION_S[1])
        falls += int(fast_fell or slow_fell)
    return {"transition_trials": n_trials, "transition_falls": falls}


def wall_world(policy_path: Path) -> World:
    spec = robot.floor_spec()
    spec.worldbody.add_geom(
        name="wall",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(WALL_HALF_SIZE_M),
        pos=[5.0, 0, WALL_HALF_SIZE_M[2]],
        rgba=[0.8, 0.7, 0.6, 1],
    )
    return World.build(spec, policy_path)


def wall_figures(world: World, n_trials: int, seed: int = 1) -> dict:
    """Walk at 0.5 m/s for 3 s towards a wall met at a random angle between -60 and 60 degrees."""
    rng = np.random.default_rng(seed)
    wall = world.model.geom("wall").id
    falls = 0
    for _ in range(n_trials):
        angle = math.radians(rng.uniform(-WALL_MAX_ANGLE_DEG, WALL_MAX_ANGLE_DEG))
        normal = np.array([math.cos(angle), math.sin(angle)])  # from the robot into the wall
        # The wall's face passes through the point WALL_DISTANCE_M ahead on the walking line.
        centre = np.array([WALL_DISTANCE_M, 0.0]) + normal * WALL_HALF_SIZE_M[0]
        world.model.geom_pos[wall, :2] = centre
        world.model.geom_quat[wall] = robot.yaw_quat(angle)
        world.reset()
        world.run(VelocityCommand(), SETTLE_S)
        _, _, fell = world.run(VelocityCommand(vx_mps=NAVILA_VX_MPS), WALL_S)
        falls += int(fell)
    return {"wall_trials": n_trials, "wall_falls": falls}


def policy_step_us(world: World, n_calls: int) -> float:
    world.reset()
    command = VelocityCommand(vx_mps=NAVILA_VX_MPS)
    world.controller.act(world.data, command)
    t0 = time.perf_counter()
    for _ in range(n_calls):
        world.controller.act(world.data, command)
    return (time.perf_counter() - t0) / n_calls * 1e6


def apartment_world(policy_path: Path) -> tuple[World, str]:
    import scenes

    dataset = scenes.load_dataset("builtin", "val_unseen")
    episode = dataset.episodes[0]
    scene = dataset.scene(episode.scene_id)
    world = World.build(scene.make_spec(), policy_path, episode.start_position, episode.start_yaw_rad)
    return world, episode.scene_id


def realtime_factor(world: World, sim_s: float) -> float:
    """Simulated seconds per wall-clock second, physics + policy, NaVILA-like command cycle."""
    cycle = (
        VelocityCommand(vx_mps=NAVILA_VX_MPS, duration_s=1.5),
        VelocityCommand(wz_radps=NAVILA_WZ_RADPS, duration_s=1.0),
        VelocityCommand(vx_mps=NAVILA_VX_MPS, duration_s=1.0),
        VelocityCommand(wz_radps=-NAVILA_WZ_RADPS, duration_s=0.5),
    )
    world.reset()
    n_steps = round(sim_s / cfg.CONTROL_DT_S)
    schedule = [c for c in cycle for _ in range(round(c.duration_s / cfg.CONTROL_DT_S))]
    t0 = time.perf_counter()
    for k in range(n_steps):
        step(world.model, world.data, world.controller, schedule[k % len(schedule)])
    return sim_s / (time.perf_counter() - t0)


def bars_met(figures: dict) -> dict[str, bool]:
    met = {k: bool(lo <= figures[k] <= hi) for k, (lo, hi) in BARS.items() if k in figures}
    if "turn_right_angle_deg" in figures:
        met["turn_right_angle_deg"] = bool(
            BARS["turn_angle_deg"][0] <= figures["turn_right_angle_deg"] <= BARS["turn_angle_deg"][1]
        )
    met["stand_no_fall"] = not figures.get("stand_fell", False)
    met["random_no_fall"] = figures.get("random_falls", 0) == 0
    met["wall_95_percent"] = figures.get("wall_falls", 0) <= 0.05 * figures.get("wall_trials", 0)
    return met


def measure(policy_path: Path, quick: bool, random_seed: int = 0) -> dict:
    flat = World.build(robot.floor_spec(), policy_path)
    figures: dict = {}
    for name, fn in (("forward", forward_figures), ("turn", turn_figures), ("stand", stand_figures)):
        figures.update(fn(flat))
        print(
            f"{name:8s}",
            {k: round(v, 4) if isinstance(v, float) else v for k, v in figures.items()},
            flush=True,
        )
    figures.update(random_episode_figures(flat, 10 if quick else 200, seed=random_seed))
    print(f"random   {figures['random_falls']} falls in {figures['random_episodes']} episodes", flush=True)
    figures.update(transition_figures(flat, 10 if quick else 100))
    print(
        f"reversal {figures['transition_falls']} falls in {figures['transition_trials']} trials", flush=True
    )
    figures.update(wall_figures(wall_world(policy_path), 10 if quick else 100))
    print(f"wall     {figures['wall_falls']} falls in {figures['wall_trials']} trials", flush=True)
    figures["policy_step_us"] = policy_step_us(flat, 500 if quick else 5000)
    apartment, scene_id = apartment_world(policy_path)
    figures["realtime_factor"] = realtime_factor(apartment, 5.0 if quick else 30.0)
    figures["realtime_scene"] = scene_id
    print(
        f"speed    policy step {figures['policy_step_us']:.1f} us, "
        f"realtime x{figures['realtime_factor']:.1f} in {scene_id}"
    )
    figures["bars_met"] = bars_met(figures)
    figures["quick"] = quick
    # measured through the controller's rate limit (null: not limited)
    figures["command_rate_limits"] = [float(x) if math.isfinite(x) else None for x in COMMAND_RATE_LIMITS]
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--quick", action="store_true", help="10 random episodes, 10 reversals and 10 wall trials"
    )
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY_PATH)
    parser.add_argument("--update-card", action="store_true", help="write the figures into the policy's card")
    parser.add_argument(
        "--random-seed", type=int, default=0, help="of the random-command episodes (the card's figures: 0)"
    )
    args = parser.parse_args(argv)
    figures = measure(args.policy, args.quick, args.random_seed)
    if args.update_card:
        card = card_path(args.policy)
        data = json.loads(card.read_text())
        data["evaluation"] = figures
        card.write_text(json.dumps(data, indent=2) + "\n")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.locomotion")
