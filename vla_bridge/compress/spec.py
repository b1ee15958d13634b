"""Variant spec strings <-> typed configs.

A variant is named on the command line by a short string; everything downstream works on the typed
`VariantConfig`, so the grammar lives here only::

    dense
    svd-RANK[:DTYPE][@SELECTION]
    QUANT[@SELECTION][+CORRECTION]
    PRUNER-PATTERN[@SELECTION][+QUANT][+CORRECTION]

    PRUNER     magnitude | wanda | sparsegpt
    PATTERN    N:M (N kept of every M consecutive inputs, e.g. 2:4, 4:8) | RATIO (unstructured, 0 < r < 1)
    QUANT      [gptq-]int8 | [gptq-]int4-gGROUP: int8 is symmetric with one scale per output channel;
               int4 has a scale and an integer zero point per GROUP consecutive inputs of a row (GROUP
               divides each selected layer's input width). Plain: round to nearest; gptq-: GPTQ's
               error-compensating rounding, calibrated as Wanda is. After a pruner the pruned zeros stay
               exact zeros; a correction after it is fitted to what pruning and quantization left
    SELECTION  TARGET[:FRACTION[:RULE]]   RULE last|first|even
    TARGET     PRESET | FAMILY.PRESET | {GLOB[|GLOB...]}
    PRESET     full|language|vision|projector (the last three resolved per model family, families.py)
    FAMILY     a row of vla_bridge.compress.families.FAMILIES, overriding detection
    GLOB       fnmatch pattern on full module names (case kept), replacing the preset
    CORRECTION gluestick-RANK | eora-RANK | gluestick-budget-RANK | eora-budget-RANK, then [:DTYPE]
    DTYPE      native | fp16 | bf16 | fp32 | int8
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from vla_bridge.compress.families import FAMILY_NAMES

PrunerName = Literal["magnitude", "wanda", "sparsegpt"]
CorrectionName = Literal["gluestick", "eora", "svd"]
FactorDtype = Literal["native", "fp16", "bf16", "fp32", "int8"]
BlockRule = Literal["last", "first", "even"]

PRUNERS: tuple[str, ...] = ("magnitude", "wanda", "sparsegpt")
PRESETS: tuple[str, ...] = ("full", "language", "vision", "projector")
FACTOR_DTYPES: tuple[str, ...] = ("native", "fp16", "bf16", "fp32", "int8")
BLOCK_RULES: tuple[str, ...] = ("last", "first", "even")
QuantMethod = Literal["rtn", "gptq"]
QUANT_BITS: tuple[int, ...] = (8, 4)


class SpecError(ValueError):
    """A variant spec string (or config) that cannot be used; the message names the bad part."""


@dataclass(frozen=True)
class SparsityPattern:
    """N:M (keep `n` of every `m` consecutive inputs of a row) or unstructured (`ratio` of a row zeroed)."""

    n: int | None = None
    m: int | None = None
    ratio: float | None = None

    def __post_init__(self) -> None:
        if self.ratio is None:
            if self.n is None or self.m is None or not 0 < self.n < self.m:
                raise SpecError(f"N:M pattern needs 0 < N < M, got {self.n}:{self.m}")
        elif self.n is not None or self.m is not None or not 0.0 < self.ratio < 1.0:
            raise SpecError(f"unstructured sparsity ratio must be in (0, 1) alone, got {self.ratio}")

    @property
    def is_nm(self) -> bool:
        return self.ratio is None

    @property
    def density(self) -> float:
        """Fraction of weights kept."""
        return self.n / self.m if self.is_nm else 1.0 - self.ratio

    def to_spec(self) -> str:
        return f"{self.n}:{self.m}" if self.is_nm else f"{self.ratio:g}"


TWO_FOUR = SparsityPattern(n=2, m=4)


@dataclass(frozen=True)
class PruneConfig:
    method: PrunerName
    pattern: SparsityPattern


@dataclass(frozen=True)
class QuantConfig:
    """Weight quantization: `bits` 8 (per output channel, symmetric) or 4 (per `group_size` inputs)."""

    method: QuantMethod
    bits: int
    group_size: int | None = None

    def __post_init__(self) -> None:
        if self.method not in ("rtn", "gptq"):
            raise SpecError(f"quantizer {self.method!r} not one of rtn, gptq")
        if self.bits not in QUANT_BITS:
            raise SpecError(f"unknown bit width {self.bits}: one of {', '.join(map(str, QUANT_BITS))}")
        if self.bits == 8 and self.group_size is not None:
            raise SpecError("int8 has one scale per output channel: it takes no group size")
        if self.bits == 4 and (self.group_size is None or self.group_size < 1):
            raise SpecError("int4 needs a positive group size, e.g. int4-g128")

    @property
    def needs_hessian(self) -> bool:
        return self.method == "gptq"

    def to_spec(self) -> str:
        text = "gptq-" if self.method == "gptq" else ""
        text += f"int{self.bits}"
        return text if self.group_size is None else f"{text}-g{self.group_size}"


@dataclass(frozen=True)
class CorrectionConfig:
    """Low-rank correction. `budget=True`: per-layer ranks whose total cost equals uniform `rank`."""

    method: CorrectionName
    rank: int
    budget: bool = False
    factor_dtype: FactorDtype = "native"

    def __post_init__(self) -> None:
        if self.rank < 1:
            raise SpecError(f"rank must be >= 1, got {self.rank}")
        if self.factor_dtype not in FACTOR_DTYPES:
            raise SpecError(f"factor dtype {self.factor_dtype!r} not one of {', '.join(FACTOR_DTYPES)}")

    @property
    def needs_covariance(self) -> bool:
        return self.method == "eora"


#: characters a module pattern cannot hold: the spec grammar's own, and the CLI's variant separator
PATTERN_FORBIDDEN = "{}|+@:, "


@dataclass(frozen=True)
class SelectionConfig:
    """Which linears: a preset (of a named `family`, or the detected one) or explicit `patterns`, and for
    the memory-matched baseline the fraction of blocks touched.

    `fraction < 1` keeps whole blocks (the entries of each nn.ModuleList of blocks) dense; `rule` says
    which are compressed: `last` (the deepest, default: early blocks are the most sensitive), `first`, or
    `even` (evenly spaced).
    """

    preset: str = "full"
    fraction: float = 1.0
    rule: BlockRule = "last"
    family: str | None = None
    patterns: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise SpecError(f"selection preset {self.preset!r} not one of {', '.join(PRESETS)}")
        if not 0.0 < self.fraction <= 1.0:
            raise SpecError(f"selection fraction must be in (0, 1], got {self.fraction}")
        if self.rule not in BLOCK_RULES:
            raise SpecError(f"block rule {self.rule!r} not one of {', '.join(BLOCK_RULES)}")
        if self.family is not None:
            if self.family not in FAMILY_NAMES:
                raise SpecError(f"model family {self.family!r} not one of {', '.join(FAMILY_NAMES)}")
            if self.preset == "full":
                raise SpecError("a model family applies to language, vision or projector, not full")
        bad = [p for p in self.patterns if not p or set(p) & set(PATTERN_FORBIDDEN)]
        if bad:
            raise SpecError(f"bad module patterns {bad}: non-empty, without any of {PATTERN_FORBIDDEN!r}")
        if self.patterns and (self.preset != "full" or self.family is not None):
            raise SpecError("module patterns replace the preset: give patterns or a preset, not both")

    def to_spec(self) -> str:
        if self.patterns:
            text = "{" + "|".join(self.patterns) + "}"
        else:
            text = self.preset if self.family is None else f"{self.family}.{self.preset}"
        if self.fraction < 1.0 or self.rule != "last":
            text += f":{self.fraction:g}"
        if self.rule != "last":
            text += f":{self.rule}"
        return text


@dataclass(frozen=True)
class VariantConfig:
    """A whole compressed variant; no pruner, quantizer or correction is the dense model."""

    prune: PruneConfig | None = None
    correction: CorrectionConfig | None = None
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    quant: QuantConfig | None = None

    def __post_init__(self) -> None:
        corr = self.correction
        if corr is not None and corr.method == "svd" and (self.prune or self.quant) is not None:
            raise SpecError("svd replaces the weight by low-rank factors; it takes no pruner or quantizer")
        if corr is not None and corr.method != "svd" and self.prune is None and self.quant is None:
            raise SpecError(
                f"{corr.method} corrects a pruned or quantized weight: a pruner or quantizer comes before '+'"
            )

    @property
    def is_dense(self) -> bool:
        return self.prune is None and self.correction is None and self.quant is None

    def to_spec(self) -> str:
        if self.is_dense:
            return "dense"
        sel = "" if self.selection == SelectionConfig() else f"@{self.selection.to_spec()}"
        corr = self.correction
        if self.prune is None and self.quant is None:
            return f"svd-{corr.rank}{_dtype_suffix(corr.factor_dtype)}{sel}"
        if self.prune is None:
            text = f"{self.quant.to_spec()}{sel}"
        else:
            text = f"{self.prune.method}-{self.prune.pattern.to_spec()}{sel}"
            if self.quant is not None:
                text += f"+{self.quant.to_spec()}"
        if corr is not None:
            budget = "budget-" if corr.budget else ""
            text += f"+{corr.method}-{budget}{corr.rank}{_dtype_suffix(corr.factor_dtype)}"
        return text


def _dtype_suffix(dtype: str) -> str:
    return "" if dtype == "native" else f":{dtype}"


_INT = re.compile(r"[0-9]+")


def _parse_int(text: str, what: str, spec: str) -> int:
    if not _INT.fullmatch(text):
        raise SpecError(f"bad {what} {text!r} in variant spec {spec!r}: expected a positive integer")
    return int(text)


def parse_pattern(text: str, spec: str = "") -> SparsityPattern:
    """`N:M` or an unstructured ratio; `spec` is the whole string, for the error message."""
    spec = spec or text
    try:
        if ":" in text:
            n_text, m_text = text.split(":", 1)
            return SparsityPattern(
                n=_parse_int(n_text, "N of N:M", spec), m=_parse_int(m_text, "M of N:M", spec)
            )
        return SparsityPattern(ratio=float(text))
    except ValueError as exc:
        raise SpecError(f"bad sparsity pattern {text!r} in variant spec {spec!r}: {exc}") from None


def _parse_target(text: str, spec: str) -> tuple[dict, str]:
    """SelectionConfig fields of the TARGET at the start of `text`, and the rest (`:FRACTION...`)."""
    if text.startswith("{"):
        body, close, rest = text[1:].partition("}")
        if not close:
            raise SpecError(f"bad selection {text!r} in variant spec {spec!r}: '{{' without '}}'")
        return {"patterns": tuple(body.split("|"))}, rest
    target, colon, rest = text.partition(":")
    family, dot, preset = target.rpartition(".")
    fields = {"preset": preset.lower()}
    if dot:
        fields["family"] = family.lower()
    return fields, colon + rest


def _parse_selection(text: str, spec: str) -> SelectionConfig:
    fields, rest = _parse_target(text, spec)
    if rest and not rest.startswith(":"):
        raise SpecError(f"bad selection {text!r} in variant spec {spec!r}: expected ':' after the target")
    parts = rest[1:].split(":") if rest else []
    if len(parts) > 2:
        raise SpecError(f"bad selection {text!r} in variant spec {spec!r}: expected TARGET[:FRACTION[:RULE]]")
    try:
        fraction = float(parts[0]) if parts else 1.0
    except ValueError:
        raise SpecError(f"bad selection fraction {parts[0]!r} in variant spec {spec!r}") from None
    try:
        return SelectionConfig(fraction=fraction, rule=parts[1] if len(parts) > 1 else "last", **fields)
    except SpecError as exc:
        raise SpecError(f"bad selection {text!r} in variant spec {spec!r}: {exc}") from None


def _split_dtype(text: str, spec: str) -> tuple[str, FactorDtype]:
    head, _, dtype = text.partition(":")
    dtype = dtype or "native"
    if dtype not in FACTOR_DTYPES:
        raise SpecError(
            f"bad factor dtype {dtype!r} in variant spec {spec!r}: one of {', '.join(FACTOR_DTYPES)}"
        )
    return head, dtype


_CORRECTION = re.compile(r"(gluestick|eora)-(budget-)?(.+)")
_QUANT = re.compile(r"(gptq-)?int([0-9]*)(?:-g(.*))?")


def _is_quant(text: str) -> bool:
    return text.startswith(("int", "gptq-"))


def _parse_quant(text: str, spec: str) -> QuantConfig:
    match = _QUANT.fullmatch(text)
    if match is None or not match.group(2):
        raise SpecError(
            f"bad quantizer {text!r} in variant spec {spec!r}: expected [gptq-]int8 or [gptq-]int4-gGROUP"
        )
    bits = _parse_int(match.group(2), "bit width", spec)
    group = None if match.group(3) is None else _parse_int(match.group(3), "group size", spec)
    try:
        return QuantConfig("gptq" if match.group(1) else "rtn", bits, group)
    except SpecError as exc:
        raise SpecError(f"bad quantizer {text!r} in variant spec {spec!r}: {exc}") from None


def _parse_steps(parts: list[str], spec: str) -> tuple[QuantConfig | None, CorrectionConfig | None]:
    """The '+' steps after the head: at most one quantizer, then at most one correction."""
    quant = correction = None
    for part in parts:
        if not part:
            raise SpecError(f"variant spec {spec!r} has an empty step between '+' signs")
        if _is_quant(part):
            if quant is not None:
                raise SpecError(
                    f"variant spec {spec!r} quantizes twice ({quant.to_spec()}, then {part}): one quantizer"
                )
            if correction is not None:
                raise SpecError(f"variant spec {spec!r}: the quantizer {part!r} comes before the correction")
            quant = _parse_quant(part, spec)
        elif correction is not None:
            raise SpecError(f"variant spec {spec!r} has two corrections: one at most")
        else:
            correction = _parse_correction(part, spec)
    return quant, correction


def _parse_correction(text: str, spec: str) -> CorrectionConfig:
    head, dtype = _split_dtype(text, spec)
    match = _CORRECTION.fullmatch(head)
    if match is None:
        raise SpecError(
            f"bad correction {text!r} in variant spec {spec!r}: expected gluestick-R, eora-R, "
            "gluestick-budget-R or eora-budget-R, optionally :DTYPE"
        )
    rank = _parse_int(match.group(3), "rank", spec)
    try:
        return CorrectionConfig(match.group(1), rank, budget=match.group(2) is not None, factor_dtype=dtype)
    except SpecError as exc:
        raise SpecError(f"bad correction {text!r} in variant spec {spec!r}: {exc}") from None


def _lower_outside_braces(text: str) -> str:
    """Spec words are case-insensitive; module patterns in braces keep their case."""
    return "".join(p if p.startswith("{") else p.lower() for p in re.split(r"(\{[^}]*\}?)", text))


def parse_variant(spec: str) -> VariantConfig:
    """Parse a variant spec string; `SpecError` names the part that is wrong."""
    text = _lower_outside_braces(spec.strip())
    if not text:
        raise SpecError("empty variant spec")
    if text == "dense":
        return VariantConfig()
    head, *steps = text.split("+")
    if steps and not steps[-1]:
        raise SpecError(f"variant spec {spec!r} ends with '+': a quantizer or correction must follow")
    method_text, at, sel_text = head.partition("@")
    if at and not sel_text:
        raise SpecError(f"variant spec {spec!r} has '@' without a selection")
    selection = _parse_selection(sel_text, spec) if at else SelectionConfig()
    if _is_quant(method_text):
        head_quant = _parse_quant(method_text, spec)
        quant, correction = _parse_steps(steps, spec)
        if quant is not None:
            raise SpecError(
                f"variant spec {spec!r} quantizes twice ({head_quant.to_spec()}, then {quant.to_spec()}): "
                "one quantizer"
            )
        return _variant(spec, quant=head_quant, correction=correction, selection=selection)
    method, dash, arg = method_text.partition("-")
    if not dash or not arg:
        raise SpecError(f"bad method {method_text!r} in variant spec {spec!r}: expected METHOD-ARGUMENT")
    if method == "svd":
        if steps:
            raise SpecError(f"variant spec {spec!r}: svd takes no '+' correction")
        rank_text, dtype = _split_dtype(arg, spec)
        correction = CorrectionConfig("svd", _parse_int(rank_text, "rank", spec), factor_dtype=dtype)
        return VariantConfig(correction=correction, selection=selection)
    if method not in PRUNERS:
        raise SpecError(
            f"unknown method {method!r} in variant spec {spec!r}: one of dense, svd, int8, int4, gptq, "
            f"{', '.join(PRUNERS)}"
        )
    prune = PruneConfig(method, parse_pattern(arg, spec))
    quant, correction = _parse_steps(steps, spec)
    return _variant(spec, prune=prune, quant=quant, correction=correction, selection=selection)


def _variant(spec: str, **fields) -> VariantConfig:
    try:
        return VariantConfig(**fields)
    except SpecError as exc:
        raise SpecError(f"variant spec {spec!r}: {exc}") from None
