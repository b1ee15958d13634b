"""The fidelity stage's replay: dense's frames come back bit for bit from its frame states, a variant that
is dense itself agrees on every query with zero KL, and a zeroed model agrees only by chance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navsim.engine import fidelity
from navsim.engine.episode import LoopConfig, run_episode
from navsim.engine.world import World
from navsim.run.replay import replay_episode, replay_observations
from tests.navsim_fixtures import episode, room_scene
from vla_bridge.specs import make_navigator

pytestmark = pytest.mark.slow
#: a few queries of the reference VLA, enough for several frames of history
_LOOP = LoopConfig(max_steps=200)


@pytest.fixture(scope="module")
def dense_episode():
    """The reference VLA's short episode in the test room, with its trace (frames) and frame states."""
    scene = room_scene()
    ep = episode((-1.5, 0.0), 0.0, (2.0, 1.0))
    dense = make_navigator("reference")
    world = World(scene, ep, settle_s=_LOOP.settle_s)
    try:
        geodesic = scene.grid.geodesic_field(np.array([2.0, 1.0]))
        result = run_episode(world, dense, ep, geodesic, _LOOP, keep_trace=True, keep_states=True)
    finally:
        world.close()
    replay_world = World(scene, ep, settle_s=_LOOP.settle_s)
    try:
        observations = replay_observations(replay_world, ep.instruction, result)
    finally:
        replay_world.close()
    return dense, result, observations


def test_replayed_observations_are_the_frames_dense_saw(dense_episode):
    _, result, observations = dense_episode
    seen = [frame for _, _, frame in result.trace.frames]
    assert len(observations) == len(result.actions) >= 3
    for observation, action in zip(observations, result.actions, strict=True):
        shown = [s for s, _, _ in result.trace.frames if s <= action.step]
        assert len(observation.frames) == len(shown)
        for replayed, original in zip(observation.frames, seen, strict=False):
            np.testing.assert_array_equal(replayed, original)


def test_dense_replayed_to_itself_agrees_on_every_query_with_zero_kl(dense_episode):
    dense, result, observations = dense_episode
    records = replay_episode(dense, {"dense": dense}, observations, result.actions, score_batch=3)["dense"]
    assert len(records) == len(result.actions)
    assert all(r[fidelity.QUERY_AGREE] and r[fidelity.QUERY_KIND_AGREE] for r in records)
    assert all(r[fidelity.QUERY_KL] == 0.0 for r in records)


def test_a_zeroed_model_agrees_at_chance_level(dense_episode):
    dense, result, observations = dense_episode
    zeroed = make_navigator("reference")
    with torch.no_grad():
        for p in zeroed.model.parameters():
            p.zero_()
    # its answer cannot depend on what it sees: chance is how often dense's action is that one answer
    constant = zeroed.act(observations[0])
    assert {zeroed.act(o) for o in observations[1:]} <= {constant}
    answer = fidelity.Answer(constant.kind.value, int(constant.amount), constant.parsed)
    dense_answers = [fidelity.Answer(a.kind, a.amount, a.parsed) for a in result.actions]
    chance = np.mean([fidelity.query_fidelity(answer, d, None)[fidelity.QUERY_AGREE] for d in dense_answers])
    records = replay_episode(dense, {"zeroed": zeroed}, observations, result.actions)["zeroed"]
    assert np.mean([r[fidelity.QUERY_AGREE] for r in records]) == pytest.approx(chance)
    assert all(r[fidelity.QUERY_KL] > 0.1 for r in records)


@pytest.fixture(scope="module")
def perturbed():
    """The reference VLA with seeded noise on every weight: it leaves dense's answer on some queries."""
    navigator = make_navigator("reference")
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in navigator.model.parameters():
            p.add_(0.3 * p.std().nan_to_num() * torch.randn(p.shape, generator=generator))
    return navigator


def test_a_variant_is_scored_on_dense_s_encoding_with_the_figures_of_its_own(dense_episode, perturbed):
    dense, result, observations = dense_episode
    own_encoding = perturbed.encode_batch
    tokens = [dense.answer_tokens(a.text) for a in result.actions]
    # each query scored alone on the variant's own encoding: the KL the replay must give
    expected = [
        fidelity.kl_divergence_nats(
            dense.score_answers(dense.encode_batch([o]), [t])[0],
            perturbed.score_answers(own_encoding([o]), [t])[0],
        )
        for o, t in zip(observations, tokens, strict=True)
    ]

    def refused(_observations):
        raise AssertionError("the variant encoded the queries again")

    perturbed.encode_batch = refused
    try:
        records = replay_episode(dense, {"v": perturbed}, observations, result.actions)["v"]
    finally:
        del perturbed.encode_batch
    assert [r[fidelity.QUERY_KL] for r in records] == expected
    assert any(r[fidelity.QUERY_KL] > 0 for r in records)


def test_a_query_s_figures_do_not_depend_on_the_queries_replayed_beside_it(dense_episode, perturbed):
    dense, result, observations = dense_episode
    whole = replay_episode(dense, {"v": perturbed}, observations, result.actions)["v"]
    tail = replay_episode(dense, {"v": perturbed}, observations[2:], result.actions[2:])["v"]
    assert tail == whole[2:]
