"""Train the joystick policy from scratch with Brax PPO on MJX; write policy, card, curve, fixture.

    python -m locomotion.train.ppo --out DIR [--num-timesteps N] [--time-budget-s S]

DIR receives, as training goes: policy.safetensors (overwritten after every epoch, so a killed
run still leaves its last policy), policy.json (the card), curve.json; at the end curve.png and
jax_fixture.safetensors (observations and the JAX policy's deterministic actions, for the test
that the numpy runtime matches). Runs unchanged on any JAX device; CPU only for smoke tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo_train
from safetensors.numpy import save_file

from locomotion import config as cfg
from locomotion.policy import MlpPolicy, card_path, save_policy
from locomotion.train import brax_compat
from locomotion.train.joystick import Joystick, JoystickConfig
from locomotion.train.randomize import randomize

POLICY_FILE = "policy.safetensors"
CURVE_JSON = "curve.json"
CURVE_PNG = "curve.png"
FIXTURE_FILE = "jax_fixture.safetensors"
POLICY_LAYERS = (256, 128, 128)  # small enough for a < 100 us numpy step
VALUE_LAYERS = (512, 256, 128)


@dataclasses.dataclass(frozen=True)
class PpoConfig:
    num_timesteps: int = 200_000_000
    num_envs: int = 8192
    num_evals: int = 21
    episode_length: int = 1000
    unroll_length: int = 20
    batch_size: int = 256
    num_minibatches: int = 32
    num_updates_per_batch: int = 4
    discounting: float = 0.97
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    clipping_epsilon: float = 0.2
    max_grad_norm: float = 1.0
    reward_scaling: float = 1.0
    seed: int = 0


class TimeBudgetSpent(Exception):
    """Raised between epochs once the wall-time budget is used; the last policy is already saved."""


def to_mlp_policy(params) -> MlpPolicy:
    """Brax PPO params (normaliser, policy, value) -> the runtime's MlpPolicy."""
    normalizer, policy_params, _ = params
    layers = policy_params["params"]
    names = sorted((k for k in layers if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    return MlpPolicy(
        obs_mean=np.asarray(normalizer.mean["state"], dtype=np.float32),
        obs_std=np.asarray(normalizer.std["state"], dtype=np.float32),
        weights=tuple(np.asarray(layers[n]["kernel"], dtype=np.float32) for n in names),
        biases=tuple(np.asarray(layers[n]["bias"], dtype=np.float32) for n in names),
    )


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return os.environ.get("LEGNAV_COMMIT", "unknown")


def record_fixture(
    env: Joystick, make_policy, params, path: Path, n_worlds: int = 4, n_steps: int = 40
) -> None:
    """Observations from a short deterministic rollout and the JAX policy's actions on them.

    `actions` use float32 matmuls at 'highest' precision (the function the numpy runtime computes);
    on GPUs JAX's default precision is TF32, whose actions differ by ~1e-4 and are kept beside them.
    """
    policy = jax.jit(make_policy(params, deterministic=True))
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(7), n_worlds))
    key = jax.random.PRNGKey(0)
    observations = []
    for _ in range(n_steps):
        action, _ = policy(state.obs, key)
        observations.append(np.asarray(state.obs["state"]))
        state = step(state, action)
    obs = np.concatenate(observations[:: n_steps // 8])
    batch = {"state": jp.asarray(obs), "privileged_state": jp.zeros((obs.shape[0], env._privileged_size))}
    default_actions, _ = policy(batch, key)
    with jax.default_matmul_precision("highest"):
        actions, _ = jax.jit(make_policy(params, deterministic=True))(batch, key)
    tensors = {"observations": obs, "actions": actions, "actions_default_precision": default_actions}
    save_file({k: np.asarray(v, dtype=np.float32) for k, v in tensors.items()}, str(path))


def plot_curve(curve: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([p["steps"] / 1e6 for p in curve], [p["episode_reward"] for p in curve], marker="o")
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("mean episode reward (training worlds)")
    ax.set_title("Go2-like joystick, Brax PPO on MJX")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(
    out: Path,
    ppo: PpoConfig,
    time_budget_s: float | None,
    env_config: JoystickConfig | None = None,
    training_metrics_steps: int | None = None,
) -> dict:
    brax_compat.install()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    env_config = env_config or JoystickConfig()
    env = Joystick(env_config)
    curve: list[dict] = []
    card = {
        "policy": POLICY_FILE,
        "commit": _git_commit(),
        "device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__,
        "ppo": dataclasses.asdict(ppo),
        "policy_layers": list(POLICY_LAYERS),
        "value_layers": list(VALUE_LAYERS),
        "env": dataclasses.asdict(env_config),
        "control_dt_s": cfg.CONTROL_DT_S,
        "physics_dt_s": cfg.PHYSICS_DT_S,
        "steps": 0,
        "wall_time_s": 0.0,
        "final_episode_reward": None,
        "stopped_by_time_budget": False,
    }

    def write_card() -> None:
        card["wall_time_s"] = round(time.monotonic() - t0, 1)
        card_path(out / POLICY_FILE).write_text(json.dumps(card, indent=2))
        (out / CURVE_JSON).write_text(json.dumps(curve))

    def progress(step: int, metrics: dict) -> None:
        """Called by Brax with training-episode means ('episode/...') and with epoch losses."""
        if "episode/sum_reward" not in metrics:
            print(f"[{time.monotonic() - t0:7.1f} s] epoch done at {step:,d} steps", flush=True)
            return
        point = {
            "steps": int(step),
            "episode_reward": float(metrics["episode/sum_reward"]),
            "episode_length": float(metrics.get("episode/length", np.nan)),
            "wall_time_s": round(time.monotonic() - t0, 1),
        }
        curve.append(point)
        card["final_episode_reward"] = point["episode_reward"]
        print(
            f"[{point['wall_time_s']:7.1f} s] steps {step:>11,d}  reward {point['episode_reward']:8.3f}"
            f"  length {point['episode_length']:6.1f}  sps {metrics.get('episode/sps', 0):,.0f}",
            flush=True,
        )
        write_card()

    def checkpoint(step: int, make_policy, params) -> None:
        del make_policy
        save_policy(out / POLICY_FILE, to_mlp_policy(params), {"steps": str(step)})
        card["steps"] = int(step)
        write_card()
        if time_budget_s is not None and time.monotonic() - t0 > time_budget_s:
            raise TimeBudgetSpent

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=POLICY_LAYERS,
        value_hidden_layer_sizes=VALUE_LAYERS,
        policy_obs_key="state",
        value_obs_key="privileged_state",
    )
    kwargs = dataclasses.asdict(ppo)
    seed = kwargs.pop("seed")
    try:
        make_policy, params, _ = ppo_train.train(
            environment=env,
            **kwargs,
            seed=seed,
            normalize_observations=True,
            network_factory=network_factory,
            randomization_fn=functools.partial(randomize, env),
            progress_fn=progress,
            policy_params_fn=checkpoint,
            log_training_metrics=True,
            training_metrics_steps=training_metrics_steps,
            run_evals=False,
        )
    except TimeBudgetSpent:
        card["stopped_by_time_budget"] = True
        print(f"time budget of {time_budget_s} s spent after {card['steps']:,d} steps", flush=True)
        make_policy, params = _rebuild(env, network_factory, out / POLICY_FILE)
    else:
        save_policy(out / POLICY_FILE, to_mlp_policy(params), {"steps": str(card["steps"])})
    write_card()
    record_fixture(env, make_policy, params, out / FIXTURE_FILE)
    write_card()
    plot_curve(curve, out / CURVE_PNG)
    return card


def _rebuild(env: Joystick, network_factory, policy_file: Path):
    """A JAX policy function and params equal to the saved numpy policy (for the fixture)."""
    from brax.training.acme import running_statistics

    from locomotion.policy import load_policy

    saved = load_policy(policy_file)
    networks = network_factory(
        {k: v for k, v in env.observation_size.items()},
        env.action_size,
        preprocess_observations_fn=running_statistics.normalize,
    )
    make_policy = ppo_networks.make_inference_fn(networks)
    layers = {
        f"hidden_{i}": {"kernel": jp.asarray(w), "bias": jp.asarray(b)}
        for i, (w, b) in enumerate(zip(saved.weights, saved.biases, strict=True))
    }
    init = networks.policy_network.init(jax.random.PRNGKey(0))
    policy_params = {"params": {**init["params"], **layers}}
    normalizer = running_statistics.init_state(
        {k: jax.ShapeDtypeStruct(v, jp.float32) for k, v in env.observation_size.items()}
    )
    normalizer = normalizer.replace(
        mean={**normalizer.mean, "state": jp.asarray(saved.obs_mean)},
        std={**normalizer.std, "state": jp.asarray(saved.obs_std)},
    )
    return make_policy, (normalizer, policy_params, None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--num-timesteps", type=int, default=PpoConfig.num_timesteps)
    parser.add_argument("--num-envs", type=int, default=PpoConfig.num_envs)
    parser.add_argument("--num-evals", type=int, default=PpoConfig.num_evals)
    parser.add_argument("--batch-size", type=int, default=PpoConfig.batch_size)
    parser.add_argument("--num-minibatches", type=int, default=PpoConfig.num_minibatches)
    parser.add_argument("--unroll-length", type=int, default=PpoConfig.unroll_length)
    parser.add_argument(
        "--time-budget-s", type=float, default=None, help="stop after the epoch that passes it"
    )
    parser.add_argument("--seed", type=int, default=PpoConfig.seed)
    parser.add_argument("--log-every-steps", type=int, default=5_000_000, help="learning-curve resolution")
    args = parser.parse_args(argv)
    ppo = PpoConfig(
        num_timesteps=args.num_timesteps,
        num_envs=args.num_envs,
        num_evals=args.num_evals,
        batch_size=args.batch_size,
        num_minibatches=args.num_minibatches,
        unroll_length=args.unroll_length,
        seed=args.seed,
    )
    card = train(args.out, ppo, args.time_budget_s, training_metrics_steps=args.log_every_steps)
    print(json.dumps({k: card[k] for k in ("steps", "wall_time_s", "final_episode_reward", "device")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
