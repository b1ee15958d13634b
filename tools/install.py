"""`make install`'s steps: the lock into the venv with uv, the project editable on top, then byte-compiled.

uv installs the lock's files in parallel (pip, one at a time, took about 80 s of a fresh install here, uv
about 20 s); pip installs uv itself, hash-checked from the lock. uv does not read pip's configuration, so
the indexes, local wheels and certificates pip is configured with on this machine are passed to it
(`uv_options`): the install sees the files `make lock`'s pip resolver saw, and the hashes prove it. pip's
constraint files are not (uv takes only exact pins beside hashes): that resolver applied them already.
Byte-compiling matters where PYTHONDONTWRITEBYTECODE is set, as on many CI machines: no import writes a
.pyc there, and every process would compile torch and transformers again.

Run with the venv's Python: `python -m tools.install` (stdlib only, as nothing is installed yet)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

from tools.lock import LOCK, PIN, REPO, canonical

INSTALLER = "uv"
#: what is byte-compiled besides the venv's packages
PROJECT_DIRS = ("navsim", "scenes", "locomotion", "vla_bridge", "bench", "tests", "tools")
#: the packages' own test suites, which nothing imports, are not byte-compiled (8 of the 35 s it took here)
NOT_COMPILED = r"site-packages[/\\].*[/\\]tests?[/\\]"
#: pip configuration keys whose values are lists (whitespace-separated in `pip config list`)
_LISTS = {"extra-index-url": "--extra-index-url", "find-links": "--find-links"}
_SETTING = re.compile(r"^(?P<scope>[^.\s]*)\.(?P<key>[a-z-]+)='(?P<value>.*)'$")
#: pip's scopes, weakest first (`:env:` is PIP_* variables)
_SCOPES = ("global", "install", ":env:")


def pip_settings(listing: str) -> dict[str, str]:
    """`pip config list` output -> key: value, the strongest scope winning as in pip."""
    found: dict[str, dict[str, str]] = {}
    for line in listing.splitlines():
        match = _SETTING.match(line.strip())
        if match and match["scope"] in _SCOPES:
            found.setdefault(match["key"], {})[match["scope"]] = match["value"]
    return {key: next(by[s] for s in reversed(_SCOPES) if s in by) for key, by in found.items()}


def uv_options(settings: Mapping[str, str]) -> tuple[list[str], dict[str, str]]:
    """uv's arguments and environment for pip's settings: the same sources, trust and timeouts."""
    args: list[str] = []
    env: dict[str, str] = {}
    if settings.get("index-url"):
        args += ["--index-url", settings["index-url"]]
    for key, flag in _LISTS.items():
        for value in settings.get(key, "").split():
            args += [flag, value]
    for host in settings.get("trusted-host", "").split():
        args += ["--allow-insecure-host", host]
    if settings.get("no-index", "").lower() in ("1", "true", "yes", "on"):
        args.append("--no-index")
    if settings.get("cert"):
        env["SSL_CERT_FILE"] = settings["cert"]
    if settings.get("proxy"):
        env["HTTPS_PROXY"] = env["HTTP_PROXY"] = settings["proxy"]
    timeout = settings.get("timeout") or settings.get("default-timeout")
    if timeout:
        env["UV_HTTP_TIMEOUT"] = timeout
    # pip takes the best match over all its sources; uv, by default, the first index that has the name
    args += ["--index-strategy", "unsafe-best-match"]
    return args, env


def locked_entry(name: str, lock_text: str) -> str:
    """One distribution's requirement lines (pin and hashes) from the lock, for pip to install it alone."""
    lines = lock_text.splitlines()
    for i, line in enumerate(lines):
        pin = PIN.match(line)
        if pin and canonical(pin.group(1)) == canonical(name):
            entry = [line]
            while entry[-1].endswith("\\"):
                entry.append(lines[i + len(entry)])
            return "\n".join(entry) + "\n"
    raise SystemExit(f"make install: {LOCK.relative_to(REPO)} pins no {name} (make lock regenerates it)")


def _run(command: list[str], env: Mapping[str, str] | None = None, hint: str = "") -> None:
    print("+", shlex.join(command), flush=True)
    if subprocess.run(command, env={**os.environ, **(env or {})}, cwd=REPO).returncode:
        raise SystemExit(f"make install: {Path(command[0]).name} {command[1:3]} failed{hint}")


def main() -> None:
    python = sys.executable
    uv = str(Path(python).with_name(INSTALLER))
    with tempfile.NamedTemporaryFile("w", suffix=".txt") as pins:
        pins.write(locked_entry(INSTALLER, LOCK.read_text()))
        pins.flush()
        _run([python, "-m", "pip", "install", "-q", "--require-hashes", "--no-deps", "-r", pins.name])
    listing = subprocess.run(
        [python, "-m", "pip", "config", "list"], check=True, capture_output=True, text=True
    ).stdout
    args, env = uv_options(pip_settings(listing))
    target = ["--python", python, "--no-deps", *args]
    _run([uv, "pip", "install", "--require-hashes", "-r", str(LOCK), *target], env)
    _run([uv, "pip", "install", "--no-build-isolation", "--editable", ".", *target], env)
    venv_lib = str(Path(python).parents[1] / "lib")
    # as pip does, a file this Python cannot compile (torch ships a 3.12-only one) fails only if imported
    subprocess.run(
        [python, "-m", "compileall", "-q", "-j", "0", "-x", NOT_COMPILED, venv_lib, *PROJECT_DIRS],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        check=False,
    )
    _run([python, "-m", "pip", "check"], hint=f": is {LOCK.name} older than pyproject.toml? make lock")


if __name__ == "__main__":
    main()
