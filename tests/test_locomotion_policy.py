"""The numpy policy runtime: the file format, and agreement with the JAX policy it came from."""

from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from locomotion import config as cfg
from locomotion.policy import (
    DEFAULT_POLICY_PATH,
    MlpPolicy,
    PolicyFileError,
    load_card,
    load_policy,
    save_policy,
)

FIXTURE = Path(__file__).parent / "fixtures" / "locomotion_jax_fixture.safetensors"


def _random_policy(rng, sizes=(cfg.OBS_SIZE, 16, 8, 2 * cfg.N_JOINTS)) -> MlpPolicy:
    return MlpPolicy(
        obs_mean=rng.normal(size=sizes[0]).astype(np.float32),
        obs_std=rng.uniform(0.5, 2.0, size=sizes[0]).astype(np.float32),
        weights=tuple(
            rng.normal(size=(a, b)).astype(np.float32) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        ),
        biases=tuple(rng.normal(size=b).astype(np.float32) for b in sizes[1:]),
    )


def test_numpy_policy_matches_the_jax_policy_on_recorded_observations():
    """Observations were recorded by the training run on the GPU, with the JAX policy's actions."""
    fixture = load_file(str(FIXTURE))
    policy = load_policy(DEFAULT_POLICY_PATH)
    actions = policy(fixture["observations"])
    assert fixture["observations"].shape[1] == cfg.OBS_SIZE
    assert actions.shape == fixture["actions"].shape
    assert np.max(np.abs(actions - fixture["actions"])) < 1e-5
    # JAX's default GPU matmuls are TF32: close, not equal.
    assert np.max(np.abs(actions - fixture["actions_default_precision"])) < 2e-3


def test_policy_is_the_normalised_swish_mlp_with_tanh_on_the_first_outputs():
    rng = np.random.default_rng(0)
    policy = _random_policy(rng)
    obs = rng.normal(size=cfg.OBS_SIZE)
    h = (obs - policy.obs_mean) / policy.obs_std
    for w, b in zip(policy.weights[:-1], policy.biases[:-1], strict=True):
        z = h @ w + b
        h = z / (1 + np.exp(-z))
    expected = np.tanh((h @ policy.weights[-1] + policy.biases[-1])[: cfg.N_JOINTS])
    assert policy(obs) == pytest.approx(expected, abs=1e-5)
    batch = rng.normal(size=(5, cfg.OBS_SIZE))
    assert policy(batch)[2] == pytest.approx(policy(batch[2]), abs=1e-6)
    assert np.all(np.abs(policy(batch * 100)) <= 1.0)


def test_policy_file_round_trips(tmp_path):
    policy = _random_policy(np.random.default_rng(1))
    path = tmp_path / "p.safetensors"
    save_policy(path, policy, {"steps": "12"})
    loaded = load_policy(path)
    obs = np.ones(cfg.OBS_SIZE)
    assert loaded(obs) == pytest.approx(policy(obs))


def test_bad_policy_files_name_the_file_and_what_is_wrong(tmp_path):
    with pytest.raises(PolicyFileError, match="no such policy file"):
        load_policy(tmp_path / "missing.safetensors")
    path = tmp_path / "broken.safetensors"
    save_file({"obs_mean": np.zeros(cfg.OBS_SIZE, np.float32)}, str(path))
    with pytest.raises(PolicyFileError, match=r"broken\.safetensors: missing tensor 'obs_std'"):
        load_policy(path)
    small = tmp_path / "small.safetensors"
    save_policy(small, _random_policy(np.random.default_rng(2), sizes=(10, 4, 24)))
    with pytest.raises(PolicyFileError, match="takes 10 observations"):
        load_policy(small)


def test_committed_policy_has_a_card_with_its_training_run():
    card = load_card(DEFAULT_POLICY_PATH)
    assert card["steps"] > 0 and card["wall_time_s"] > 0
    assert card["control_dt_s"] == cfg.CONTROL_DT_S and card["physics_dt_s"] == cfg.PHYSICS_DT_S
    assert "evaluation" in card
