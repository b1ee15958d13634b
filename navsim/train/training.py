"""Train the reference VLA: demonstrations by the teacher (vla_bridge.teacher), then DAgger rounds, on
train-split scenes; kinematic success on validation scenes after every round; the checkpoint and its
model card in --out.

    python -m navsim.train --out DIR            # the shipped run (any CUDA machine)
    python -m navsim.train --out DIR --toy      # minutes on a CPU, for tests
    python -m navsim.train --out DIR --init CKPT --seed 1 ...   # go on from a checkpoint
    python -m navsim.train --out DIR --pool POOL ...   # fit earlier runs' data too

`--init` starts from a checkpoint's weights, tokenizer and size instead of a fresh model, so that a run
cut short by a device budget can be continued by the next (another --seed gives fresh episodes).
`--pool` aggregates data across such runs, as DAgger means to: the records in the folder are fitted with
this run's, and this run's are added to it.

Each fit ends with the weights of its best held-out loss (the curve says which step gave them): on 23 k
samples a fit overfitted after a third of its steps, held-out accuracy falling from 0.55 to 0.48.

Reproducible from --seed: episodes, augmentation, initialisation and batch order are all seeded."""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
import transformers
from transformers import LlavaProcessor

from navsim.train.collect import SceneJob, collect
from navsim.train.dataset import IGNORE_INDEX, TrainingSet, build_training_set
from navsim.train.demos import EpisodeRecord
from navsim.train.record_store import SUFFIX, load_record_dir, save_records
from scenes.builtin import EPISODES_PER_SCENE, split_episodes
from scenes.dataset import load_dataset
from scenes.episode import Episode
from vla_bridge.actions import parse_action
from vla_bridge.llava_builder import (
    TINY_SIZE,
    ModelSize,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)
from vla_bridge.reference.configuration import CARD_NAME, REFERENCE_SIZE
from vla_bridge.reference.modeling import generate_texts, load_reference
from vla_bridge.teacher import TeacherConfig, label_shares

_WARM_STEPS = 10  # the first steps include CUDA start-up and autotuning; they are not timed
#: the schedule is re-fitted to the time limit at these steps, from the mean step time since _WARM_STEPS:
#: the first estimate is pessimistic (on the H100, 123 ms/step at step 40 against 62 ms over the run)
_RETIME_STEPS = (40, 200, 1000)
FIT_MARGIN = 0.1  # of the time left for fitting, kept back for checkpoint writes and estimate errors
#: a learner roll-out's seconds per wave over a demonstration's, used until the first learner roll-out of
#: the run has been timed. A wave is one scene per worker, its episodes in lock-step (collect): a roll-out
#: costs its waves, not its episodes, so 10 scenes of 10 episodes cost about what 10 of 2 do. Measured on
#: the H200 run: 27.8 s a validation wave against 12.9 s a demonstration wave (an untrained learner walks
#: until the step limit, 91 queries an episode against the oracle's 17). Counted per episode, the estimate
#: for a 45-scene DAgger round on 15 workers (H100) was 405 s against the 129 s it took, which would have
#: skipped the round; per wave it was 162 s
LEARNER_WAVE_COST = 2.2
MAX_SHARD = "14MB"  # repository rule: shards under 15 MiB


@dataclass(frozen=True)
class TrainConfig:
    out: Path
    seed: int = 0
    train_scenes: int = 300  # EPISODES_PER_SCENE episodes each
    dagger_rounds: int = 2
    dagger_scenes: int = 100  # fresh train scenes per DAgger round
    dagger_betas: tuple[float, ...] = (0.5, 0.2)  # oracle-execution probability per round
    steps: tuple[int, ...] = (3000, 1500, 1500)  # optimiser steps after demos and after each round
    batch_size: int = 128
    lr: float = 5e-4
    warmup_steps: int = 200
    weight_decay: float = 0.05
    val_split: str = "val_unseen"
    val_scenes: int = 20  # the built-in split has 20
    val_episodes_per_scene: int = EPISODES_PER_SCENE
    heldout_fraction: float = 0.05  # of the demo records, for teacher-forced loss / accuracy curves
    eval_every: int = 250
    heldout_samples: int = 1024  # the curve's held-out points use the first this many samples
    workers: int = max(1, (os.cpu_count() or 1))
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    size: ModelSize = REFERENCE_SIZE
    time_limit_s: float = math.inf  # stop optimising early (recorded in the card) if the wall clock runs out
    init: Path | None = None  # a checkpoint to start from (its size and tokenizer are kept)
    pool: Path | None = None  # a folder of records: fitted with this run's, which are added to it


# ---- episodes -----------------------------------------------------------------------------------------
def _scene_episodes(args: tuple[int, int]) -> list[Episode]:
    scene_seed, seed = args
    return split_episodes("train", [scene_seed], seed, EPISODES_PER_SCENE)


def train_episodes(scene_seeds: Sequence[int], seed: int, workers: int) -> list[list[Episode]]:
    """Train-split episodes (scenes.build_train_split's recipe: apartments 0, 1, ..., EPISODES_PER_SCENE
    each), one list per scene, generated in parallel."""
    jobs = [(s, seed) for s in scene_seeds]
    if workers <= 1:
        return [_scene_episodes(j) for j in jobs]
    with get_context("spawn").Pool(workers) as pool:
        return pool.map(_scene_episodes, jobs)


def scene_range(train_scenes: int, dagger_scenes: int, round_index: int) -> range:
    """The train-split apartments a run's round uses: 0 the demonstrations, k > 0 DAgger round k (fresh
    apartments after every earlier round's)."""
    if round_index == 0:
        return range(train_scenes)
    lo = train_scenes + (round_index - 1) * dagger_scenes
    return range(lo, lo + dagger_scenes)


def validation_episodes(split: str, max_scenes: int, per_scene: int) -> list[list[Episode]]:
    """The built-in split's episodes, one list per scene: the first `per_scene` of its first `max_scenes`."""
    by_scene: dict[str, list[Episode]] = {}
    for episode in load_dataset("builtin", split).episodes:
        by_scene.setdefault(episode.scene_id, []).append(episode)
    return [by_scene[s][:per_scene] for s in sorted(by_scene)[:max_scenes]]


def scene_jobs(
    groups: Sequence[list[Episode]], image_size_px: int, augment: bool, seed: int, beta: float = 1.0
) -> list[SceneJob]:
    jobs, index = [], 0
    for episodes in groups:
        pairs = tuple((index + k, e) for k, e in enumerate(episodes))
        index += len(episodes)
        jobs.append(SceneJob(episodes[0].scene_id, pairs, image_size_px, augment, seed, beta))
    return jobs


# ---- optimisation -------------------------------------------------------------------------------------
def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total - warmup)))


def _autocast(device: str):
    return (
        torch.autocast("cuda", dtype=torch.bfloat16)
        if device.startswith("cuda")
        else torch.autocast("cpu", enabled=False)
    )


@torch.no_grad()
def teacher_forced(model, data: TrainingSet, device: str, batch_size: int, max_samples: int) -> dict:
    """Loss and answer accuracy (every answer token right) with the true prompt, on held-out samples."""
    model.eval()
    losses, correct = [], 0
    total = min(len(data), max_samples)
    for start in range(0, total, batch_size):
        rows = torch.arange(start, min(start + batch_size, total), device=device)
        batch = data.batch(rows)
        with _autocast(device):
            out = model(**batch)
        logits = out.logits[:, :-1].float()
        target = batch["labels"][:, 1:]
        mask = target != IGNORE_INDEX
        right = (logits.argmax(-1) == target) | ~mask
        correct += int(right.all(dim=1).sum())
        losses.append(float(out.loss) * len(rows))
    model.train()
    return {"loss": sum(losses) / total, "answer_accuracy": correct / total}


def fit_deadline(
    now: float, end: float, steps: Sequence[int], round_index: int, rollouts_left_s: float = 0.0
) -> float:
    """When this round's optimisation must stop. Of the time left now (its data is collected), the
    roll-outs still to come (this round's validation, later rounds' DAgger data and validation) are set
    aside at their estimated cost, then a margin; the rest is shared by this round and the later ones in
    proportion to their steps. Measured from now, not from the start: a slow collection must not leave the
    fit no time at all (it did once, on a shared GPU machine), and the roll-outs must not be cut off by the
    caller's timeout (a run on the H100 was, in its validation, before the checkpoint was written)."""
    if not math.isfinite(end):
        return math.inf
    left_s = max(0.0, end - now - rollouts_left_s) * (1.0 - FIT_MARGIN)
    return now + left_s * steps[round_index] / sum(steps[round_index:])


def affordable_steps(asked: int, step: int, left_s: float, per_step_s: float) -> int:
    """The round's step count that ends by the deadline at the measured rate: never above what was asked,
    never at or below the step already reached (the loop then ends after one more step)."""
    return max(step + 1, min(asked, step + int(left_s / per_step_s)))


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


def fit(
    model,
    data: TrainingSet,
    heldout: TrainingSet,
    cfg: TrainConfig,
    steps: int,
    generator: torch.Generator,
    curve: list[dict],
    deadline: float,
    step0: int,
) -> int:
    """Optimise for `steps` steps (fewer if the deadline comes first) and end with the weights of the best
    held-out loss among the curve's points; returns the step count reached."""
    device = cfg.device
    decay = [p for n, p in model.named_parameters() if p.ndim >= 2]
    no_decay = [p for n, p in model.named_parameters() if p.ndim < 2]
    optimiser = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.lr,
        betas=(0.9, 0.98),
    )
    model.train()
    start = warm = time.perf_counter()
    best: tuple[float, int, dict] | None = None  # held-out loss, step, weights
    evaluated = 0  # the last step with a held-out point

    def evaluate(done: int, loss: torch.Tensor) -> None:
        nonlocal best, evaluated
        evaluated = done
        heldout_metrics = teacher_forced(model, heldout, device, 256, cfg.heldout_samples)
        point = {
            "step": step0 + done,
            "train_loss": loss.item(),
            "seconds": time.perf_counter() - start,
            **{f"heldout_{k}": v for k, v in heldout_metrics.items()},
        }
        curve.append(point)
        print(json.dumps(point), flush=True)
        if best is None or heldout_metrics["loss"] < best[0]:
            weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
            best = (heldout_metrics["loss"], step0 + done, weights)

    step, asked = 0, steps
    loss = torch.tensor(math.nan)  # the last step's, for the curve
    while step < steps:
        if time.time() > deadline:  # the machine slowed down after the schedule was fitted
            curve.append(
                {"step": step0 + step, "note": f"stopped at the time limit, {steps - step} steps early"}
            )
            if step > evaluated:  # the weights that end the fit get their point
                evaluate(step, loss)
            steps = step
            break
        if step == _WARM_STEPS:
            warm = time.perf_counter()
        if step in _RETIME_STEPS and math.isfinite(deadline):
            # fit the schedule to the time left, so that the learning rate still decays to its end
            per_step_s = (time.perf_counter() - warm) / (step - _WARM_STEPS)
            fitted = affordable_steps(asked, step, deadline - time.time(), per_step_s)
            if fitted != steps:
                curve.append(
                    {
                        "step": step0 + step,
                        "note": f"steps set to {fitted} of the {asked} asked by the time limit "
                        f"({per_step_s * 1000:.1f} ms/step)",
                    }
                )
                steps = fitted
        for group in optimiser.param_groups:
            group["lr"] = cfg.lr * _lr_factor(step, steps, cfg.warmup_steps)
        rows = torch.randint(0, len(data), (cfg.batch_size,), generator=generator).to(device)
        batch = data.batch(rows)
        with _autocast(device):
            loss = model(**batch).loss
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        if (step + 1) % cfg.eval_every == 0 or step + 1 == steps:
            evaluate(step + 1, loss)
        step += 1
    if best is not None and best[1] != step0 + steps:
        model.load_state_dict(best[2])
        note = f"weights of step {best[1]} restored (held-out loss {best[0]:.4f})"
        curve.append({"step": step0 + steps, "note": note})
    return step0 + steps


# ---- roll-outs with the learner -----------------------------------------------------------------------
def learner_fn(model, processor: LlavaProcessor, chunk: int = 256):
    def answer(queries):
        model.eval()
        texts: list[str] = []
        for start in range(0, len(queries), chunk):
            part = queries[start : start + chunk]
            with _autocast(str(model.device)):
                texts += generate_texts(
                    model,
                    processor,
                    [list(frames) for _, frames in part],
                    [instruction_of[i] for i, _ in part],
                )
        model.train()
        return texts

    instruction_of: dict[int, str] = {}
    return answer, instruction_of


def kinematic_success(records: Sequence[EpisodeRecord]) -> dict:
    return {
        "episodes": len(records),
        "success_rate": float(np.mean([r.success for r in records])),
        "collision_rate": float(np.mean([r.collisions > 0 for r in records])),
        # bumps per query: near 1 when a learner faces a wall and keeps stepping into it
        "bumps_per_query": float(
            sum(r.collisions for r in records) / max(1, sum(len(r.labels) for r in records))
        ),
        "mean_final_distance_m": float(np.mean([r.final_distance_m for r in records])),
        "mean_queries": float(np.mean([len(r.labels) for r in records])),
        "invalid_action_rate": float(
            sum(r.invalid_actions for r in records) / max(1, sum(r.learner_actions for r in records))
        ),
    }


def rollout_learner(
    model, processor, groups: Sequence[list[Episode]], cfg: TrainConfig, augment: bool, beta: float, seed: int
) -> list[EpisodeRecord]:
    answer, instruction_of = learner_fn(model, processor)
    index = 0
    for episodes in groups:
        for e in episodes:
            instruction_of[index] = e.instruction
            index += 1
    jobs = scene_jobs(groups, cfg.size.image_size_px, augment, seed, beta)
    return collect(jobs, answer, cfg.workers if cfg.workers > 1 else 0)


# ---- checkpoint ---------------------------------------------------------------------------------------
def save_checkpoint(model, processor: LlavaProcessor, card: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to(torch.bfloat16).cpu() for k, v in model.state_dict().items()}
    model.save_pretrained(out, state_dict=state, max_shard_size=MAX_SHARD)
    processor.save_pretrained(out)
    config_path = out / "config.json"
    config = json.loads(config_path.read_text())
    # the stored weights, in the sub-configs too (a checkpoint loaded in float32 and trained on says so there)
    for part in (config, config.get("text_config", {}), config.get("vision_config", {})):
        part["dtype"] = "bfloat16"  # load_reference upcasts on CPU
    config_path.write_text(json.dumps(config, indent=2))
    write_card(card, out)


def write_card(card: dict, out: Path) -> None:
    (out / CARD_NAME).write_text(json.dumps(card, indent=2))


def steps_before(card: dict) -> int:
    """Optimiser steps behind a checkpoint: its run's, plus those of the checkpoint it started from."""
    own = card["rounds"][-1]["step"] if card["rounds"] else 0
    return own + card.get("init", {}).get("steps_before", 0)


def train(cfg: TrainConfig) -> dict:
    init_card = None
    if cfg.init is not None:
        init_card = json.loads((cfg.init / CARD_NAME).read_text())
        cfg = replace(cfg, size=ModelSize(**init_card["size"]))  # the checkpoint's size, not the default
    if len(cfg.steps) < cfg.dagger_rounds + 1:
        raise ValueError(
            f"--steps gives {len(cfg.steps)} step counts; {cfg.dagger_rounds} DAgger rounds need "
            f"{cfg.dagger_rounds + 1} (one for the demonstrations, one per round)"
        )
    started = time.time()
    end = started + cfg.time_limit_s
    pooled, pool_files = load_pool(cfg)  # before any roll-out: a bad pool file fails the run at once
    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    timings: dict[str, float] = {}

    t = time.perf_counter()
    demo_groups = train_episodes(scene_range(cfg.train_scenes, cfg.dagger_scenes, 0), cfg.seed, cfg.workers)
    val_groups = validation_episodes(cfg.val_split, cfg.val_scenes, cfg.val_episodes_per_scene)
    timings["episodes_s"] = time.perf_counter() - t

    t = time.perf_counter()
    records = collect(
        scene_jobs(demo_groups, cfg.size.image_size_px, True, cfg.seed),
        None,
        cfg.workers if cfg.workers > 1 else 0,
    )
    timings["demos_s"] = time.perf_counter() - t
    print(
        f"demos: {len(records)} episodes, {sum(len(r.labels) for r in records)} samples, "
        f"teacher kinematic {kinematic_success(records)} in {timings['demos_s']:.0f} s",
        flush=True,
    )

    if cfg.init is None:
        tokenizer = build_tokenizer(navila_corpus(sorted({r.instruction for r in records})))
        processor = build_processor(tokenizer, cfg.size)
        model = build_model(build_config(cfg.size, tokenizer), cfg.seed).to(cfg.device)
    else:
        model, processor = load_reference(cfg.init, device=cfg.device)

    by_scene = sorted({r.scene_id for r in records})
    if len(by_scene) < 2:
        raise ValueError("training needs at least 2 train scenes: one is held out for the loss curves")
    heldout_scenes = set(
        by_scene[: min(len(by_scene) - 1, max(1, int(len(by_scene) * cfg.heldout_fraction)))]
    )
    heldout = build_training_set([r for r in records if r.scene_id in heldout_scenes], processor).to(
        cfg.device
    )
    earlier = [r for r in pooled if r.scene_id not in heldout_scenes]
    keep(cfg, records, started, 0)
    pool = [r for r in records if r.scene_id not in heldout_scenes] + earlier

    curve: list[dict] = []
    rounds: list[dict] = []
    step = 0
    # wall seconds per wave of a learner roll-out; estimated from the demonstrations until measured
    learner_s = LEARNER_WAVE_COST * timings["demos_s"] / waves(len(demo_groups), cfg.workers)
    for round_index in range(cfg.dagger_rounds + 1):
        if round_index > 0:
            beta = cfg.dagger_betas[min(round_index - 1, len(cfg.dagger_betas) - 1)]
            scenes = scene_range(cfg.train_scenes, cfg.dagger_scenes, round_index)
            groups = train_episodes(scenes, cfg.seed, cfg.workers)
            t = time.perf_counter()
            new = rollout_learner(model, processor, groups, cfg, True, beta, cfg.seed + round_index)
            timings[f"dagger{round_index}_rollouts_s"] = time.perf_counter() - t
            learner_s = timings[f"dagger{round_index}_rollouts_s"] / waves(len(groups), cfg.workers)
            keep(cfg, new, started, round_index)
            pool += new
            print(
                f"dagger round {round_index} (beta {beta}): {len(new)} episodes, "
                f"{sum(len(r.labels) for r in new)} samples, {kinematic_success(new)}",
                flush=True,
            )
        t = time.perf_counter()
        data = build_training_set(pool, processor).to(cfg.device)
        step_before = step
        step = fit(
            model,
            data,
            heldout,
            cfg,
            cfg.steps[round_index],
            generator,
            curve,
            fit_deadline(
                time.time(),
                end,
                cfg.steps[: cfg.dagger_rounds + 1],
                round_index,
                rollouts_left_s(cfg, round_index, learner_s),
            ),
            step,
        )
        timings[f"fit{round_index}_s"] = time.perf_counter() - t
        # written before the validation roll-outs too, so that a run killed during them keeps this fit
        sizes = {"episodes": len(pool), "pooled_episodes": len(earlier), "pool_files": pool_files}
        card = model_card(cfg, model, rounds, curve, timings, started, records, data, sizes, init_card)
        save_checkpoint(model, processor, card, cfg.out)
        if step == step_before:  # the weights are those the round began with, validated by their own run
            val = None
        else:
            t = time.perf_counter()
            val = kinematic_success(rollout_learner(model, processor, val_groups, cfg, False, 0.0, cfg.seed))
            timings[f"val{round_index}_s"] = time.perf_counter() - t
            learner_s = timings[f"val{round_index}_s"] / waves(len(val_groups), cfg.workers)
        rounds.append(
            {
                "round": round_index,
                "episodes": len(pool),
                "samples": len(data),
                "step": step,
                "val_kinematic": val,
            }
        )
        print(json.dumps(rounds[-1]), flush=True)
        card = model_card(cfg, model, rounds, curve, timings, started, records, data, sizes, init_card)
        write_card(card, cfg.out)  # the weights were written after the fit
        dagger_s = learner_s * waves(cfg.dagger_scenes, cfg.workers)
        later_s = dagger_s + rollouts_left_s(cfg, round_index + 1, learner_s)
        if round_index < cfg.dagger_rounds and time.time() + later_s > end:
            skipped = f"{round_index + 1}..{cfg.dagger_rounds}"
            curve.append({"step": step, "note": f"DAgger rounds {skipped} skipped: no time left for them"})
            card["curve"] = curve
            write_card(card, cfg.out)
            break
    return card


def load_pool(cfg: TrainConfig) -> tuple[list[EpisodeRecord], list[str]]:
    """The records earlier runs left in --pool (none without one) and the files they came from."""
    if cfg.pool is None:
        return [], []
    records, files = load_record_dir(cfg.pool)
    for r in records:
        if r.frames.shape[1] != cfg.size.image_size_px:
            raise ValueError(
                f"{cfg.pool}: episode {r.episode_id} has {r.frames.shape[1]}-px frames; "
                f"this model takes {cfg.size.image_size_px} px"
            )
    return records, files


def keep(cfg: TrainConfig, records: Sequence[EpisodeRecord], started: float, round_index: int) -> None:
    """Add a round's records to --pool, under a name that sorts after the earlier runs'."""
    if cfg.pool is not None and records:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(started))
        save_records(records, cfg.pool / f"{stamp}-seed{cfg.seed}-round{round_index}{SUFFIX}")


def model_card(
    cfg, model, rounds, curve, timings, started, demo_records, data, sizes: dict, init_card: dict | None
) -> dict:
    params = sum(p.numel() for p in model.parameters())
    last_scene = scene_range(cfg.train_scenes, cfg.dagger_scenes, cfg.dagger_rounds).stop - 1
    init = (
        {}
        if init_card is None
        else {
            "init": {
                "checkpoint": str(cfg.init),
                "steps_before": steps_before(init_card),
                "card": init_card,  # the runs behind the checkpoint, each card nesting the one before
            }
        }
    )
    return {
        "name": "legnav reference VLA",
        "architecture": "LlavaForConditionalGeneration: SigLIP tower, 2-layer GELU projector, Llama decoder",
        "size": cfg.size.to_dict(),
        "parameters": params,
        "weights_bytes_bf16": 2 * params,
        "tokens_per_frame": cfg.size.tokens_per_frame,
        "training": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items() if k != "size"
        },
        "data": {
            "demo_episodes": len(demo_records),
            "demo_samples": int(sum(len(r.labels) for r in demo_records)),
            "final_episodes": sizes["episodes"],
            "pooled_episodes": sizes["pooled_episodes"],  # of these, from earlier runs' --pool files
            "pool_files": sizes["pool_files"],
            "final_samples": len(data),
            "frames_stored": int(data.frames.shape[0] - 1),
            "teacher_kinematic_train": kinematic_success(demo_records),
            "teacher": asdict(TeacherConfig())
            | label_shares([[parse_action(t) for t in r.labels] for r in demo_records]),
            "split": f"train apartments 0..{last_scene} "
            f"(scenes.build_train_split's recipe); kinematic validation on built-in {cfg.val_split}",
        },
        "rounds": rounds,
        "curve": curve,
        "timings_s": timings,
        "wall_time_s": time.time() - started,
        "device": torch.cuda.get_device_name(0)
        if cfg.device.startswith("cuda")
        else platform.processor() or "cpu",
        "versions": {"torch": torch.__version__, "transformers": transformers.__version__},
        **init,
    }


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--toy", action="store_true", help="a tiny model on a few scenes (CPU tests)")
    p.add_argument("--seed", type=int)
    p.add_argument("--train-scenes", type=int)
    p.add_argument("--dagger-rounds", type=int)
    p.add_argument("--dagger-scenes", type=int)
    p.add_argument(
        "--steps", type=lambda s: tuple(int(x) for x in s.split(",")), help="per round, e.g. 3000,1500,1500"
    )
    p.add_argument(
        "--dagger-betas",
        type=lambda s: tuple(float(x) for x in s.split(",")),
        help="per round, the probability that the teacher's action is executed, e.g. 0.5,0.2",
    )
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--val-scenes", type=int)
    p.add_argument("--val-episodes-per-scene", type=int)
    p.add_argument("--workers", type=int)
    p.add_argument("--device")
    p.add_argument("--eval-every", type=int)
    p.add_argument("--heldout-samples", type=int)
    p.add_argument("--heldout-fraction", type=float, help="of the demonstration scenes, for the curves")
    p.add_argument("--warmup-steps", type=int)
    p.add_argument("--time-limit-s", type=float)
    p.add_argument("--init", type=Path, help="start from this checkpoint (see above)")
    p.add_argument("--pool", type=Path, help="a folder of records to fit, this run's added (see above)")
    a = p.parse_args(argv)
    cfg = TrainConfig(out=a.out)
    if a.toy:
        cfg = replace(
            cfg,
            size=TINY_SIZE,
            train_scenes=2,
            dagger_rounds=1,
            dagger_scenes=1,
            steps=(20, 10),
            batch_size=8,
            val_scenes=1,
            eval_every=10,
            workers=0,
            heldout_fraction=0.5,
            warmup_steps=5,
            lr=2e-3,
        )
    overrides = {k: v for k, v in vars(a).items() if k not in ("out", "toy") and v is not None}
    return replace(cfg, **overrides)


def main(argv: Sequence[str] | None = None) -> None:
    card = train(parse_args(argv))
    print(json.dumps({"rounds": card["rounds"], "wall_time_s": card["wall_time_s"]}))


if __name__ == "__main__":
    main()
