"""navsim's rooms stay rooms: each package imports only the rooms below it (lazy imports inside functions
count too), no two modules import each other round a circle, and every navsim name the docs mention
imports."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NAVSIM = REPO / "navsim"
#: what each room may import of navsim besides itself (the package docstrings say the same in words)
ALLOWED = {
    "support": set(),
    "engine": {"support"},
    "run": {"support", "engine"},
    "report": {"support", "engine", "run"},
    "view": {"support", "engine"},
    "train": {"support", "engine"},
    "service": {"support", "engine", "run", "report"},
    "api": {"run"},
    "runner": {"api"},
    "cli": {"support", "engine", "run", "report", "view", "service"},
    "__main__": {"cli"},
    "__init__": set(),
}
#: the run room's machinery that executes episodes: what a report or a view never needs
BACKENDS = {
    "navsim.run.runner",
    "navsim.run.backends",
    "navsim.run.task",
    "navsim.run.navigator_server",
    "navsim.run.ray_files",
    "navsim.run.ray_auth",
}
#: inside the command line: what each command group's module may import of the others; navsim.cli (the
#: parser and main) imports them all and none imports it
CLI_MODULES = {
    "options": set(),
    "eval": {"options"},
    "study": {"options", "eval"},
    "report": {"options"},
    "scenes": {"options"},
    "navigator": set(),
}
OTHER_PACKAGES = ("scenes", "locomotion", "vla_bridge")


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """The modules `path` imports anywhere in its body; `from pkg import mod` counts as `pkg.mod` where
    that is a module of the repository."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                is_module = (REPO / sub.replace(".", "/")).with_suffix(".py").exists()
                names.add(sub if is_module else node.module)
    return names


def room_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def navsim_graph() -> dict[str, set[str]]:
    return {
        module_name(p): {m for m in imported(p) if m.split(".")[0] == "navsim" and m != "navsim"}
        for p in sorted(NAVSIM.rglob("*.py"))
    }


def test_the_rooms_table_names_every_package_and_top_level_module():
    rooms = {p.stem for p in NAVSIM.glob("*.py")} | {p.parent.name for p in NAVSIM.glob("*/__init__.py")}
    assert rooms == set(ALLOWED)


def test_each_room_imports_only_the_rooms_below_it():
    upward = [
        f"{module} imports {dep}"
        for module, deps in navsim_graph().items()
        for dep in deps
        if room_of(dep) != room_of(module) and room_of(dep) not in ALLOWED[room_of(module)]
    ]
    assert not upward, "\n".join(upward)


def test_reports_and_views_import_no_backend():
    found = [
        f"{module} imports {dep}"
        for module, deps in navsim_graph().items()
        if room_of(module) in ("report", "view")
        for dep in deps & BACKENDS
    ]
    assert not found, "\n".join(found)


def test_the_command_modules_import_only_the_ones_below_them():
    graph = navsim_graph()
    assert {m.removeprefix("navsim.cli.") for m in graph if m.startswith("navsim.cli.")} == set(CLI_MODULES)
    upward = [
        f"navsim.cli.{module} imports {dep}"
        for module, allowed in CLI_MODULES.items()
        for dep in graph[f"navsim.cli.{module}"]
        if room_of(dep) == "cli" and dep.removeprefix("navsim.cli.") not in allowed
    ]
    assert not upward, "\n".join(upward)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph` (its modules in order), or None."""
    state: dict[str, str] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                return stack[stack.index(dep) :] + [dep]
            if dep not in state and (found := visit(dep)):
                return found
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_two_navsim_modules_import_each_other_round_a_circle():
    circle = _cycle(navsim_graph())
    assert circle is None, " -> ".join(circle)


def test_the_circle_finder_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("package", OTHER_PACKAGES)
def test_the_other_packages_never_import_navsim(package):
    found = [
        f"{module_name(p)} imports {m}"
        for p in sorted((REPO / package).rglob("*.py"))
        for m in imported(p)
        if m.split(".")[0] == "navsim"
    ]
    assert not found, "\n".join(found)


def test_scenes_imports_none_of_the_other_packages():
    found = [
        f"{module_name(p)} imports {m}"
        for p in sorted((REPO / "scenes").rglob("*.py"))
        for m in imported(p)
        if m.split(".")[0] in ("locomotion", "vla_bridge", "navsim")
    ]
    assert not found, "\n".join(found)


def _doc_names() -> set[str]:
    """Every `navsim.x.y` the README and docs mention, and every name their `from navsim... import` lines
    import, as dotted names."""
    names: set[str] = set()
    for page in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        text = page.read_text()
        names.update(re.findall(r"\bnavsim(?:\.[A-Za-z_]\w*)+", text))
        for module, items in re.findall(r"from (navsim[\w.]*) import ([\w, ]+)", text):
            names.update(f"{module}.{item.strip()}" for item in items.split(",") if item.strip())
    return names


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_the_docs_mention_navsim_names_and_each_one_imports():
    names = _doc_names()
    assert {"navsim.api.run_eval", "navsim.api.EvalSpec", "navsim.cli.main"} <= names
    missing = sorted(n for n in names if not _resolves(n))
    assert not missing, f"named in README.md or docs/ but not importable: {', '.join(missing)}"
