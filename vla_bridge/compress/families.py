"""Model families: where a multimodal model keeps its language model, vision encoder and projector.

The presets `language`, `vision` and `projector` name components, not module paths. Each row of
`FAMILIES` gives the path of each component relative to a root that the model's own module tree reveals:
transformers 5 nests them under `model.`, other codebases (VILA, Prismatic) keep them at the top, and a
navigator that wraps a model adds its own prefix. A family is detected when all three paths exist under
one root; rows that share a layout are told apart by the class names of the model's modules, so the
more specific rows come first. A preset leaves out another component nested inside its own (Qwen2-VL's
projector `visual.merger` lives inside its vision tower `visual`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import nn

COMPONENTS: tuple[str, ...] = ("language", "vision", "projector")


@dataclass(frozen=True)
class Family:
    """One layout: the module path of each component, relative to the model's root."""

    name: str
    language: str
    vision: str
    projector: str
    #: a substring that the class name of one of the model's modules must contain ("" for any)
    class_hint: str
    models: str

    def path(self, component: str) -> str:
        return getattr(self, component)


#: transformers' LLaVA layout, shared by the families below that differ only in their classes
_LLAVA_LAYOUT = ("language_model", "vision_tower", "multi_modal_projector")
#: (name, language, vision, projector, class hint, models); the first row that fits a model is its family
FAMILIES: tuple[Family, ...] = (
    Family("qwen2-vl", "language_model", "visual", "visual.merger", "", "Qwen2-VL, Qwen2.5-VL"),
    Family("smolvlm", "text_model", "vision_model", "connector", "SmolVLM", "SmolVLM, SmolVLM2"),
    Family("idefics3", "text_model", "vision_model", "connector", "", "Idefics2, Idefics3"),
    Family("paligemma", *_LLAVA_LAYOUT, "PaliGemma", "PaliGemma, PaliGemma 2"),
    # Gemma 3's projector is a bare weight matrix, not an nn.Linear: its `projector` preset selects none
    Family("gemma3", *_LLAVA_LAYOUT, "Gemma3", "Gemma 3"),
    Family("llava", *_LLAVA_LAYOUT, "", "LLaVA-1.5, LLaVA-NeXT, LLaVA-OneVision, the reference VLA"),
    Family("vila", "llm", "vision_tower", "mm_projector", "", "VILA, NaVILA"),
    Family("prismatic", "language_model", "vision_backbone", "projector", "", "OpenVLA, Prismatic VLMs"),
)
FAMILY_NAMES: tuple[str, ...] = tuple(f.name for f in FAMILIES)


class UnknownFamilyError(ValueError):
    """A model whose module tree matches no row of `FAMILIES` (or not the row it was told to use)."""


@dataclass(frozen=True)
class FamilyMatch:
    """A family found in a model, and the prefix (`""` or ending in `.`) its component paths hang from."""

    family: Family
    root: str

    def component_path(self, component: str) -> str:
        return self.root + self.family.path(component)

    def patterns(self, component: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(include, exclude) module-name globs of one component's linears."""
        path = self.component_path(component)
        nested = [
            self.component_path(other)
            for other in COMPONENTS
            if other != component and self.component_path(other).startswith(path + ".")
        ]
        return (path, f"{path}.*"), tuple(p for n in nested for p in (n, f"{n}.*"))


def family_by_name(name: str) -> Family:
    for family in FAMILIES:
        if family.name == name:
            return family
    raise ValueError(f"unknown model family {name!r}: one of {', '.join(FAMILY_NAMES)}")


def _root(names: set[str], family: Family) -> str | None:
    """The shortest prefix under which all three component paths of `family` are modules of the model."""
    roots = []
    for name in names:
        if name == family.language or name.endswith("." + family.language):
            root = name[: len(name) - len(family.language)]
            if all(root + family.path(c) in names for c in COMPONENTS):
                roots.append(root)
    return min(roots, key=len, default=None)


def find_family(model: nn.Module, name: str | None = None) -> FamilyMatch | None:
    """The first family of the table (or the named one) whose layout the model has; None if none."""
    names = {n for n, _ in model.named_modules()}
    classes = {type(m).__name__ for m in model.modules()}
    candidates = FAMILIES if name is None else (family_by_name(name),)
    for family in candidates:
        if name is None and family.class_hint and not any(family.class_hint in c for c in classes):
            continue
        root = _root(names, family)
        if root is not None:
            return FamilyMatch(family, root)
    return None


def describe_top_level(model: nn.Module, limit: int = 12) -> str:
    """The model's top-level modules and their children, for an error message."""
    parts = []
    for name, child in model.named_children():
        inner = [n for n, _ in child.named_children()]
        text = f"{name} ({type(child).__name__})"
        if inner:
            text += ": " + ", ".join(inner[:limit]) + (", ..." if len(inner) > limit else "")
        parts.append(text)
    return "; ".join(parts[:limit]) or "none"


def require_family(model: nn.Module, name: str | None = None) -> FamilyMatch:
    """`find_family`, or an error naming what the model has and how to select its linears instead."""
    match = find_family(model, name)
    if match is not None:
        return match
    what = (
        f"has no {name} layout ({', '.join(family_by_name(name).path(c) for c in COMPONENTS)})"
        if name
        else f"is of no known model family ({', '.join(FAMILY_NAMES)})"
    )
    raise UnknownFamilyError(
        f"{type(model).__name__} {what}; its top-level modules: {describe_top_level(model)}. "
        "Name the linears by pattern instead, e.g. 'wanda-2:4@{llm.layers.*}' (globs on module names, "
        "'|' between several) or include=[...] in compress_, or name a family: 'wanda-2:4@vila.language' "
        "or family='vila'"
    )
