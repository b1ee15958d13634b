"""Save and load a compressed variant: `NAME.safetensors` (tensors) + `NAME.json` (the card). No pickle.

The file holds only the compressed linears (W_p, bias, A, B, int8 scales); everything else comes from
the base model it is loaded onto, so loading checks the base's fingerprint first and every layer's
shapes against the card before touching the model: a mismatch is refused with the file, the layer and
the field named, all problems at once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from vla_bridge.compress.apply import CompressionReport
from vla_bridge.compress.fingerprint import model_fingerprint
from vla_bridge.compress.memory import memory_report
from vla_bridge.compress.modules import SPARSE_KERNEL_DTYPES, CompressedLinear, sparse_kernel_available
from vla_bridge.compress.prune import check_nm
from vla_bridge.compress.spec import TWO_FOUR, SpecError, parse_pattern, parse_variant

CARD_FORMAT = "legnav-compressed-variant/1"
TENSOR_FIELDS = ("weight", "bias", "a", "b", "scale")


class VariantFileError(ValueError):
    """A saved variant that does not fit the model it is loaded onto (or is malformed)."""


@dataclass(frozen=True)
class SavedVariant:
    tensors_path: Path
    card_path: Path
    card: dict[str, Any]


def card_path_for(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def _layer_tensors(module: CompressedLinear) -> dict[str, torch.Tensor]:
    a, b, scale = module.factors() or (None, None, None)
    fields = {"weight": module.dense_weight(), "bias": module.bias, "a": a, "b": b, "scale": scale}
    return {k: v.detach().contiguous().cpu() for k, v in fields.items() if v is not None}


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
            "fields": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in fields.items()},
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


def _read_card(path: Path) -> dict[str, Any]:
    card_path = card_path_for(path)
    try:
        card = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise VariantFileError(f"{card_path}: card not found next to {path.name}") from None
    except json.JSONDecodeError as exc:
        raise VariantFileError(f"{card_path}: not valid JSON ({exc})") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise VariantFileError(f"{card_path}: field 'format' is not {CARD_FORMAT!r}")
    for key in ("variant", "base_fingerprint", "layers"):
        if key not in card:
            raise VariantFileError(f"{card_path}: field {key!r} is missing")
    return card


def _expected_shapes(spec: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    d_out, d_in, rank = spec["out_features"], spec["in_features"], spec["rank"]
    return {
        "weight": (d_out, d_in),
        "bias": (d_out,),
        "a": (d_out, rank),
        "b": (d_in, rank),
        "scale": (rank,),
    }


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
    expected = _expected_shapes(spec)
    for key, tensor in tensors.items():
        if tuple(tensor.shape) != expected[key]:
            problems.append(
                f"{where}: field {key!r} has shape {tuple(tensor.shape)}, expected {expected[key]}"
            )
    if ("bias" in tensors) != (target.bias is not None):
        problems.append(
            f"{where}: field 'bias' is {'present' if 'bias' in tensors else 'absent'} in the file"
        )
    if spec["rank"] and not {"a", "b"} <= tensors.keys():
        problems.append(f"{where}: fields 'a' and 'b' are required for rank {spec['rank']}")
    pattern = spec.get("pattern")
    if pattern and ":" in pattern and "weight" in tensors and not problems:
        n, m = (int(v) for v in pattern.split(":"))
        if not check_nm(tensors["weight"], n, m):
            problems.append(f"{where}: field 'weight' is not {pattern} sparse")
    return problems


def load_variant(model: nn.Module, path: str | Path, sparse_kernel: bool | None = None) -> dict[str, Any]:
    """Replace the model's linears by the saved compressed ones; returns the card.

    Refused (VariantFileError, nothing changed) when the model is not the base the file was made from,
    or any layer's shapes differ.
    """
    path = Path(path).with_suffix(".safetensors")
    card = _read_card(path)
    fingerprint = model_fingerprint(model)
    if card["base_fingerprint"] != fingerprint:
        raise VariantFileError(
            f"{path}: made for base model {card['base_fingerprint'][:16]}..., this model is "
            f"{fingerprint[:16]}...: refusing to load onto a different base"
        )
    try:
        parse_variant(card["variant"])
    except SpecError as exc:
        raise VariantFileError(f"{card_path_for(path)}: field 'variant': {exc}") from None
    by_layer: dict[str, dict[str, torch.Tensor]] = {name: {} for name in card["layers"]}
    with safe_open(str(path), framework="pt") as handle:
        for key in handle.keys():  # noqa: SIM118 (safe_open has no __iter__)
            name, _, field = key.rpartition(".")
            if name not in by_layer or field not in TENSOR_FIELDS:
                raise VariantFileError(f"{path}: tensor {key!r} belongs to no layer of the card")
            by_layer[name][field] = handle.get_tensor(key)
    problems = [
        p
        for name, spec in card["layers"].items()
        for p in _check_layer(path, name, spec, model, by_layer[name])
    ]
    if problems:
        raise VariantFileError("refusing to load:\n" + "\n".join(problems))
    with torch.no_grad():
        for name, spec in card["layers"].items():
            target = model.get_submodule(name)
            _install(model, name, target, spec, by_layer[name], sparse_kernel)
    return card


def _install(
    model: nn.Module,
    name: str,
    target: nn.Linear,
    spec: dict[str, Any],
    tensors: dict[str, torch.Tensor],
    sparse_kernel: bool | None,
) -> None:
    device, dtype = target.weight.device, target.weight.dtype
    weight = tensors.get("weight")
    bias = tensors.get("bias")
    pattern = None if spec["pattern"] is None else parse_pattern(spec["pattern"])
    module = CompressedLinear(
        spec["in_features"],
        spec["out_features"],
        None if weight is None else weight.to(device=device, dtype=dtype),
        None if bias is None else bias.to(device=device, dtype=dtype),
        pattern,
    )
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
    model.set_submodule(name, module)
