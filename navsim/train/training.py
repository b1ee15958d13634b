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

Each fit ends with the weights of its best held-out loss (navsim.train.fitting; the curve says which
step gave them), and the time limit is shared out by navsim.train.budget.

Reproducible from --seed: episodes, augmentation, initialisation and batch order are all seeded."""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
import transformers
from transformers import LlavaProcessor

from navsim.train.budget import Budget
from navsim.train.collect import SceneJob, collect
from navsim.train.config import TrainConfig
from navsim.train.dataset import TrainingSet, build_training_set
from navsim.train.demos import EpisodeRecord
from navsim.train.fitting import autocast, fit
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
from vla_bridge.reference.configuration import CARD_NAME
from vla_bridge.reference.modeling import generate_texts, load_reference
from vla_bridge.teacher import TeacherConfig, label_shares

PROG = "python -m navsim.train"  # the entry point, as the help shows it

MAX_SHARD = "14MB"  # repository rule: shards under 15 MiB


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


# ---- roll-outs with the learner -----------------------------------------------------------------------
def learner_fn(model, processor: LlavaProcessor, chunk: int = 256):
    def answer(queries):
        model.eval()
        texts: list[str] = []
        for start in range(0, len(queries), chunk):
            part = queries[start : start + chunk]
            with autocast(str(model.device)):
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


def fit_throughput(card: dict) -> dict:
    """One run's fits from its card alone: optimiser steps, samples seen, seconds, samples per second."""
    steps = card["rounds"][-1]["step"] if card.get("rounds") else 0
    seconds = sum(v for k, v in card.get("timings_s", {}).items() if k.startswith("fit"))
    samples = steps * card.get("training", {}).get("batch_size", 0)
    rate = samples / seconds if seconds > 0 else None
    return {"optimiser_steps": steps, "samples_seen": samples, "fit_s": seconds, "samples_per_s": rate}


def lineage(card: dict) -> list[dict]:
    """Every run behind a checkpoint, this one first: where it ran, for how long, and its fits."""
    runs = []
    while card is not None:
        runs.append(
            {
                "device": card.get("device"),
                "wall_time_s": card.get("wall_time_s"),
                "seed": card.get("training", {}).get("seed"),
                "final_samples": card.get("data", {}).get("final_samples"),
                **fit_throughput(card),
            }
        )
        card = card.get("init", {}).get("card")
    return runs


@dataclass
class _Run:
    """What a training run carries from round to round."""

    cfg: TrainConfig
    init_card: dict | None
    started: float
    budget: Budget
    timings: dict[str, float]
    generator: torch.Generator
    model: object
    processor: LlavaProcessor
    demos: list[EpisodeRecord]  # the teacher's demonstrations (held-out scenes included)
    heldout: TrainingSet  # the demonstrations of the held-out scenes, for the curves
    pool: list[EpisodeRecord]  # what the fits see: demonstrations, DAgger records, earlier runs' records
    pooled: int  # of the pool, episodes from earlier runs' --pool files
    pool_files: list[str]
    val_groups: list[list[Episode]]
    curve: list[dict] = field(default_factory=list)
    rounds: list[dict] = field(default_factory=list)
    step: int = 0

    def card(self, data: TrainingSet) -> dict:
        sizes = {"episodes": len(self.pool), "pooled_episodes": self.pooled, "pool_files": self.pool_files}
        return model_card(self, data, sizes)


def _with_init(cfg: TrainConfig) -> tuple[TrainConfig, dict | None]:
    """The configuration with an --init checkpoint's size (not the default), and that checkpoint's card."""
    if cfg.init is None:
        return cfg, None
    init_card = json.loads((cfg.init / CARD_NAME).read_text())
    return replace(cfg, size=ModelSize(**init_card["size"])), init_card


def _start(cfg: TrainConfig, init_card: dict | None) -> _Run:
    """The teacher's demonstrations, the model (fresh or --init's), the held-out scenes and the pool."""
    started = time.time()
    pooled, pool_files = load_pool(cfg)  # before any roll-out: a bad pool file fails the run at once
    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    demo_groups = train_episodes(scene_range(cfg.train_scenes, cfg.dagger_scenes, 0), cfg.seed, cfg.workers)
    val_groups = validation_episodes(cfg.val_split, cfg.val_scenes, cfg.val_episodes_per_scene)
    timings["episodes_s"] = time.perf_counter() - t
    t = time.perf_counter()
    records = collect(scene_jobs(demo_groups, cfg.size.image_size_px, True, cfg.seed), None, _processes(cfg))
    timings["demos_s"] = time.perf_counter() - t
    print(
        f"demos: {len(records)} episodes, {sum(len(r.labels) for r in records)} samples, "
        f"teacher kinematic {kinematic_success(records)} in {timings['demos_s']:.0f} s",
        flush=True,
    )
    model, processor = _model(cfg, records)
    heldout_scenes = _heldout_scenes(cfg, records)
    heldout = build_training_set([r for r in records if r.scene_id in heldout_scenes], processor)
    earlier = [r for r in pooled if r.scene_id not in heldout_scenes]
    keep(cfg, records, started, 0)
    return _Run(
        cfg=cfg,
        init_card=init_card,
        started=started,
        budget=Budget.start(cfg, started, timings["demos_s"], len(demo_groups)),
        timings=timings,
        generator=generator,
        model=model,
        processor=processor,
        demos=records,
        heldout=heldout.to(cfg.device),
        pool=[r for r in records if r.scene_id not in heldout_scenes] + earlier,
        pooled=len(earlier),
        pool_files=pool_files,
        val_groups=val_groups,
    )


def _processes(cfg: TrainConfig) -> int:
    """Rendering processes for collect (0: in this one)."""
    return cfg.workers if cfg.workers > 1 else 0


def _model(cfg: TrainConfig, records: Sequence[EpisodeRecord]):
    """A fresh model and processor (tokenizer from the demonstrations' instructions), or --init's."""
    if cfg.init is not None:
        return load_reference(cfg.init, device=cfg.device)
    tokenizer = build_tokenizer(navila_corpus(sorted({r.instruction for r in records})))
    processor = build_processor(tokenizer, cfg.size)
    return build_model(build_config(cfg.size, tokenizer), cfg.seed).to(cfg.device), processor


def _heldout_scenes(cfg: TrainConfig, records: Sequence[EpisodeRecord]) -> set[str]:
    by_scene = sorted({r.scene_id for r in records})
    if len(by_scene) < 2:
        raise ValueError("training needs at least 2 train scenes: one is held out for the loss curves")
    return set(by_scene[: min(len(by_scene) - 1, max(1, int(len(by_scene) * cfg.heldout_fraction)))])


def _dagger_data(run: _Run, round_index: int) -> None:
    """Round `round_index`'s learner roll-outs on fresh train scenes, labelled by the teacher, pooled."""
    cfg = run.cfg
    beta = cfg.dagger_betas[min(round_index - 1, len(cfg.dagger_betas) - 1)]
    groups = train_episodes(
        scene_range(cfg.train_scenes, cfg.dagger_scenes, round_index), cfg.seed, cfg.workers
    )
    t = time.perf_counter()
    new = rollout_learner(run.model, run.processor, groups, cfg, True, beta, cfg.seed + round_index)
    run.timings[f"dagger{round_index}_rollouts_s"] = time.perf_counter() - t
    run.budget.measured(run.timings[f"dagger{round_index}_rollouts_s"], len(groups), cfg.workers)
    keep(cfg, new, run.started, round_index)
    run.pool += new
    print(
        f"dagger round {round_index} (beta {beta}): {len(new)} episodes, "
        f"{sum(len(r.labels) for r in new)} samples, {kinematic_success(new)}",
        flush=True,
    )


def _validate(run: _Run, round_index: int) -> dict:
    """Kinematic success of the learner alone on the validation episodes."""
    cfg = run.cfg
    t = time.perf_counter()
    val = kinematic_success(
        rollout_learner(run.model, run.processor, run.val_groups, cfg, False, 0.0, cfg.seed)
    )
    run.timings[f"val{round_index}_s"] = time.perf_counter() - t
    run.budget.measured(run.timings[f"val{round_index}_s"], len(run.val_groups), cfg.workers)
    return val


def _round(run: _Run, round_index: int) -> dict:
    """One round: its DAgger data (none for round 0), a fit on the pool, the checkpoint, its validation."""
    cfg = run.cfg
    if round_index > 0:
        _dagger_data(run, round_index)
    t = time.perf_counter()
    data = build_training_set(run.pool, run.processor).to(cfg.device)
    step_before = run.step
    run.step = fit(
        run.model,
        data,
        run.heldout,
        cfg,
        steps=cfg.steps[round_index],
        generator=run.generator,
        curve=run.curve,
        deadline=run.budget.fit_deadline(cfg, round_index),
        step0=run.step,
    ).step
    run.timings[f"fit{round_index}_s"] = time.perf_counter() - t
    # written before the validation roll-outs too, so that a run killed during them keeps this fit
    save_checkpoint(run.model, run.processor, run.card(data), cfg.out)
    # no steps made: the weights are those the round began with, validated by their own run
    val = None if run.step == step_before else _validate(run, round_index)
    run.rounds.append(
        {
            "round": round_index,
            "episodes": len(run.pool),
            "samples": len(data),
            "step": run.step,
            "val_kinematic": val,
        }
    )
    print(json.dumps(run.rounds[-1]), flush=True)
    card = run.card(data)
    write_card(card, cfg.out)  # the weights were written after the fit
    return card


def train(cfg: TrainConfig) -> dict:
    """Demonstrations, then each DAgger round while the time limit affords it; the last model card."""
    cfg, init_card = _with_init(cfg)
    if len(cfg.steps) < cfg.dagger_rounds + 1:
        raise ValueError(
            f"--steps gives {len(cfg.steps)} step counts; {cfg.dagger_rounds} DAgger rounds need "
            f"{cfg.dagger_rounds + 1} (one for the demonstrations, one per round)"
        )
    run = _start(cfg, init_card)
    for round_index in range(cfg.dagger_rounds + 1):
        card = _round(run, round_index)
        if round_index < cfg.dagger_rounds and not run.budget.affords_round_after(cfg, round_index):
            skipped = f"{round_index + 1}..{cfg.dagger_rounds}"
            run.curve.append(
                {"step": run.step, "note": f"DAgger rounds {skipped} skipped: no time left for them"}
            )
            card["curve"] = run.curve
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


def model_card(run: _Run, data: TrainingSet, sizes: dict) -> dict:
    """The checkpoint's card: size, configuration, data, rounds, curve, timings, device and versions."""
    cfg, demo_records, init_card = run.cfg, run.demos, run.init_card
    params = sum(p.numel() for p in run.model.parameters())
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
    card = {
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
        "rounds": run.rounds,
        "curve": run.curve,
        "timings_s": run.timings,
        "wall_time_s": time.time() - run.started,
        "device": torch.cuda.get_device_name(0)
        if cfg.device.startswith("cuda")
        else platform.processor() or "cpu",
        "versions": {"torch": torch.__version__, "transformers": transformers.__version__},
        **init,
    }
    return card | {"fit": fit_throughput(card), "lineage": lineage(card)}


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    p = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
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
