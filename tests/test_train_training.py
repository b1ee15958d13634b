"""The training entry point end to end at toy size on the CPU: demonstrations, one DAgger round,
kinematic validation, and a checkpoint with its model card that the HF adapter loads."""

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from navsim.train.budget import LEARNER_WAVE_COST, Budget, fit_deadline, rollouts_left_s
from navsim.train.dataset import build_training_set
from navsim.train.demos import EpisodeRecord
from navsim.train.evaluate import unseen_train_scenes
from navsim.train.fitting import FitResult, affordable_steps, fit
from navsim.train.record_store import save_records
from navsim.train.training import (
    TrainConfig,
    kinematic_success,
    parse_args,
    train,
)
from vla_bridge.actions import forward, turn
from vla_bridge.hf import HFNavigator
from vla_bridge.llava_builder import (
    TINY_SIZE,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)
from vla_bridge.observation import Observation
from vla_bridge.reference.configuration import CARD_NAME


@dataclasses.dataclass(frozen=True)
class ToyRun:
    out: Path
    pool: Path
    card: dict
    at_first_validation: Path  # the checkpoint folder as it was when the first validation roll-out began


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory) -> ToyRun:
    """The one toy training run the tests share: demonstrations, a DAgger round and, the time limit being
    taken as spent after it, a second round skipped; each validation roll-out finds the checkpoint of the
    fit before it already written."""
    import navsim.train.training as train_module

    out = tmp_path_factory.mktemp("toy_run")
    snapshot = out.parent / f"{out.name}_at_first_validation"
    real_rollout = train_module.rollout_learner

    def rollout_learner(model, processor, groups, cfg, augment, beta, seed):
        if beta == 0.0 and not snapshot.exists():  # the first validation: keep the folder as it is now
            shutil.copytree(out, snapshot, ignore=shutil.ignore_patterns("pool"))
        return real_rollout(model, processor, groups, cfg, augment, beta, seed)

    def affords_round_after(self, cfg, round_index, now=None):
        return round_index < 1  # round 2 no longer fits

    args = [
        "--out", str(out), "--toy", "--train-scenes", "2", "--dagger-rounds", "2", "--dagger-scenes", "1",
        "--steps", "6,3,3", "--eval-every", "3", "--val-scenes", "1", "--val-episodes-per-scene", "1",
        "--pool", str(out / "pool"),
    ]  # fmt: skip
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train_module, "rollout_learner", rollout_learner)
        patch.setattr(Budget, "affords_round_after", affords_round_after)
        card = train(parse_args(args))
    return ToyRun(out, out / "pool", card, snapshot)


@pytest.mark.slow
def test_toy_training_run_writes_a_loadable_checkpoint_and_curves(toy_run):
    card = toy_run.card
    assert [r["round"] for r in card["rounds"]] == [0, 1]
    assert card["rounds"][1]["samples"] > card["rounds"][0]["samples"]  # DAgger added labelled states
    assert card["data"]["teacher_kinematic_train"]["success_rate"] >= 0.8
    teacher = card["data"]["teacher"]
    assert teacher["carrot_m"] > 0 and 0 < teacher["longest_step_share"] < 1
    assert all("heldout_loss" in point for point in card["curve"][:-1])  # the last: round 2's skip
    assert card["rounds"][-1]["val_kinematic"]["episodes"] == 1
    assert json.loads((toy_run.out / CARD_NAME).read_text())["parameters"] == card["parameters"]
    navigator = HFNavigator(toy_run.out)
    frame = np.zeros((128, 128, 3), np.uint8)
    action = navigator.act(Observation((frame,), "go into the kitchen", 0.0))
    assert action.raw_text is not None

    # the run left its demonstrations and its DAgger round's records in the pool
    files = sorted(p.name for p in toy_run.pool.iterdir())
    assert [f.split("-", 1)[1] for f in files] == ["seed0-round0.npz", "seed0-round1.npz"]
    assert card["data"]["pooled_episodes"] == 0 and card["data"]["pool_files"] == []


@pytest.mark.slow
def test_a_run_goes_on_from_a_checkpoint_and_fits_the_pool(toy_run, tmp_path):
    """With no steps to make it writes the same weights back, unvalidated, and it would fit the first
    run's records with its own (less its held-out scene's)."""
    card = toy_run.card
    pool = shutil.copytree(toy_run.pool, tmp_path / "pool")
    files = sorted(p.name for p in pool.iterdir())
    go_on = ["--out", str(tmp_path / "more"), "--toy", "--init", str(toy_run.out), "--seed", "1"]
    more = train(
        parse_args([*go_on, "--dagger-rounds", "0", "--steps", "0", "--val-scenes", "1", "--pool", str(pool)])
    )
    assert more["data"]["pool_files"] == files
    assert more["data"]["pooled_episodes"] == card["data"]["final_episodes"]  # the same scene held out
    assert more["data"]["final_episodes"] > more["data"]["demo_episodes"]
    assert more["rounds"][0]["val_kinematic"] is None
    assert len(list(pool.iterdir())) == 3
    assert more["init"] == {
        "checkpoint": str(toy_run.out),
        "steps_before": card["rounds"][-1]["step"],
        "card": json.loads((toy_run.out / CARD_NAME).read_text()),
    }
    before = load_file(toy_run.out / "model.safetensors")
    after = load_file(tmp_path / "more" / "model.safetensors")
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)


def test_a_slow_collection_still_leaves_each_fit_its_share_of_the_time_left():
    # the data took 300 of 340 s: the fit still gets 90 % of the 40 s left, not a deadline in the past
    assert fit_deadline(now=300.0, end=340.0, steps=(1000,), round_index=0) == pytest.approx(336.0)
    # with a DAgger round to come, this round takes its steps' share and leaves the rest for the next
    assert fit_deadline(now=100.0, end=500.0, steps=(3000, 1000), round_index=0) == pytest.approx(370.0)
    assert fit_deadline(now=400.0, end=500.0, steps=(3000, 1000), round_index=1) == pytest.approx(490.0)
    assert fit_deadline(now=600.0, end=500.0, steps=(10,), round_index=0) == 600.0
    assert fit_deadline(now=0.0, end=math.inf, steps=(10,), round_index=0) == math.inf


def test_the_step_count_follows_the_measured_rate_back_up_to_what_was_asked():
    # a pessimistic first estimate cuts the round; a later, faster measurement gives the steps back
    assert affordable_steps(asked=6000, step=40, left_s=185.0, per_step_s=0.123) == 40 + 1504
    assert affordable_steps(asked=6000, step=200, left_s=170.0, per_step_s=0.062) == 200 + 2741
    assert affordable_steps(asked=3000, step=200, left_s=1000.0, per_step_s=0.062) == 3000
    # out of time: one more step, so the loop ends
    assert affordable_steps(asked=3000, step=200, left_s=0.0, per_step_s=0.062) == 201


def test_the_roll_outs_still_to_come_are_set_aside_before_the_fit_gets_its_time():
    # 100 s of validation and DAgger roll-outs to come: the fit shares the other 300 s (less the margin)
    assert fit_deadline(100.0, 500.0, (3000, 1000), 0, rollouts_left_s=100.0) == pytest.approx(302.5)
    # roll-outs that need more than is left: the fit stops now rather than starve them
    assert fit_deadline(100.0, 200.0, (10,), 0, rollouts_left_s=150.0) == 100.0
    cfg = TrainConfig(out=None, dagger_rounds=1, dagger_scenes=40, val_scenes=15, workers=15)
    # after round 0: its validation (1 wave of 15 scenes), then round 1's DAgger (3 waves) and validation
    assert rollouts_left_s(cfg, 0, learner_s_per_wave=30.0) == pytest.approx(30.0 * (1 + 3 + 1))
    assert rollouts_left_s(cfg, 1, learner_s_per_wave=30.0) == pytest.approx(30.0 * 1)
    # in one process every scene is a wave of its own
    in_process = dataclasses.replace(cfg, workers=0)
    assert rollouts_left_s(in_process, 1, learner_s_per_wave=2.0) == pytest.approx(2.0 * 15)


def test_a_dagger_round_fits_only_if_its_roll_outs_and_all_after_them_do():
    cfg = TrainConfig(out=None, dagger_rounds=2, dagger_scenes=40, val_scenes=15, workers=15)
    budget = Budget(end=1000.0, learner_s_per_wave=30.0)
    # after round 0: round 1's DAgger (3 waves) and validation, round 2's DAgger and validation: 240 s
    assert budget.affords_round_after(cfg, 0, now=760.0)
    assert not budget.affords_round_after(cfg, 0, now=761.0)
    assert Budget(end=math.inf, learner_s_per_wave=30.0).affords_round_after(cfg, 0, now=1e9)


def test_the_budget_starts_from_the_time_limit_and_the_cost_of_the_demonstrations():
    cfg = TrainConfig(
        out=None, time_limit_s=600.0, dagger_rounds=1, dagger_scenes=15, val_scenes=15, workers=15
    )
    budget = Budget.start(cfg, started=100.0, demo_s=20.0, demo_scenes=30)  # 2 waves of demonstrations
    assert budget.end == 700.0
    assert budget.learner_s_per_wave == pytest.approx(LEARNER_WAVE_COST * 10.0)
    # round 1's DAgger and its validation: one wave each
    assert budget.affords_round_after(cfg, 0, now=700.0 - 2 * budget.learner_s_per_wave)
    assert not budget.affords_round_after(cfg, 0, now=701.0 - 2 * budget.learner_s_per_wave)


@pytest.mark.slow
def test_a_dagger_round_that_no_longer_fits_is_skipped_and_the_card_says_so(toy_run):
    assert [r["round"] for r in toy_run.card["rounds"]] == [0, 1]
    assert json.loads((toy_run.out / CARD_NAME).read_text())["curve"][-1]["note"] == (
        "DAgger rounds 2..2 skipped: no time left for them"
    )


@pytest.mark.slow
def test_the_fitted_model_is_written_before_its_validation_roll_outs(toy_run):
    """A run killed during validation (a caller's timeout) keeps the weights of the fit before it."""
    folder = toy_run.at_first_validation
    card = json.loads((folder / CARD_NAME).read_text())
    assert card["rounds"] == [] and card["data"]["final_samples"] > 0
    assert list(folder.glob("*.safetensors"))
    frame = np.zeros((128, 128, 3), np.uint8)
    assert HFNavigator(folder).act(Observation((frame,), "go into the kitchen", 0.0)).raw_text is not None


def test_a_pool_of_another_image_size_is_refused_before_any_roll_out(tmp_path, monkeypatch):
    import navsim.train.training as train_module

    monkeypatch.setattr(train_module, "collect", None)  # a roll-out would fail with another error
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    record = EpisodeRecord("e7", "s", "go", frames, np.array([1]), ("stop",), True, 0.5, 0, 0)
    save_records([record], tmp_path / "pool" / "old.npz")
    cfg = parse_args(["--out", str(tmp_path / "out"), "--toy", "--pool", str(tmp_path / "pool")])
    with pytest.raises(ValueError, match="pool: episode e7 has 8-px frames; this model takes 32 px"):
        train(cfg)


def test_too_few_step_counts_for_the_rounds_are_refused(tmp_path):
    cfg = parse_args(["--out", str(tmp_path), "--toy", "--dagger-rounds", "2", "--steps", "5,5"])
    with pytest.raises(ValueError, match="--steps gives 2 step counts; 2 DAgger rounds need 3"):
        train(cfg)


def test_per_round_lists_parse_from_the_command_line(tmp_path):
    cfg = parse_args(["--out", str(tmp_path), "--steps", "300,200", "--dagger-betas", "0.3"])
    assert cfg.steps == (300, 200) and cfg.dagger_betas == (0.3,)


def test_a_fit_ends_with_the_weights_of_its_best_heldout_point(monkeypatch):
    import navsim.train.fitting as fitting_module

    rng = np.random.default_rng(0)
    size = TINY_SIZE.image_size_px
    records = [
        EpisodeRecord(
            f"e{i}",
            "s",
            "walk into the kitchen",
            rng.integers(0, 256, (3, size, size, 3), dtype=np.uint8),
            np.array([1, 2, 3]),
            (forward(75).to_text(), turn(15, left=True).to_text(), "stop"),
            True,
            0.5,
            0,
            0,
        )
        for i in range(4)
    ]
    tokenizer = build_tokenizer(navila_corpus(["walk into the kitchen"]))
    processor = build_processor(tokenizer, TINY_SIZE)
    model = build_model(build_config(TINY_SIZE, tokenizer), 0)
    data = build_training_set(records, processor)
    snapshots, losses = [], iter([0.9, 0.4, 0.6, 0.8])

    def scripted(model, data, device, batch_size, max_samples):
        snapshots.append({k: v.clone() for k, v in model.state_dict().items()})
        return {"loss": next(losses), "answer_accuracy": 0.0}

    monkeypatch.setattr(fitting_module, "teacher_forced", scripted)
    cfg = TrainConfig(
        out="unused", size=TINY_SIZE, batch_size=4, lr=1e-2, warmup_steps=1, eval_every=5, device="cpu"
    )
    curve: list[dict] = []
    result = fit(
        model, data, data, cfg, steps=20, generator=torch.Generator().manual_seed(0), curve=curve, step0=100
    )
    assert result == FitResult(step=120, best_step=110)
    assert [p["step"] for p in curve if "heldout_loss" in p] == [105, 110, 115, 120]
    state = model.state_dict()
    assert all(torch.equal(state[k], snapshots[1][k]) for k in state)
    assert not all(torch.equal(state[k], snapshots[3][k]) for k in state)  # the last steps moved the weights
    assert curve[-1] == {"step": 120, "note": "weights of step 110 restored (held-out loss 0.4000)"}


def test_kinematic_summary_counts_episodes_with_a_bump_and_bumps_per_query():
    def record(queries, collisions, success):
        return EpisodeRecord(
            "e", "s", "go", np.zeros((1, 4, 4, 3), np.uint8), np.ones(queries, np.int32),
            ("The next action is stop",) * queries, success, 0.5, collisions, queries,
        )  # fmt: skip

    summary = kinematic_success([record(10, 9, False), record(6, 0, True)])
    assert summary["episodes"] == 2 and summary["success_rate"] == 0.5
    assert summary["collision_rate"] == 0.5  # one of the two episodes bumped at all
    assert summary["bumps_per_query"] == 9 / 16  # the stuck one bumped at 9 of its 10 queries
    assert summary["mean_queries"] == 8


def test_unseen_train_scenes_skip_those_of_every_run_behind_a_checkpoint():
    def card(train, dagger, rounds, init=None):
        out = {"training": {"train_scenes": train, "dagger_scenes": dagger, "dagger_rounds": rounds}}
        return out | ({"init": {"card": init}} if init else {})

    first = card(250, 100, 0)  # apartments 0..249
    assert unseen_train_scenes(first, 3) == range(250, 253)
    continued = card(4, 8, 1, init=first)  # its own run used 0..11, the one before 0..249
    assert unseen_train_scenes(continued, 3) == range(250, 253)
    assert unseen_train_scenes(card(300, 10, 2, init=continued), 2) == range(320, 322)
