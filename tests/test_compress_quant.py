"""Quantized variants: the kernels against a dequantized reference, exact zeros after pruning, GPTQ,
the variant file's round trip and its refusals, measured bytes."""

import copy
import json

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from vla_bridge.compress import (
    CompressedLinear,
    VariantFileError,
    compress_,
    load_variant,
    memory_report,
    save_variant,
)
from vla_bridge.compress.kernels import triton_available
from vla_bridge.compress.prune import check_nm
from vla_bridge.compress.quant_kernels import QuantWeight
from vla_bridge.compress.quantize import (
    pack_nibbles,
    quantize_gptq,
    quantize_rtn,
    unpack_nibbles,
)
from vla_bridge.compress.spec import QuantConfig

INT8 = QuantConfig("rtn", 8)
INT4 = QuantConfig("rtn", 4, 32)
CPU = torch.device("cpu")


def _weight(d_out=32, d_in=128, seed=0):
    return torch.randn(d_out, d_in, generator=torch.Generator().manual_seed(seed)) * 0.05


def _linears(d_in=128, hidden=64, d_out=32):
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, d_out))


def _batches(d_in=128, n=4):
    gen = torch.Generator().manual_seed(1)
    return [torch.randn(8, d_in, generator=gen) for _ in range(n)]


def _forward(model, batch):
    return model(batch)


def _layers(model):
    return [m for m in model.modules() if isinstance(m, CompressedLinear)]


@pytest.mark.parametrize(
    ("config", "d_out", "dtype", "kernel"),
    [
        (INT8, 32, torch.bfloat16, "int8pack"),
        (INT4, 32, torch.bfloat16, "int4pack"),
        (INT4, 32, torch.float16, "int4pack"),
        (INT4, 24, torch.bfloat16, "unpacked"),  # the int4 kernel takes multiples of 16 outputs
        (INT8, 32, torch.float32, "unpacked"),
        (INT4, 32, torch.float32, "unpacked"),
    ],
)
def test_kernels_match_the_dequantized_weight(config, d_out, dtype, kernel):
    qw = quantize_rtn(_weight(d_out), config)
    held = QuantWeight(qw, dtype, CPU)
    assert held.kernel == kernel
    x = torch.randn(5, 128, dtype=dtype)
    reference = F.linear(x.float(), qw.dequantize(dtype).float())
    tol = 1e-5 if dtype == torch.float32 else 2e-2
    torch.testing.assert_close(held(x).float(), reference, atol=tol, rtol=tol)


def test_the_int4_kernel_form_gives_back_its_codes_scales_and_zero_points():
    qw = quantize_rtn(_weight(), INT4)
    held = QuantWeight(qw, torch.bfloat16, CPU)
    assert held.kernel == "int4pack"
    back = held.quantized()
    assert torch.equal(back.codes, qw.codes) and torch.equal(back.zero, qw.zero)
    torch.testing.assert_close(back.scale, qw.scale.to(torch.bfloat16))
    assert torch.equal(unpack_nibbles(pack_nibbles(qw.codes)), qw.codes)


def test_a_move_to_another_dtype_forms_the_weight_again_for_its_kernel():
    qw = quantize_rtn(_weight(), INT4)
    layer = nn.Sequential(nn.Identity())
    layer.append(QuantWeight(qw, torch.bfloat16, CPU))
    held = layer[1]
    assert held.kernel == "int4pack"
    layer.float()
    assert held.kernel == "unpacked" and held.scale.dtype == torch.float32
    layer.to(torch.bfloat16)
    assert held.kernel == "int4pack"
    back = held.quantized()
    assert torch.equal(back.codes, qw.codes) and torch.equal(back.zero, qw.zero)


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@CUDA
@pytest.mark.parametrize(
    ("config", "dtype"), [(INT8, torch.bfloat16), (INT8, torch.float16), (INT4, torch.bfloat16)]
)
def test_cuda_kernels_match_the_dequantized_weight(config, dtype):
    cuda = torch.device("cuda")
    qw = quantize_rtn(_weight(d_out=256, d_in=512), config)
    held = QuantWeight(qw, dtype, cuda)
    int8 = "int8triton" if triton_available(cuda) else "unpacked"  # module docstring: why
    assert held.kernel == (int8 if config.bits == 8 else "int4pack")
    bias = torch.randn(256, dtype=dtype, device=cuda)
    for tokens in (1, 4, 16, 64):  # int8triton: the Triton kernel up to 16 tokens, dequantized above
        x = torch.randn(tokens, 512, dtype=dtype, device=cuda)
        reference = F.linear(x.float(), qw.dequantize(dtype).float().to(cuda), bias.float())
        torch.testing.assert_close(held(x, bias).float(), reference, atol=2e-2, rtol=2e-2)
    back = held.quantized()
    assert torch.equal(back.codes.cpu(), qw.codes)


@CUDA
def test_a_cpu_int4_weight_moved_to_cuda_runs_in_the_cuda_kernel():
    qw = quantize_rtn(_weight(d_out=256, d_in=512), INT4)
    held = QuantWeight(qw, torch.bfloat16, CPU).cuda()
    assert held.kernel == "int4pack" and held.codes.is_cuda
    x = torch.randn(3, 512, dtype=torch.bfloat16)
    torch.testing.assert_close(
        held(x.cuda()).float().cpu(), F.linear(x.float(), qw.dequantize().float()), atol=2e-2, rtol=2e-2
    )


def test_rounding_error_stays_within_half_a_step():
    w = _weight()
    for config in (INT8, INT4):
        qw = quantize_rtn(w, config)
        step = qw.scale if config.bits == 8 else qw.scale.repeat_interleave(config.group_size, 1)
        step = step[:, None] if config.bits == 8 else step
        assert bool(((qw.dequantize() - w).abs() <= step / 2 + 1e-7).all())


def test_pruned_zeros_stay_exact_zeros_in_every_quantizer():
    model = _linears()
    for variant in ("magnitude-2:4+int8", "magnitude-2:4+int4-g32", "wanda-2:4+gptq-int4-g32"):
        m = copy.deepcopy(model)
        compress_(m, variant, calibration=_batches(), forward=_forward)
        for layer in _layers(m):
            assert layer.quant is not None and check_nm(layer.dense_weight(), 2, 4), variant


def test_gptq_lowers_the_output_error_of_rounding_to_nearest():
    w = _weight(d_in=128)
    x = torch.randn(512, 128) @ torch.randn(128, 128) * 0.3  # correlated inputs, where GPTQ helps
    hessian = x.T @ x
    config = QuantConfig("gptq", 4, 32)
    errors = {}
    for name, qw in (("rtn", quantize_rtn(w, config)), ("gptq", quantize_gptq(w, hessian, config))):
        errors[name] = torch.linalg.matrix_norm(x @ (qw.dequantize() - w).T).item()
    assert errors["gptq"] < 0.8 * errors["rtn"], errors


def test_a_correction_absorbs_what_pruning_and_quantization_left():
    model = _linears()
    x = torch.cat(_batches())
    reference = model(x)
    outputs = {}
    for variant in ("wanda-2:4+int8", "wanda-2:4+int8+gluestick-16"):
        m = copy.deepcopy(model)
        report = compress_(m, variant, calibration=_batches(), forward=_forward)
        outputs[variant] = F.cosine_similarity(m(x).flatten(), reference.flatten(), 0).item()
        errors = [r.relative_weight_error for r in report.layers]
        outputs[f"{variant} error"] = max(errors)
    assert outputs["wanda-2:4+int8+gluestick-16"] > outputs["wanda-2:4+int8"]
    assert outputs["wanda-2:4+int8+gluestick-16 error"] < outputs["wanda-2:4+int8 error"]


def test_memory_counts_the_codes_and_scales_as_held():
    model = _linears()
    compress_(model, "int8")
    first = _layers(model)[0]
    held = first.quant.codes.numel() + first.quant.scale.numel() * 4 + first.bias.numel() * 4
    assert first.quant.codes.dtype == torch.int8
    report = memory_report(model)
    second = _layers(model)[1]
    expected = held + second.quant.codes.numel() + second.quant.scale.numel() * 4 + second.bias.numel() * 4
    assert report.linear_weight_bytes == expected
    int4 = copy.deepcopy(_linears())
    compress_(int4, "int4-g32")
    assert memory_report(int4).linear_weight_bytes < report.linear_weight_bytes


def test_a_group_that_does_not_divide_a_layer_is_refused_naming_variant_and_layer():
    with pytest.raises(
        ValueError, match=r"variant 'int4-g48', layer 0: group size 48 does not divide .* 128"
    ):
        compress_(_linears(), "int4-g48")


def test_gptq_without_calibration_is_refused():
    with pytest.raises(ValueError, match="needs calibration inputs"):
        compress_(_linears(), "gptq-int4-g32")


@pytest.mark.parametrize(
    "variant", ["int8", "int4-g32", "wanda-2:4+gptq-int4-g32", "wanda-2:4+int8+gluestick-8:int8"]
)
def test_variant_files_round_trip_exactly(tmp_path, variant):
    base = _linears().to(torch.bfloat16)
    model = copy.deepcopy(base)
    batches = [b.to(torch.bfloat16) for b in _batches()]
    report = compress_(model, variant, calibration=batches, forward=_forward)
    saved = save_variant(model, tmp_path / "v", report)
    loaded = copy.deepcopy(base)
    load_variant(loaded, saved.tensors_path)
    x = batches[0]
    assert torch.equal(loaded(x), model(x))
    assert [m.kernel for m in _layers(loaded)] == [m.kernel for m in _layers(model)]
    assert memory_report(loaded).total_bytes == memory_report(model).total_bytes


def test_a_two_four_int4_file_is_smaller_than_the_two_four_file(tmp_path):
    sizes = {}
    for variant in ("magnitude-2:4", "magnitude-2:4+int4-g32"):
        model = _linears(d_in=256).to(torch.bfloat16)
        saved = save_variant(model, tmp_path / variant.replace(":", "_"), compress_(model, variant))
        sizes[variant] = saved.tensors_path.stat().st_size
    assert sizes["magnitude-2:4+int4-g32"] < sizes["magnitude-2:4"], sizes


def test_a_tampered_quantized_file_is_refused_naming_layer_and_field(tmp_path):
    base = _linears()
    model = copy.deepcopy(base)
    saved = save_variant(model, tmp_path / "v", compress_(model, "int4-g32"))
    card = json.loads(saved.card_path.read_text())
    card["layers"]["0"]["quant"] = "int8"
    saved.card_path.write_text(json.dumps(card))
    with pytest.raises(
        VariantFileError, match=r"layer '0': field 'quant' is 'int8', the variant has 'int4-g32'"
    ):
        load_variant(copy.deepcopy(base), saved.tensors_path)
    card["layers"]["0"]["quant"] = "int4-g32"
    del card["layers"]["0"]["fields"]["qzero"]
    saved.card_path.write_text(json.dumps(card))
    target = copy.deepcopy(base)
    with pytest.raises(VariantFileError, match=r"layer '0': field 'qzero' is in the file, not in the card"):
        load_variant(target, saved.tensors_path)
    assert not _layers(target), "nothing installed"
