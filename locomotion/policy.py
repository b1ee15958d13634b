"""The trained policy as a file (safetensors) and its numpy forward pass.

The file holds the observation normaliser (mean, std) and the dense layers of the policy MLP,
swish between layers; the deterministic action is tanh of the first `action_size` outputs, as
Brax PPO's tanh-normal policy in evaluation mode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

from locomotion import config as cfg
from scenes.errors import InputError

DEFAULT_POLICY_PATH = Path(__file__).parent / "policies" / "go2_joystick.safetensors"
ACTIVATION = "swish"


class PolicyFileError(InputError):
    """A policy file that cannot be used with this robot."""


@dataclass(frozen=True)
class MlpPolicy:
    obs_mean: np.ndarray  # (OBS_SIZE,)
    obs_std: np.ndarray  # (OBS_SIZE,)
    weights: tuple[np.ndarray, ...]  # (in, out) per layer
    biases: tuple[np.ndarray, ...]
    action_size: int = cfg.N_JOINTS

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise PolicyFileError("policy needs as many weight matrices as bias vectors, at least one")
        if self.obs_mean.shape != (self.weights[0].shape[0],):
            raise PolicyFileError(
                f"obs_mean has shape {self.obs_mean.shape}, first layer takes {self.weights[0].shape[0]}"
            )

    @property
    def obs_size(self) -> int:
        return int(self.obs_mean.shape[0])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action in [-1, 1] for one observation (obs_size,) or a batch (B, obs_size)."""
        h = (np.asarray(obs, dtype=np.float32) - self.obs_mean) / self.obs_std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                h = h * (0.5 + 0.5 * np.tanh(0.5 * h))  # swish, h * sigmoid(h), overflow-free
        return np.tanh(h[..., : self.action_size])


def save_policy(path: str | Path, policy: MlpPolicy, metadata: dict[str, str] | None = None) -> None:
    tensors = {"obs_mean": policy.obs_mean, "obs_std": policy.obs_std}
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases, strict=True)):
        tensors[f"layers.{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
        tensors[f"layers.{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
    meta = {"activation": ACTIVATION, "action_size": str(policy.action_size), **(metadata or {})}
    save_file({k: np.asarray(v, dtype=np.float32) for k, v in tensors.items()}, str(path), metadata=meta)


def load_policy(path: str | Path = DEFAULT_POLICY_PATH) -> MlpPolicy:
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file")
    tensors = load_file(str(path))
    n_layers = sum(1 for k in tensors if k.startswith("layers.") and k.endswith(".weight"))
    try:
        policy = MlpPolicy(
            obs_mean=tensors["obs_mean"].astype(np.float32),
            obs_std=tensors["obs_std"].astype(np.float32),
            weights=tuple(tensors[f"layers.{i}.weight"].astype(np.float32) for i in range(n_layers)),
            biases=tuple(tensors[f"layers.{i}.bias"].astype(np.float32) for i in range(n_layers)),
        )
    except KeyError as exc:
        raise PolicyFileError(f"{path}: missing tensor {exc.args[0]!r}") from exc
    except PolicyFileError as exc:
        raise PolicyFileError(f"{path}: {exc}") from exc
    if policy.obs_size != cfg.OBS_SIZE:
        raise PolicyFileError(
            f"{path}: policy takes {policy.obs_size} observations, the robot gives {cfg.OBS_SIZE}"
        )
    return policy


def card_path(policy_path: str | Path) -> Path:
    """The JSON card that describes a policy file sits beside it."""
    return Path(policy_path).with_suffix(".json")


def load_card(policy_path: str | Path = DEFAULT_POLICY_PATH) -> dict:
    return json.loads(card_path(policy_path).read_text())
