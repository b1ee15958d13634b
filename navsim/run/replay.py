"""The fidelity stage's replay: dense's queries of one episode put again to every other variant of the run.

Rendering is deterministic, so dense's episode record keeps only the simulator state at each stored frame
(`EpisodeResult.frame_states`); the replay renders those frames again and rebuilds each query's
observation (the frames stored up to its step, the instruction, the time). Navigators that expose logits
(`score_answers`: the reference VLA, `hf:` models) score dense's answer tokens in forward passes on
inputs encoded once for every variant, and generate their own answer, in batches, only where their greedy
tokens leave dense's; others answer every query.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from navsim.engine import fidelity
from navsim.engine.trace import ActionRecord, EpisodeResult
from navsim.run.results import STATUS_OK
from navsim.run.sources import DatasetSpec, load_episodes, load_scene
from navsim.run.variants import load_navigator
from vla_bridge.actions import NavAction
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation

#: queries per generation, and per teacher-forced pass off a CPU: a generation's token-by-token steps are
#: bound by per-step overhead, which a batch shares; small enough for any GPU
BATCH_QUERIES = 8
#: queries per teacher-forced pass on a CPU: there the pass is compute-bound and a batch's activations
#: outgrow the caches (the reference VLA scored 21 queries in 2.5 s one by one, 3.3 s in batches of 8)
CPU_SCORE_BATCH_QUERIES = 1
REPLAY_PREFIX = "replay"


def replay_key(episode_id: str) -> str:
    return f"{REPLAY_PREFIX}/{episode_id}"


@dataclass(frozen=True)
class ReplayTask:
    """One episode's replay for a worker: dense's stored result and the variants to put its queries to."""

    key: str
    episode_index: int
    navigator: str
    dataset: DatasetSpec
    frame_size_px: int
    hfov_deg: float
    settle_s: float
    dense_result: dict  # dense's record's result (JSON), with its frame states
    variants: tuple[tuple[str, str | None], ...]  # (variant, cached weights path; None: dense)


def replay_observations(world, instruction: str, result: EpisodeResult) -> list[Observation]:
    """Dense's observations at each of its queries, from its frame states rendered on `world`."""
    if result.frame_states is None:
        raise ValueError(
            f"episode {result.episode_id}: dense's record keeps no frame states (a run with fidelity off)"
        )
    frames = []
    for step, qpos in result.frame_states:
        world.pose(np.asarray(qpos, dtype=np.float64))
        frames.append((step, world.render()))
    return [
        Observation(tuple(f for s, f in frames if s <= a.step), instruction, a.time_s) for a in result.actions
    ]


def _answer(action: NavAction) -> fidelity.Answer:
    return fidelity.Answer(action.kind.value, int(action.amount), bool(action.parsed))


def _recorded(action: ActionRecord) -> fidelity.Answer:
    return fidelity.Answer(action.kind, int(action.amount), bool(action.parsed))


def _batched(items: Sequence, size: int):
    return (items[i : i + size] for i in range(0, len(items), size))


def _acts(navigator: Navigator, observations: Sequence[Observation], batch: int) -> list[fidelity.Answer]:
    return [_answer(a) for chunk in _batched(observations, batch) for a in navigator.act_batch(chunk)]


def score_batch_queries(navigator) -> int:
    """Queries per teacher-forced pass for `navigator`'s device (a navigator without one runs on the CPU)."""
    on_cpu = str(getattr(navigator, "device", "cpu")).startswith("cpu")
    return CPU_SCORE_BATCH_QUERIES if on_cpu else BATCH_QUERIES


def _scores(navigator, chunks: Sequence[tuple]) -> list:
    return [lp for inputs, tokens in chunks for lp in navigator.score_answers(inputs, tokens)]


def replay_episode(
    dense: Navigator,
    variants: Mapping[str, Navigator],
    observations: Sequence[Observation],
    dense_actions: Sequence[ActionRecord],
    *,
    score_batch: int | None = None,
    generate_batch: int = BATCH_QUERIES,
) -> dict[str, list[dict]]:
    """variant -> one fidelity.query_fidelity record per dense query, in order. The variants are dense's
    model compressed, so dense's encoding of the observations (its processor's) is every variant's too.
    `score_batch`: queries per teacher-forced pass (None: as dense's device wants)."""
    reference = [_recorded(a) for a in dense_actions]
    scored = all(hasattr(n, "score_answers") for n in (dense, *variants.values()))
    if scored:
        tokens = [dense.answer_tokens(a.text) for a in dense_actions]
        size = score_batch or score_batch_queries(dense)
        pairs = zip(_batched(observations, size), _batched(tokens, size), strict=True)
        chunks = [(dense.encode_batch(o), t) for o, t in pairs]  # encoded once, for every variant
        dense_logprobs = _scores(dense, chunks)
    out = {}
    for name, navigator in variants.items():
        if not scored:
            answers = _acts(navigator, observations, generate_batch)
            out[name] = [fidelity.query_fidelity(a, r, None) for a, r in zip(answers, reference, strict=True)]
            continue
        logprobs = _scores(navigator, chunks)
        # greedy decoding follows dense's tokens exactly where each is the variant's argmax: dense's answer
        follows = [np.array_equal(lp.argmax(axis=1), t) for lp, t in zip(logprobs, tokens, strict=True)]
        leaving = [o for o, f in zip(observations, follows, strict=True) if not f]
        own = iter(_acts(navigator, leaving, generate_batch))
        out[name] = [
            fidelity.query_fidelity(
                r if f else next(own), r, fidelity.kl_divergence_nats(dense_logprobs[i], logprobs[i])
            )
            for i, (r, f) in enumerate(zip(reference, follows, strict=True))
        ]
    return out


_worker_navigators: dict = {}


def _navigator(spec: str, weights_path: str | None) -> Navigator:
    """A replay worker keeps every variant's navigator: each episode's replay needs all of them."""
    key = (spec, weights_path)
    if key not in _worker_navigators:
        _worker_navigators[key] = load_navigator(spec, weights_path)
    return _worker_navigators[key]


def replay_task(task: ReplayTask) -> dict:
    """The replay record of one episode for `fidelity.jsonl` (errors are the runner's to record)."""
    from navsim.engine.world import World

    t0 = time.perf_counter()
    # the models before the renderer's GL context: torch may import Triton, whose LLVM crashes a process
    # where Mesa's llvmpipe already runs
    dense = _navigator(task.navigator, None)
    variants = {name: _navigator(task.navigator, path) for name, path in task.variants}
    result = EpisodeResult.from_json(task.dense_result)
    episode = load_episodes(task.dataset)[task.episode_index]
    world = World(
        load_scene(task.dataset, episode.scene_id),
        episode,
        settle_s=task.settle_s,
        frame_size_px=task.frame_size_px,
        hfov_deg=task.hfov_deg,
    )
    try:
        observations = replay_observations(world, episode.instruction, result)
    finally:
        world.close()
    queries = replay_episode(dense, variants, observations, result.actions)
    return {
        "key": task.key,
        "variant": "",
        "episode_id": result.episode_id,
        "status": STATUS_OK,
        "queries": queries,
        "wall_time_s": time.perf_counter() - t0,
    }
