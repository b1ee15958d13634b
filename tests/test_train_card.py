"""The model card's account of the runs behind a checkpoint: each run's device, time and fit throughput."""

import json
from pathlib import Path

from navsim.train.training import fit_throughput, lineage, steps_before

CHECKPOINT_CARD = Path(__file__).parents[1] / "vla_bridge" / "reference" / "checkpoint" / "model_card.json"


def _card(seed, steps, fit_s, device, init=None):
    card = {
        "device": device,
        "wall_time_s": fit_s + 100.0,
        "training": {"seed": seed, "batch_size": 256},
        "data": {"final_samples": 1000 * seed},
        "rounds": [{"round": 0, "step": 0}, {"round": 1, "step": steps}],
        "timings_s": {"demos_s": 20.0, "fit0_s": 1.0, "fit1_s": fit_s - 1.0, "val1_s": 30.0},
    }
    if init is not None:
        card["init"] = {"steps_before": steps_before(init), "card": init}
    return card


def test_fit_throughput_counts_every_fit_of_the_run_and_its_batch():
    fit = fit_throughput(_card(seed=3, steps=1000, fit_s=100.0, device="H100"))
    assert fit == {"optimiser_steps": 1000, "samples_seen": 256_000, "fit_s": 100.0, "samples_per_s": 2560.0}


def test_lineage_walks_every_run_behind_the_checkpoint_newest_first():
    oldest = _card(seed=1, steps=500, fit_s=50.0, device="H200")
    newest = _card(seed=2, steps=2000, fit_s=200.0, device="H100", init=oldest)
    runs = lineage(newest)
    assert [(r["seed"], r["device"], r["optimiser_steps"]) for r in runs] == [
        (2, "H100", 2000),
        (1, "H200", 500),
    ]
    assert [r["wall_time_s"] for r in runs] == [300.0, 150.0]


def test_a_run_without_fits_has_no_rate():
    card = _card(seed=1, steps=0, fit_s=0.0, device="cpu")
    card["timings_s"] = {}
    assert fit_throughput(card)["samples_per_s"] is None


def test_the_shipped_card_accounts_for_every_run_behind_it():
    card = json.loads(CHECKPOINT_CARD.read_text())
    assert card["lineage"] == lineage({k: v for k, v in card.items() if k not in ("lineage", "fit")})
    assert sum(r["optimiser_steps"] for r in card["lineage"]) == steps_before(card)
