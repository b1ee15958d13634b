"""Save and load a compressed variant: `NAME.safetensors` (tensors) + `NAME.json` (the card). No pickle.

The file holds only the compressed linears (W_p, bias, A, B, int8 scales); everything else comes from
the base model it is loaded onto. A 2:4 W_p is stored as its kept values plus their 2-bit positions
(`kernels.pack_two_four`: 0.5625 of its 16-bit dense bytes, as in memory) where its input width allows
(a multiple of 32), else dense. A quantized W_p (pruned or not) is stored as `qweight` (int8 codes, or int4
codes two to a byte, `quantize.pack_nibbles`), `qscale` (the scales as the model holds them) and, for
int4, `qzero` (uint8 zero points). The card records each tensor's shape, dtype and sha256.

Loading proves the file before it touches the model: the base's fingerprint, the whole card (fields,
patterns, the variant string against the layers), and every tensor (names, shapes, dtypes, digests,
finite values, sparsity); then it builds every replacement and installs them all, or, on any problem,
none. Every refusal is a VariantFileError naming the file, the layer and the field, all problems at once.
Files of the earlier formats (/1: dense W_p, no digests; /2: no quantized weights) are still read.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from vla_bridge.compress.apply import CompressionReport
from vla_bridge.compress.fingerprint import model_fingerprint
from vla_bridge.compress.kernels import SLOTS_PER_WORD, pack_two_four, unpack_two_four
from vla_bridge.compress.memory import memory_report
from vla_bridge.compress.modules import (
    FLOAT_FACTOR_DTYPES,
    SPARSE_KERNEL_DTYPES,
    CompressedLinear,
    sparse_kernel_available,
)
from vla_bridge.compress.prune import check_nm
from vla_bridge.compress.quantize import INT4_MAX, QuantizedWeight, pack_nibbles, unpack_nibbles
from vla_bridge.compress.spec import (
    TWO_FOUR,
    QuantConfig,
    SpecError,
    VariantConfig,
    parse_pattern,
    parse_variant,
)

CARD_FORMAT = "legnav-compressed-variant/3"
#: formats this module reads: /1 stored W_p dense and no digests, /2 no quantized weights
READ_FORMATS = ("legnav-compressed-variant/1", "legnav-compressed-variant/2", CARD_FORMAT)
#: a 2:4 W_p is stored as `values` + `meta` (pack_two_four) or as a dense `weight`; a quantized one as
#: `qweight` + `qscale` (+ `qzero` for int4)
TENSOR_FIELDS = ("weight", "values", "meta", "qweight", "qscale", "qzero", "bias", "a", "b", "scale")
QUANT_FIELDS = ("qweight", "qscale", "qzero")
#: inputs one int32 word of 2:4 positions covers (the packed form needs a multiple of it)
PACK_INPUTS = 2 * SLOTS_PER_WORD
FACTOR_DTYPE_NAMES = ("none", "int8", *FLOAT_FACTOR_DTYPES)


class VariantFileError(ValueError):
    """A saved variant that does not fit the model it is loaded onto (or is malformed)."""


@dataclass(frozen=True)
class SavedVariant:
    tensors_path: Path
    card_path: Path
    card: dict[str, Any]


def card_path_for(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def tensor_sha256(t: torch.Tensor) -> str:
    """sha256 of the tensor's bytes in row-major order (what safetensors stores)."""
    flat = t.detach().contiguous().cpu().reshape(-1)
    return hashlib.sha256(flat.view(torch.uint8).numpy().tobytes()).hexdigest()


def _stores_packed(module: CompressedLinear, weight: torch.Tensor | None) -> bool:
    return weight is not None and module.pattern == TWO_FOUR and module.in_features % PACK_INPUTS == 0


def _quant_storage(config: QuantConfig | None) -> str | None:
    """A layer's quantized storage as the card names it (`int8`, `int4-gG`): the rounding is not stored."""
    return None if config is None else QuantConfig("rtn", config.bits, config.group_size).to_spec()


def _layer_quant(module: CompressedLinear) -> str | None:
    quant = module.quant
    return None if quant is None else _quant_storage(QuantConfig("rtn", quant.bits, quant.group_size))


def _layer_tensors(module: CompressedLinear) -> dict[str, torch.Tensor]:
    a, b, scale = module.factors() or (None, None, None)
    fields = {"bias": module.bias, "a": a, "b": b, "scale": scale}
    if module.quant is not None:
        qw = module.quant.quantized()
        fields["qweight"] = qw.codes if qw.bits == 8 else pack_nibbles(qw.codes)
        fields["qscale"], fields["qzero"] = qw.scale, qw.zero
        return {k: v.detach().contiguous().cpu() for k, v in fields.items() if v is not None}
    weight = module.dense_weight()
    if _stores_packed(module, weight):
        fields["values"], fields["meta"] = pack_two_four(weight.detach().cpu())
    else:
        fields["weight"] = weight
    return {k: v.detach().contiguous().cpu() for k, v in fields.items() if v is not None}


def _field_entry(t: torch.Tensor) -> dict[str, Any]:
    return {"shape": list(t.shape), "dtype": str(t.dtype), "sha256": tensor_sha256(t)}


def save_variant(model: nn.Module, path: str | Path, report: CompressionReport) -> SavedVariant:
    """Write the compressed linears of `model` and a card built from `report`."""
    path = Path(path).with_suffix(".safetensors")
    tensors: dict[str, torch.Tensor] = {}
    layers: dict[str, Any] = {}
    for name, module in model.named_modules():
        if not isinstance(module, CompressedLinear):
            continue
        fields = _layer_tensors(module)
        tensors.update({f"{name}.{k}": v for k, v in fields.items()})
        layers[name] = {
            "in_features": module.in_features,
            "out_features": module.out_features,
            "pattern": None if module.pattern is None else module.pattern.to_spec(),
            "rank": module.rank,
            "factor_dtype": module.factor_dtype,
            "quant": _layer_quant(module),
            "fields": {k: _field_entry(v) for k, v in fields.items()},
        }
    card = {
        "format": CARD_FORMAT,
        "variant": report.variant,
        "base_fingerprint": report.base_fingerprint,
        "solver": report.solver,
        "family": report.family,
        "preset_linears": report.preset_linears,
        "calibration": report.calibration_summary(),
        "ranks": report.ranks,
        "memory": memory_report(model).to_dict(),
        "layers": layers,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata={"format": CARD_FORMAT, "variant": report.variant})
    card_path = card_path_for(path)
    card_path.write_text(json.dumps(card, indent=2))
    return SavedVariant(path, card_path, card)


# ---- the card ------------------------------------------------------------------------------------


def _is_int(v: object, low: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


def _pattern_problem(v: object) -> str | None:
    if v is None:
        return None
    if not isinstance(v, str):
        return f"is {v!r}, not a pattern string or null"
    try:
        parse_pattern(v)
    except (SpecError, ValueError) as exc:
        return f"is {v!r}: {exc}"
    return None


def _quant_problem(v: object) -> str | None:
    if v is None:
        return None
    try:
        config = parse_variant(v).quant if isinstance(v, str) else None
    except SpecError as exc:
        return f"is {v!r}: {exc}"
    if config is None or config.method != "rtn" or parse_variant(v).prune is not None:
        return f"is {v!r}, not int8, int4-gGROUP or null"
    return None


#: a layer entry's fields and their checks (a message, or None when the value is good)
_LAYER_FIELDS: dict[str, Callable[[object], str | None]] = {
    "in_features": lambda v: None if _is_int(v, 1) else f"is {v!r}, not a positive integer",
    "out_features": lambda v: None if _is_int(v, 1) else f"is {v!r}, not a positive integer",
    "pattern": _pattern_problem,
    "rank": lambda v: None if _is_int(v, 0) else f"is {v!r}, not a non-negative integer",
    "factor_dtype": lambda v: (
        None if v in FACTOR_DTYPE_NAMES else f"is {v!r}, not one of {FACTOR_DTYPE_NAMES}"
    ),
    "quant": _quant_problem,
    "fields": lambda v: None if isinstance(v, dict) else f"is {v!r}, not an object",
}
#: the card's required top-level fields and their checks; other fields are kept and not interpreted
_CARD_FIELDS: dict[str, Callable[[object], str | None]] = {
    "variant": lambda v: None if isinstance(v, str) else f"is {v!r}, not a string",
    "base_fingerprint": lambda v: None if isinstance(v, str) else f"is {v!r}, not a string",
    "layers": lambda v: None if isinstance(v, dict) else f"is {v!r}, not an object",
}


def _read_card(path: Path) -> dict[str, Any]:
    card_path = card_path_for(path)
    try:
        card = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise VariantFileError(f"{card_path}: card not found next to {path.name}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise VariantFileError(f"{card_path}: not a readable JSON card ({exc})") from None
    if not isinstance(card, dict) or card.get("format") not in READ_FORMATS:
        raise VariantFileError(f"{card_path}: field 'format' is not one of {READ_FORMATS}")
    if card["format"] != CARD_FORMAT and isinstance(card.get("layers"), dict):
        for spec in card["layers"].values():  # formats before /3 held no quantized weights
            if isinstance(spec, dict):
                spec.setdefault("quant", None)
    problems = _card_problems(card_path, card)
    if problems:
        raise VariantFileError("refusing to load:\n" + "\n".join(problems))
    return card


def _problems_of(where: str, body: dict, checks: dict[str, Callable]) -> list[str]:
    out = []
    for key, check in checks.items():
        if key not in body:
            out.append(f"{where}: field {key!r} is missing")
        elif (problem := check(body[key])) is not None:
            out.append(f"{where}: field {key!r} {problem}")
    return out


def _card_problems(card_path: Path, card: dict[str, Any]) -> list[str]:
    problems = _problems_of(str(card_path), card, _CARD_FIELDS)
    if problems:
        return problems
    try:
        config = parse_variant(card["variant"])
    except SpecError as exc:
        return [f"{card_path}: field 'variant': {exc}"]
    for name, spec in card["layers"].items():
        where = f"{card_path}: layer {name!r}"
        if not isinstance(spec, dict):
            problems.append(f"{where}: is {spec!r}, not an object")
            continue
        layer_problems = _problems_of(where, spec, _LAYER_FIELDS)
        problems += layer_problems or _variant_problems(where, spec, config)
        if not layer_problems and card["format"] == CARD_FORMAT:
            problems += [
                f"{where}: field {k!r} has no sha256"
                for k, entry in spec["fields"].items()
                if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str)
            ]
    return problems


def _variant_problems(where: str, spec: dict[str, Any], config: VariantConfig) -> list[str]:
    """What a layer holds against what the card's variant string says it must."""
    problems = []
    expected_pattern = None if config.prune is None else config.prune.pattern.to_spec()
    if spec["pattern"] != expected_pattern:
        problems.append(
            f"{where}: field 'pattern' is {spec['pattern']!r}, the variant has {expected_pattern!r}"
        )
    expected_quant = _quant_storage(config.quant)
    if spec["quant"] != expected_quant:
        problems.append(f"{where}: field 'quant' is {spec['quant']!r}, the variant has {expected_quant!r}")
    corr = config.correction
    if corr is None and spec["rank"]:
        problems.append(f"{where}: field 'rank' is {spec['rank']}, the variant has no correction")
    if corr is not None and not corr.budget and spec["rank"] > corr.rank:
        problems.append(f"{where}: field 'rank' is {spec['rank']}, above the variant's rank {corr.rank}")
    dtype = spec["factor_dtype"]
    if spec["rank"] == 0 and dtype != "none":
        problems.append(f"{where}: field 'factor_dtype' is {dtype!r} for rank 0")
    elif spec["rank"] and corr is not None:
        allowed = tuple(FLOAT_FACTOR_DTYPES) if corr.factor_dtype == "native" else (corr.factor_dtype,)
        if dtype not in allowed:
            problems.append(f"{where}: field 'factor_dtype' is {dtype!r}, the variant stores {allowed}")
    return problems


# ---- the tensors ---------------------------------------------------------------------------------


def _read_tensors(path: Path, layers: dict[str, Any]) -> dict[str, dict[str, torch.Tensor]]:
    by_layer: dict[str, dict[str, torch.Tensor]] = {name: {} for name in layers}
    try:
        with safe_open(str(path), framework="pt") as handle:
            for key in handle.keys():  # noqa: SIM118 (safe_open has no __iter__)
                name, _, field = key.rpartition(".")
                if name not in by_layer or field not in TENSOR_FIELDS:
                    raise VariantFileError(f"{path}: tensor {key!r} belongs to no layer of the card")
                by_layer[name][field] = handle.get_tensor(key)
    except VariantFileError:
        raise
    except Exception as exc:  # safetensors' own errors (truncated, bad header) name no file
        raise VariantFileError(f"{path}: cannot read the tensors ({type(exc).__name__}: {exc})") from None
    return by_layer


def _layer_quant_config(spec: dict[str, Any]) -> QuantConfig | None:
    return None if spec["quant"] is None else parse_variant(spec["quant"]).quant


def _expected_shapes(spec: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    d_out, d_in, rank = spec["out_features"], spec["in_features"], spec["rank"]
    quant = _layer_quant_config(spec)
    group = None if quant is None else quant.group_size
    groups = 0 if not group or d_in % group else d_in // group
    return {
        "qweight": (d_out, d_in) if group is None else (d_out, d_in // 2),
        "qscale": (d_out,) if group is None else (d_out, groups),
        "qzero": (d_out, groups),
        "weight": (d_out, d_in),
        "values": (d_out, d_in // 2),
        "meta": (d_out, d_in // PACK_INPUTS),
        "bias": (d_out,),
        "a": (d_out, rank),
        "b": (d_in, rank),
        "scale": (rank,),
    }


def _factor_problems(where: str, spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> list[str]:
    """The factors the card's rank and factor_dtype promise, in the dtypes it names."""
    if not spec["rank"]:
        extra = sorted({"a", "b", "scale"} & tensors.keys())
        return [f"{where}: field(s) {extra} present for rank 0"] if extra else []
    if not {"a", "b"} <= tensors.keys():
        return [f"{where}: fields 'a' and 'b' are required for rank {spec['rank']}"]
    dtype = spec["factor_dtype"]
    want = torch.int8 if dtype == "int8" else FLOAT_FACTOR_DTYPES.get(dtype)
    problems = [
        f"{where}: field {k!r} is {tensors[k].dtype}, factor_dtype {dtype!r} stores {want}"
        for k in ("a", "b")
        if tensors[k].dtype != want
    ]
    if (dtype == "int8") != ("scale" in tensors):
        problems.append(f"{where}: field 'scale' goes with int8 factors (and only with them)")
    return problems


def _tensor_problems(where: str, spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> list[str]:
    """Each tensor against the card: listed, same shape, dtype and digest, finite values."""
    listed, expected = spec["fields"], _expected_shapes(spec)
    problems = [f"{where}: field {k!r} is in the card, not in the file" for k in listed if k not in tensors]
    for key, tensor in tensors.items():
        entry = listed.get(key)
        if not isinstance(entry, dict):
            problems.append(f"{where}: field {key!r} is in the file, not in the card")
            continue
        if tuple(tensor.shape) != expected[key]:
            problems.append(
                f"{where}: field {key!r} has shape {tuple(tensor.shape)}, expected {expected[key]}"
            )
        if entry.get("dtype") != str(tensor.dtype) or entry.get("shape") != list(tensor.shape):
            problems.append(
                f"{where}: field {key!r} is {tensor.dtype} {list(tensor.shape)} in the file, "
                f"{entry.get('dtype')} {entry.get('shape')} in the card"
            )
        digest = entry.get("sha256")
        if digest is not None and digest != tensor_sha256(tensor):
            problems.append(f"{where}: field {key!r} does not match its sha256 in the card")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            problems.append(f"{where}: field {key!r} holds non-finite values")
    return problems


def _quant_problems(where: str, spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> list[str]:
    """A quantized W_p: its codes, scales and zero points, nothing of a float W_p."""
    quant = _layer_quant_config(spec)
    held = set(QUANT_FIELDS) & tensors.keys()
    if quant is None:
        return [f"{where}: field(s) {sorted(held)} present without 'quant'"] if held else []
    if quant.group_size is not None and spec["in_features"] % quant.group_size:
        return [f"{where}: field 'quant' group {quant.group_size} does not divide {spec['in_features']}"]
    want = {"qweight", "qscale"} | ({"qzero"} if quant.bits == 4 else set())
    stray = {"weight", "values", "meta"} & tensors.keys()
    if held != want or stray:
        return [f"{where}: {spec['quant']} stores {sorted(want)}, the file has {sorted(held | stray)}"]
    code_dtype = torch.int8 if quant.bits == 8 else torch.uint8
    problems = []
    if tensors["qweight"].dtype != code_dtype:
        problems.append(
            f"{where}: field 'qweight' is {tensors['qweight'].dtype}, {spec['quant']} needs {code_dtype}"
        )
    if not tensors["qscale"].is_floating_point():
        problems.append(f"{where}: field 'qscale' is {tensors['qscale'].dtype}, not a float dtype")
    if "qzero" in tensors and (
        tensors["qzero"].dtype != torch.uint8 or int(tensors["qzero"].max()) > INT4_MAX
    ):
        problems.append(f"{where}: field 'qzero' must hold uint8 zero points in 0..{INT4_MAX}")
    return problems


def _weight_problems(where: str, spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> list[str]:
    if spec["quant"] is not None or set(QUANT_FIELDS) & tensors.keys():
        return _quant_problems(where, spec, tensors)
    packed = {"values", "meta"} & tensors.keys()
    if packed and ("weight" in tensors or len(packed) == 1):
        return [f"{where}: W_p is stored as 'weight' or as 'values' + 'meta', not {sorted(tensors)}"]
    has_weight = "weight" in tensors or bool(packed)
    if has_weight != (spec["pattern"] is not None):
        return [f"{where}: W_p is {'present' if has_weight else 'absent'} for pattern {spec['pattern']!r}"]
    if packed and spec["pattern"] != TWO_FOUR.to_spec():
        return [f"{where}: field 'values' holds a 2:4 form, the pattern is {spec['pattern']!r}"]
    if packed and tensors["meta"].dtype != torch.int32:
        return [f"{where}: field 'meta' is {tensors['meta'].dtype}, not torch.int32"]
    return []


def _check_layer(
    path: Path, name: str, spec: dict[str, Any], model: nn.Module, tensors: dict[str, torch.Tensor]
) -> list[str]:
    where = f"{path}: layer {name!r}"
    try:
        target = model.get_submodule(name)
    except AttributeError:
        return [f"{where}: the model has no such module"]
    if not isinstance(target, nn.Linear):
        return [f"{where}: the model's module is a {type(target).__name__}, not an nn.Linear"]
    problems = []
    if (target.out_features, target.in_features) != (spec["out_features"], spec["in_features"]):
        problems.append(
            f"{where}: field 'shape' is ({spec['out_features']}, {spec['in_features']}) in the file, "
            f"({target.out_features}, {target.in_features}) in the model"
        )
    problems += _tensor_problems(where, spec, tensors)
    problems += _weight_problems(where, spec, tensors)
    problems += _factor_problems(where, spec, tensors)
    if ("bias" in tensors) != (target.bias is not None):
        problems.append(
            f"{where}: field 'bias' is {'present' if 'bias' in tensors else 'absent'} in the file"
        )
    if not problems and spec["pattern"] is not None and ":" in spec["pattern"]:
        pattern = parse_pattern(spec["pattern"])
        weight = _dense_weight(spec, tensors)
        if weight.shape[1] % pattern.m or not check_nm(weight, pattern.n, pattern.m):
            problems.append(f"{where}: field 'weight' is not {spec['pattern']} sparse")
    return problems


def _quantized(spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> QuantizedWeight | None:
    quant = _layer_quant_config(spec)
    if quant is None:
        return None
    codes = tensors["qweight"] if quant.bits == 8 else unpack_nibbles(tensors["qweight"])
    return QuantizedWeight(codes, tensors["qscale"], tensors.get("qzero"), quant.bits, quant.group_size)


def _dense_weight(spec: dict[str, Any], tensors: dict[str, torch.Tensor]) -> torch.Tensor | None:
    quantized = _quantized(spec, tensors)
    if quantized is not None:
        return quantized.dequantize(tensors["qscale"].dtype)
    if "values" in tensors:
        return unpack_two_four(tensors["values"], tensors["meta"])
    return tensors.get("weight")


# ---- loading -------------------------------------------------------------------------------------


def load_variant(model: nn.Module, path: str | Path, sparse_kernel: bool | None = None) -> dict[str, Any]:
    """Replace the model's linears by the saved compressed ones; returns the card.

    Refused (VariantFileError, nothing changed) when the model is not the base the file was made from,
    or anything in the card or the tensors is wrong.
    """
    path = Path(path).with_suffix(".safetensors")
    card = _read_card(path)
    fingerprint = model_fingerprint(model)
    if card["base_fingerprint"] != fingerprint:
        raise VariantFileError(
            f"{path}: made for base model {card['base_fingerprint'][:16]}..., this model is "
            f"{fingerprint[:16]}...: refusing to load onto a different base"
        )
    by_layer = _read_tensors(path, card["layers"])
    problems = [
        p
        for name, spec in card["layers"].items()
        for p in _check_layer(path, name, spec, model, by_layer[name])
    ]
    if problems:
        raise VariantFileError("refusing to load:\n" + "\n".join(problems))
    with torch.no_grad():
        built = {}
        for name, spec in card["layers"].items():
            try:
                built[name] = _build(model.get_submodule(name), spec, by_layer[name], sparse_kernel)
            except (RuntimeError, ValueError) as exc:
                raise VariantFileError(f"{path}: layer {name!r}: cannot be built ({exc})") from exc
        for name, module in built.items():  # only now, with every layer built, is the model changed
            model.set_submodule(name, module)
    return card


def _build(
    target: nn.Linear, spec: dict[str, Any], tensors: dict[str, torch.Tensor], sparse_kernel: bool | None
) -> CompressedLinear:
    device, dtype = target.weight.device, target.weight.dtype
    quantized = _quantized(spec, tensors)
    weight = None if quantized is not None else _dense_weight(spec, tensors)
    bias = tensors.get("bias")
    pattern = None if spec["pattern"] is None else parse_pattern(spec["pattern"])
    module = CompressedLinear(
        spec["in_features"],
        spec["out_features"],
        None if weight is None else weight.to(device=device, dtype=dtype),
        None if bias is None else bias.to(device=device, dtype=dtype),
        pattern,
    )
    if quantized is not None:
        module.set_quantized(quantized, dtype, device)
    if spec["rank"]:
        scale = tensors.get("scale")
        module.load_factors(
            tensors["a"].to(device), tensors["b"].to(device), None if scale is None else scale.to(device)
        )
    eligible = (
        module.pattern == TWO_FOUR
        and weight is not None
        and dtype in SPARSE_KERNEL_DTYPES
        and sparse_kernel_available(device)
    )
    if eligible if sparse_kernel is None else sparse_kernel:
        module.enable_sparse_kernel()
    return module
