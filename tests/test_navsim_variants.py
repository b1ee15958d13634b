"""Compressed variants are built once per run from train-split calibration, cached, and evaluated."""

import numpy as np
import pytest

from navsim.engine.episode import LoopConfig
from navsim.run import variants
from navsim.run.results import EPISODES_FILE, read_episodes
from navsim.run.runner import run_eval
from navsim.run.spec import EvalSpec
from scenes.errors import InputError
from vla_bridge.llava_builder import build_llava


@pytest.mark.slow
def test_variants_are_built_once_cached_and_each_evaluated(tmp_path, monkeypatch):
    calls = []
    real = variants.calibration_observations

    def counted(n, frame_size_px, **options):
        calls.append(n)
        return real(n, frame_size_px, **options)

    monkeypatch.setattr(variants, "CALIBRATION_EPISODES", 2)
    monkeypatch.setattr(variants, "calibration_observations", counted)
    model = build_llava(tmp_path / "tiny")
    spec = EvalSpec(
        navigator=f"hf:{model}",
        variants=("dense", "magnitude-2:4", "wanda-2:4"),
        episodes=1,
        rerun="off",
        loop=LoopConfig(max_steps=25),
        out=str(tmp_path / "run"),
    )
    summary = run_eval(spec)
    assert summary.errors == 0 and set(summary.variants) == set(spec.variants)
    cached = sorted(p.name for p in (tmp_path / "run" / variants.VARIANTS_DIR).glob("*.safetensors"))
    assert cached == ["magnitude-2_4.safetensors", "wanda-2_4.safetensors"]
    assert calls == [2], "calibration observations are collected once per run, from the train split"
    records = read_episodes(tmp_path / "run" / EPISODES_FILE).records
    assert sorted(r["variant"] for r in records) == sorted(spec.variants)
    mtimes = {
        p: p.stat().st_mtime_ns for p in (tmp_path / "run" / variants.VARIANTS_DIR).glob("*.safetensors")
    }
    run_eval(spec)
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes, "a resumed run reuses the cached variants"


def test_bad_variant_specs_fail_before_any_episode(tmp_path):
    with pytest.raises(InputError, match="variant 'wanda-3:2'"):
        EvalSpec(navigator="oracle", variants=("wanda-3:2",), out=str(tmp_path))


def test_variants_of_a_model_free_navigator_are_refused(tmp_path):
    with pytest.raises(ValueError, match="has no model to compress"):
        variants.prepare_variants("forward", ("magnitude-2:4",), tmp_path, 128)


def test_calibration_views_walk_the_reference_path_with_their_history():
    observations = variants.calibration_observations(1, 32, views_per_episode=3)
    assert [len(o.frames) for o in observations] == [1, 2, 3]
    assert observations[2].frames[:2] == observations[1].frames  # history is the views before
    assert not np.array_equal(observations[2].current_frame, observations[0].current_frame)
