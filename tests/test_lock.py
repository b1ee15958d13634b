"""The install's lock (constraints/lock.txt): what is installed is what it pins, and what it pins meets
pyproject.toml's ranges and constraints/cpu.txt's deliberate pins."""

import hashlib
import sysconfig
import tomllib
from importlib import metadata

from packaging.markers import default_environment
from packaging.requirements import Requirement

from tools.lock import CONSTRAINTS, EXTRAS, LOCK, REPO, canonical, lock_text, read_lock

PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _installed() -> dict[str, str]:
    """The environment's distributions (its site-packages, not PYTHONPATH), less the editable project."""
    folders = sorted({sysconfig.get_paths()[key] for key in ("purelib", "platlib")})
    found = {canonical(d.metadata["Name"]): d.version for d in metadata.distributions(path=folders)}
    found.pop(canonical(PROJECT["name"]), None)
    return found


def test_every_installed_distribution_is_pinned_by_the_lock_at_its_version():
    pins, installed = read_lock(), _installed()
    unpinned = sorted(f"{name} {version}" for name, version in installed.items() if name not in pins)
    moved = sorted(
        f"{name} {version} (lock: {pins[name]})"
        for name, version in installed.items()
        if name in pins and pins[name] != version
    )
    absent = sorted(f"{name} {version}" for name, version in pins.items() if name not in installed)
    assert not unpinned, f"installed but not in {LOCK.name} (make lock, then make install): {unpinned}"
    assert not moved, f"installed at another version than {LOCK.name} pins (make install): {moved}"
    assert not absent, f"pinned by {LOCK.name} but not installed (make install): {absent}"


def _requirements() -> list[Requirement]:
    """What the install asks for on this machine: the dependencies, the installed extras, cpu.txt's pins."""
    wanted = [Requirement(r) for r in PROJECT["dependencies"]]
    for extra in EXTRAS:
        wanted += [Requirement(r) for r in PROJECT["optional-dependencies"][extra]]
    for line in CONSTRAINTS.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            wanted.append(Requirement(line))
    return [r for r in wanted if r.marker is None or r.marker.evaluate(default_environment())]


def test_the_lock_meets_pyproject_ranges_and_the_constraints():
    pins = read_lock()
    locked = {r: pins.get(canonical(r.name)) for r in _requirements()}
    unmet = [
        f"{r} (lock: {version or 'absent'})"
        for r, version in locked.items()
        if version is None or not r.specifier.contains(version, prereleases=True)
    ]
    assert not unmet, f"{LOCK.name} is stale (make lock): {unmet}"


def test_a_lock_pins_and_hashes_each_distribution_but_the_project(tmp_path):
    wheel = tmp_path / "local_pkg-1.0-py3-none-any.whl"
    wheel.write_bytes(b"a local wheel")

    def item(name, version, url, hashes=None):
        info = {"url": url, "archive_info": {"hashes": hashes}} if hashes else {"url": url, "dir_info": {}}
        return {"metadata": {"name": name, "version": version}, "download_info": info}

    report = {
        "environment": {
            "python_full_version": "3.11.7",
            "sys_platform": "linux",
            "platform_machine": "x86_64",
        },
        "install": [
            item("Zed_Pkg", "2.0", "https://example.org/zed_pkg-2.0.whl", {"sha256": "ab" * 32}),
            item("my-project", "0.1", f"file://{tmp_path}"),
            item("local.pkg", "1.0", f"file://{wheel}"),
        ],
    }
    text = lock_text(report, "My_Project")
    lock = tmp_path / "lock.txt"
    lock.write_text(text)
    assert read_lock(lock) == {"local-pkg": "1.0", "zed-pkg": "2.0"}
    assert "my-project" not in text and "CPython 3.11.7 on linux x86_64" in text
    assert f"--hash=sha256:{hashlib.sha256(b'a local wheel').hexdigest()}" in text
    assert f"--hash=sha256:{'ab' * 32}" in text
    assert text.index("local-pkg==") < text.index("zed-pkg==")
