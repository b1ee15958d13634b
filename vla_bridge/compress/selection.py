"""Which linears of a model a variant touches: module-name patterns, LLaVA presets, memory matching.

Names follow transformers 5's LlavaForConditionalGeneration (`model.vision_tower...`,
`model.multi_modal_projector...`, `model.language_model...`, `lm_head`); the pre-5 names without the
leading `model.` are accepted too. Patterns are fnmatch globs on the full module name.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Sequence
from dataclasses import dataclass

from torch import nn

from vla_bridge.compress.spec import SelectionConfig

PRESET_PATTERNS: dict[str, tuple[str, ...]] = {
    "full": ("*",),
    "language": ("model.language_model.*", "language_model.*"),
    "vision": ("model.vision_tower.*", "vision_tower.*"),
    "projector": ("model.multi_modal_projector.*", "multi_modal_projector.*"),
}
#: never compressed: the LM head (the paper's "full" excludes it)
ALWAYS_EXCLUDED: tuple[str, ...] = ("lm_head", "*.lm_head")


@dataclass(frozen=True)
class BlockRef:
    """Position of a module inside a list of blocks (an nn.ModuleList such as `...layers`)."""

    list_name: str
    index: int


def _matches(name: str, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def block_lists(model: nn.Module) -> dict[str, nn.ModuleList]:
    """Every nn.ModuleList of the model, by name, in registration order."""
    return {n: m for n, m in model.named_modules() if isinstance(m, nn.ModuleList) and len(m) > 0}


def block_of(name: str, lists: dict[str, nn.ModuleList]) -> BlockRef | None:
    """The outermost listed block that contains module `name` (a decoder layer, not its experts)."""
    best: BlockRef | None = None
    for list_name in lists:
        prefix = f"{list_name}." if list_name else ""
        if not name.startswith(prefix):
            continue
        index = name[len(prefix) :].split(".", 1)[0]
        if index.isdigit() and (best is None or len(list_name) < len(best.list_name)):
            best = BlockRef(list_name, int(index))
    return best


def chosen_blocks(n_blocks: int, fraction: float, rule: str) -> set[int]:
    """Indices of the round(fraction * n_blocks) blocks that the memory-matched rule compresses."""
    count = round(fraction * n_blocks)
    if rule == "last":
        return set(range(n_blocks - count, n_blocks))
    if rule == "first":
        return set(range(count))
    if rule == "even":
        return {math.floor(i * n_blocks / count) for i in range(count)} if count else set()
    raise ValueError(f"unknown block rule {rule!r}")


def select_linears(
    model: nn.Module,
    selection: SelectionConfig | None = None,
    *,
    include: Sequence[str] = (),
    exclude: Sequence[str] = (),
) -> dict[str, nn.Linear]:
    """The nn.Linear modules to compress, by name, in model order.

    `include` patterns, when given, replace the preset's; `exclude` patterns and the LM head are always
    removed. With `selection.fraction < 1`, blocks of each ModuleList outside the rule's choice are
    dropped; linears in no block list stay selected.
    """
    selection = selection or SelectionConfig()
    patterns = tuple(include) or PRESET_PATTERNS[selection.preset]
    # nn.MultiheadAttention reads its out_proj's weight directly, never calling it: not replaceable
    opaque = tuple(f"{n}." for n, m in model.named_modules() if isinstance(m, nn.MultiheadAttention))
    chosen = {
        name: module
        for name, module in model.named_modules()
        if isinstance(module, nn.Linear)
        and not name.startswith(opaque)
        and _matches(name, patterns)
        and not _matches(name, ALWAYS_EXCLUDED)
        and not _matches(name, exclude)
    }
    if not chosen:
        raise ValueError(
            f"selection {selection.to_spec()!r} (patterns {', '.join(patterns)}) matched no nn.Linear "
            f"of {type(model).__name__}"
        )
    if selection.fraction >= 1.0:
        return chosen
    lists = block_lists(model)
    keep = {name: chosen_blocks(len(blk), selection.fraction, selection.rule) for name, blk in lists.items()}
    result = {}
    for name, module in chosen.items():
        ref = block_of(name, lists)
        if ref is None or ref.index in keep[ref.list_name]:
            result[name] = module
    return result
