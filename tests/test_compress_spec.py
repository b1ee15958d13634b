"""Variant spec strings: every documented form round-trips; bad strings name their bad part."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from vla_bridge.compress.spec import (
    CorrectionConfig,
    QuantConfig,
    SelectionConfig,
    SparsityPattern,
    SpecError,
    parse_variant,
)

EXAMPLES = [
    "dense",
    "magnitude-2:4",
    "wanda-2:4@language",
    "wanda-2:4@language:0.75",
    "wanda-2:4@language:0.8125:first",
    "wanda-4:8",
    "wanda-0.5",
    "sparsegpt-2:4",
    "wanda-2:4+gluestick-64",
    "wanda-2:4+eora-64",
    "wanda-2:4+eora-budget-64",
    "wanda-2:4+gluestick-64:int8",
    "wanda-2:4@vision+gluestick-budget-16:bf16",
    "svd-128",
    "svd-128:fp16@language",
    "int8",
    "int4-g128",
    "gptq-int4-g128",
    "int8@language",
    "wanda-2:4+int8",
    "wanda-2:4+int8+gluestick-48",
    "wanda-2:4@vision+gptq-int4-g64+gluestick-16:int8",
    "int4-g128+eora-16",
]


@pytest.mark.parametrize("spec", EXAMPLES)
def test_spec_round_trips(spec):
    assert parse_variant(spec).to_spec() == spec


def test_quantizer_fields():
    cfg = parse_variant("wanda-2:4@language+gptq-int4-g128+gluestick-48")
    assert cfg.quant == QuantConfig("gptq", 4, 128) and cfg.quant.needs_hessian
    assert cfg.prune.method == "wanda" and cfg.correction.rank == 48
    assert cfg.selection == SelectionConfig("language")
    assert parse_variant("int8").quant == QuantConfig("rtn", 8) and not parse_variant("int8").is_dense


def test_spec_fields():
    cfg = parse_variant("wanda-2:4@language:0.75+eora-budget-64:int8")
    assert cfg.prune.method == "wanda"
    assert cfg.prune.pattern == SparsityPattern(n=2, m=4)
    assert cfg.selection == SelectionConfig("language", 0.75, "last")
    assert cfg.correction == CorrectionConfig("eora", 64, budget=True, factor_dtype="int8")
    assert parse_variant("wanda-0.5").prune.pattern.density == pytest.approx(0.5)
    assert parse_variant("dense").is_dense
    svd = parse_variant("svd-128")
    assert svd.prune is None and svd.correction.method == "svd" and svd.correction.rank == 128


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("", "empty"),
        ("wanda", "'wanda'"),
        ("prune-2:4", "'prune'"),
        ("wanda-4:2", "'4:2'"),
        ("wanda-2:x", "'x'"),
        ("wanda-1.5", "'1.5'"),
        ("wanda-2:4@kitchen", "'kitchen'"),
        ("wanda-2:4@language:1.5", "language:1.5"),
        ("wanda-2:4@language:0.75:middle", "middle"),
        ("wanda-2:4+glue-64", "'glue-64'"),
        ("wanda-2:4+gluestick-0", "gluestick-0"),
        ("wanda-2:4+gluestick-64:int4", "'int4'"),
        ("wanda-2:4+", "ends with '+'"),
        ("svd-abc", "'abc'"),
        ("svd-64+gluestick-8", "svd takes no"),
        ("int3", "unknown bit width 3"),
        ("wanda-2:4+int16", "unknown bit width 16"),
        ("int4", "int4 needs a positive group size"),
        ("int8-g128", "int8 has one scale per output channel"),
        ("int4-gx", "'x'"),
        ("wanda-2:4+int8+int4-g128", "int8, then int4-g128"),
        ("int8@language+int8", "quantizes twice"),
        ("wanda-2:4+gluestick-8+int8", "'int8' comes before the correction"),
        ("wanda-2:4+gluestick-8+eora-8", "two corrections"),
        ("wanda-2:4++int8", "empty step"),
    ],
)
def test_bad_specs_name_the_bad_part(spec, named):
    with pytest.raises(SpecError, match=named.replace("+", r"\+").replace(".", r"\.")):
        parse_variant(spec)


def test_reading_a_spec_imports_neither_torch_nor_triton():
    """A report drawn after a run's episodes (a GL context open) reads specs: Triton loaded then crashes."""
    code = (
        "import sys; from vla_bridge.compress import parse_variant; parse_variant('wanda-2:4+gluestick-16'); "
        "loaded = {'torch', 'triton'} & set(sys.modules); assert not loaded, loaded"
    )
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1], env=env)
