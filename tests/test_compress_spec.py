"""Variant spec strings: every documented form round-trips; bad strings name their bad part."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from vla_bridge.compress.spec import (
    CorrectionConfig,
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
]


@pytest.mark.parametrize("spec", EXAMPLES)
def test_spec_round_trips(spec):
    assert parse_variant(spec).to_spec() == spec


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
