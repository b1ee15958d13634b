"""Quantized variants of the reference VLA: the output cosine to dense, and an int8 navigator's episode."""

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from navsim.engine.episode import LoopConfig
from navsim.run.runner import run_eval
from navsim.run.spec import EvalSpec
from navsim.run.variants import load_navigator, model_of, prepare_variants
from vla_bridge import make_navigator
from vla_bridge.compress import CompressedLinear, compress_
from vla_bridge.observation import Observation

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference():
    navigator = make_navigator("reference")
    try:
        model, encode = model_of(navigator, "reference")
        rng = np.random.default_rng(0)

        def observation(i):
            frames = tuple(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2))
            return Observation(frames, f"walk past the sofa to door {i} and stop", 0.0)

        calibration = [encode(observation(i)) for i in range(4)]
        probes = [encode(observation(100 + i)) for i in range(2)]
        yield model, calibration, probes
    finally:
        navigator.close()


@torch.no_grad()
def _cosine(model, dense, probes) -> float:
    out = torch.cat([model(**b).logits.float().flatten() for b in probes])
    ref = torch.cat([dense(**b).logits.float().flatten() for b in probes])
    return F.cosine_similarity(out, ref, 0).item()


def test_int8_keeps_the_output_and_gluestick_recovers_what_2_4_and_int8_lose(reference):
    dense, calibration, probes = reference
    cosine = {}
    for variant in ("int8", "wanda-2:4+int8", "wanda-2:4+int8+gluestick-48"):
        model = copy.deepcopy(dense)
        compress_(model, variant, calibration=calibration)
        cosine[variant] = _cosine(model, dense, probes)
    assert cosine["int8"] > 0.99, cosine
    assert cosine["wanda-2:4+int8+gluestick-48"] > cosine["wanda-2:4+int8"], cosine


def test_int8_in_bfloat16_runs_the_int8_kernel_within_a_hundredth_of_dense(reference):
    dense, calibration, probes = reference
    dense = copy.deepcopy(dense).to(torch.bfloat16)
    probes = [{k: v.to(torch.bfloat16) if v.is_floating_point() else v for k, v in b.items()} for b in probes]
    model = copy.deepcopy(dense)
    compress_(model, "int8")
    kernels = {m.kernel for m in model.modules() if isinstance(m, CompressedLinear)}
    assert kernels == {"int8pack"}
    assert _cosine(model, dense, probes) > 0.99


def test_an_int8_reference_navigator_runs_an_episode(tmp_path):
    frame_size_px = EvalSpec(navigator="reference").frame_size_px
    weights = prepare_variants("reference", ("int8",), tmp_path / "cache", frame_size_px)
    navigator = load_navigator("reference", weights["int8"])
    try:
        layers = [m for m in model_of(navigator, "reference")[0].modules() if isinstance(m, CompressedLinear)]
        assert layers and all(m.quant is not None and m.quant.codes.dtype == torch.int8 for m in layers)
    finally:
        navigator.close()
    spec = EvalSpec(
        navigator="reference", variants=("int8",), episodes=1, rerun="off",
        loop=LoopConfig(max_steps=50), out=str(tmp_path / "run"),
    )  # fmt: skip
    summary = run_eval(spec)
    assert summary.errors == 0 and summary.ran == 1
