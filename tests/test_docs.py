"""Every fenced ```bash and ```python block in README.md and docs/*.md runs, so a documented command that
stops working fails CI. A block right after the line `<!-- doc: parse-only -->` (it needs a GPU, a
user's data or hours) is only checked: its `navsim ...` lines go through the CLI's argument parser, its
`python -m MODULE ...` lines through that module's own parser (run up to its `parse_args`), its
`make TARGET` lines a Makefile target, and its Python must compile. Pages are discovered here, so a page
added later is covered too."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import runpy
import shlex
import signal
import subprocess
import sys
import warnings
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path
from unittest import mock

import pytest

from navsim.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
PARSE_ONLY = "<!-- doc: parse-only -->"
FENCE = re.compile(r"^```(\w*)\s*$")
LINK = re.compile(r"\]\(([^)\s]+)\)")
BLOCK_TIMEOUT_S = 120
TOP_LEVEL_PACKAGES = ("scenes", "locomotion", "vla_bridge", "navsim", "bench")


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    language: str
    code: str
    parse_only: bool

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


def doc_pages(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def blocks_of(text: str, page: str) -> list[Block]:
    """The bash and python blocks of one page, each with the line its fence opens on (1-based)."""
    found, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("```")), None)
        if end is None:
            raise ValueError(f"{page}:{i + 1}: a ``` fence that is never closed")
        before = next((lines[j].strip() for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        if opening.group(1) in ("bash", "python"):
            code = "\n".join(lines[i + 1 : end]) + "\n"
            found.append(Block(page, i + 1, opening.group(1), code, before == PARSE_ONLY))
        i = end + 1
    return found


def all_blocks() -> list[Block]:
    pages = [(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix()) for p in doc_pages()]
    return [block for text, name in pages for block in blocks_of(text, name)]


def commands_of(code: str) -> list[list[str]]:
    """The simple commands of a shell block: continuations joined, comments and redirections dropped,
    split at `|`, `&&`, `||`, `;`, `&` and parentheses."""
    commands = []
    for line in code.replace("\\\n", " ").splitlines():
        words = shlex.shlex(line, posix=True, punctuation_chars=True)
        words.whitespace_split = True
        words.commenters = "#"
        current, redirect = [], False
        for word in words:
            if redirect:
                redirect = False
            elif word.startswith(("<", ">")):
                redirect = True
            elif word.startswith(("|", "&", ";", "(", ")")):
                commands.append(current)
                current = []
            else:
                current.append(word)
        commands.append(current)
    return [c for c in commands if c]


def _module_exists(name: str) -> bool:
    try:
        return find_spec(name) is not None
    except ModuleNotFoundError:  # its parent package is missing
        return False


class _Parsed(Exception):
    """Raised in place of a module's run once its argument parser accepted the command line."""


def parse_module_args(module: str, args: list[str]) -> None:
    """Run `python -m module args` in this process only up to its first `parse_args`, which must accept
    `args`; the module's work never starts. A module whose own dependencies are not installed here (the
    locomotion trainer's JAX on the CPU box) is only found, not parsed."""
    assert _module_exists(module), f"no module {module!r}"
    parse_args = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, *a, **kw):
        parse_args(self, *a, **kw)
        raise _Parsed

    with (
        mock.patch.object(argparse.ArgumentParser, "parse_args", parse_then_stop),
        mock.patch.object(sys, "argv", [module, *args]),
    ):
        try:
            with warnings.catch_warnings():  # runpy's note that the module was imported before
                warnings.simplefilter("ignore", RuntimeWarning)
                runpy.run_module(module, run_name="__main__", alter_sys=True)
        except _Parsed:
            return
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.partition(".")[0] in TOP_LEVEL_PACKAGES:
                raise
            return
        except SystemExit as exc:
            raise AssertionError(f"python -m {module}'s parser refuses: {shlex.join(args)}") from exc
    raise AssertionError(f"python -m {module} ran without parsing its arguments")


def parse_command(argv: list[str]) -> None:
    """Check one command of a parse-only block without running it."""
    while argv and "=" in argv[0] and not argv[0].startswith("-"):  # VAR=value prefixes
        argv = argv[1:]
    if not argv:
        return
    if argv[0] == "navsim":
        try:
            build_parser().parse_args(argv[1:])
        except SystemExit as exc:
            raise AssertionError(f"navsim's parser refuses: {shlex.join(argv)}") from exc
    elif argv[0] in ("python", "python3") and argv[1:2] == ["-m"]:
        parse_module_args(argv[2], argv[3:])
    elif argv[0] == "make":
        targets = [a for a in argv[1:] if not a.startswith("-") and "=" not in a]
        done = subprocess.run(["make", "-n", "-C", str(ROOT), *targets], capture_output=True, text=True)
        assert done.returncode == 0, f"{shlex.join(argv)}: {done.stderr.strip()}"


def check_parse_only(block: Block) -> None:
    if block.language == "python":
        compile(block.code, block.id, "exec")
        return
    syntax = subprocess.run(["bash", "-n"], input=block.code, capture_output=True, text=True)
    assert syntax.returncode == 0, f"{block.id}: {syntax.stderr.strip()}"
    for argv in commands_of(block.code):
        parse_command(argv)


def run_block(block: Block, cwd: Path) -> subprocess.CompletedProcess:
    """Run a block as a user would, in `cwd`, with this checkout importable and the venv's commands on
    PATH; its whole process group is ended afterwards (servers started with `&`)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    if block.language == "python":
        script = cwd / "block.py"
        script.write_text(block.code, encoding="utf-8")
        argv = [sys.executable, str(script)]
    else:
        argv = ["bash", "-euo", "pipefail", "-c", block.code]
    proc = subprocess.Popen(
        argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise AssertionError(f"{block.id}: still running after {BLOCK_TIMEOUT_S} s\n{out}") from None
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
    return subprocess.CompletedProcess(argv, proc.returncode, out)


BLOCKS = all_blocks()


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.parse_only], ids=lambda b: b.id)
def test_parse_only_block(block: Block):
    check_parse_only(block)


@pytest.mark.slow
@pytest.mark.parametrize("block", [b for b in BLOCKS if not b.parse_only], ids=lambda b: b.id)
def test_block_runs(block: Block, tmp_path: Path):
    done = run_block(block, tmp_path)
    assert done.returncode == 0, (
        f"{block.id} exited {done.returncode}:\n{block.code}\n--- output:\n{done.stdout}"
    )


def anchor(heading: str) -> str:
    """GitHub's id for a heading: lower case, punctuation but hyphens dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors_of(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {anchor(line.lstrip("#")) for line in text.splitlines() if line.startswith("#")}


@pytest.mark.parametrize("page", doc_pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_name_existing_files_and_headings(page: Path):
    broken = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):
            continue  # http:, https:, mailto:
        path, _, fragment = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists() or (fragment and file.suffix == ".md" and fragment not in anchors_of(file)):
            broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


def test_blocks_are_found(tmp_path: Path):
    page = tmp_path / "page.md"
    page.write_text(
        "text\n```bash\necho run\n```\n\n<!-- doc: parse-only -->\n\n```python\nx = 1\n```\n"
        "```\nplain\n```\n",
        encoding="utf-8",
    )
    found = blocks_of(page.read_text(), "page.md")
    assert [(b.line, b.language, b.parse_only) for b in found] == [(2, "bash", False), (8, "python", True)]


def test_commands_are_split_at_shell_operators():
    code = "navsim serve --port 1 &\ncurl -s x | head  # a comment\nmake \\\n  test && echo ok\n"
    assert commands_of(code) == [
        ["navsim", "serve", "--port", "1"], ["curl", "-s", "x"], ["head"], ["make", "test"], ["echo", "ok"],
    ]  # fmt: skip


def test_parse_only_catches_a_bad_flag():
    with pytest.raises(AssertionError, match="refuses"):
        parse_command(["navsim", "eval", "--navigator", "oracle", "--no-such-flag", "--out", "x"])
    with pytest.raises(AssertionError, match="no module"):
        parse_command(["python", "-m", "navsim.no_such_module"])
    with pytest.raises(AssertionError, match="parser refuses"):
        parse_command(["python", "-m", "bench.episodes", "--no-such-flag"])
    parse_command(["python", "-m", "bench.episodes", "--quick", "--workers", "2"])
