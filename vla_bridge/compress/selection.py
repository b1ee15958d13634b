"""Which linears of a model a variant touches: module-name patterns, per-family presets, memory matching.

Presets other than `full` are resolved by the model's family (`families.py`), detected from its module
tree unless named. Patterns are fnmatch globs on the full module name.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Sequence
from dataclasses import dataclass

from torch import nn

from vla_bridge.compress.families import COMPONENTS, FamilyMatch, find_family, require_family
from vla_bridge.compress.spec import SelectionConfig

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


@dataclass(frozen=True)
class Patterns:
    """The globs a selection resolves to, and the family they came from (None: none was needed)."""

    include: tuple[str, ...]
    exclude: tuple[str, ...] = ()
    family: FamilyMatch | None = None


def resolve_patterns(model: nn.Module, selection: SelectionConfig, family: str | None = None) -> Patterns:
    """Explicit patterns, `*` for `full`, else the preset's component in the (named or detected) family."""
    if selection.patterns:
        return Patterns(selection.patterns)
    if selection.preset == "full":
        return Patterns(("*",))
    match = require_family(model, selection.family or family)
    include, exclude = match.patterns(selection.preset)
    return Patterns(include, exclude, match)


def _linears(model: nn.Module, patterns: Patterns, exclude: Sequence[str] = ()) -> dict[str, nn.Linear]:
    # nn.MultiheadAttention reads its out_proj's weight directly, never calling it: not replaceable
    opaque = tuple(f"{n}." for n, m in model.named_modules() if isinstance(m, nn.MultiheadAttention))
    dropped = (*ALWAYS_EXCLUDED, *patterns.exclude, *exclude)
    return {
        name: module
        for name, module in model.named_modules()
        if isinstance(module, nn.Linear)
        and not name.startswith(opaque)
        and _matches(name, patterns.include)
        and not _matches(name, dropped)
    }


def select_linears(
    model: nn.Module,
    selection: SelectionConfig | None = None,
    *,
    include: Sequence[str] = (),
    exclude: Sequence[str] = (),
    family: str | None = None,
) -> dict[str, nn.Linear]:
    """The nn.Linear modules to compress, by name, in model order.

    `include` patterns, when given, replace the selection's; `exclude` patterns and the LM head are always
    removed; `family` names the family whose presets apply when the selection names none. With
    `selection.fraction < 1`, blocks of each ModuleList outside the rule's choice are dropped; linears in
    no block list stay selected.
    """
    selection = selection or SelectionConfig()
    patterns = Patterns(tuple(include)) if include else resolve_patterns(model, selection, family)
    chosen = _linears(model, patterns, exclude)
    if not chosen:
        where = "" if patterns.family is None else f" (model family {patterns.family.family.name})"
        raise ValueError(
            f"selection {selection.to_spec()!r} (patterns {', '.join(patterns.include)}){where} matched no "
            f"nn.Linear of {type(model).__name__}"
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


@dataclass(frozen=True)
class FamilySummary:
    """What the compression report and card say about the model's family: its name (None when no row
    fits) and how many linears each preset selects in it."""

    family: str | None
    preset_linears: dict[str, int]


def family_summary(model: nn.Module, family: str | None = None) -> FamilySummary:
    """The named or detected family and each preset's count, so a card shows what `@language` meant."""
    match = find_family(model, family)
    counts = {"full": len(_linears(model, Patterns(("*",))))}
    if match is None:
        return FamilySummary(None, counts)
    for component in COMPONENTS:
        include, exclude = match.patterns(component)
        counts[component] = len(_linears(model, Patterns(include, exclude)))
    return FamilySummary(match.family.name, counts)
