"""`make install` passes uv the sources pip is configured with, installs uv from the lock, and byte-compiles
what is imported."""

import re
import sysconfig
from pathlib import Path

import pytest

from tools.install import INSTALLER, LOCK, NOT_COMPILED, locked_entry, pip_settings, uv_options

LISTING = """\
:env:.find-links='/srv/wheels'
:env:.default-timeout='180'
global.cert='/etc/ssl/certs/ca-certificates.crt'
global.extra-index-url='file:///opt/a/simple file:///opt/b/simple'
global.find-links='/opt/wheels'
global.index-url='https://mirror.example/simple'
install.trusted-host='mirror.example'
"""


def test_pip_settings_take_the_strongest_scope_as_pip_does():
    settings = pip_settings(LISTING)
    assert settings["find-links"] == "/srv/wheels"  # PIP_FIND_LINKS over the config file
    assert settings["extra-index-url"] == "file:///opt/a/simple file:///opt/b/simple"
    assert settings["trusted-host"] == "mirror.example"


def test_uv_gets_the_same_indexes_wheels_trust_and_timeout():
    args, env = uv_options(pip_settings(LISTING))
    pairs = list(zip(args[::2], args[1::2], strict=True))
    assert ("--index-url", "https://mirror.example/simple") in pairs
    assert [v for f, v in pairs if f == "--extra-index-url"] == [
        "file:///opt/a/simple",
        "file:///opt/b/simple",
    ]
    assert [v for f, v in pairs if f == "--find-links"] == ["/srv/wheels"]
    assert ("--allow-insecure-host", "mirror.example") in pairs
    assert ("--index-strategy", "unsafe-best-match") in pairs  # pip's best match over every source
    assert env == {"SSL_CERT_FILE": "/etc/ssl/certs/ca-certificates.crt", "UV_HTTP_TIMEOUT": "180"}


def test_without_pip_configuration_uv_uses_its_defaults_and_pips_index_strategy():
    assert uv_options({}) == (["--index-strategy", "unsafe-best-match"], {})
    assert "--no-index" in uv_options({"no-index": "true"})[0]


def test_the_installer_comes_from_the_lock_pinned_and_hashed():
    entry = locked_entry(INSTALLER, LOCK.read_text())
    pin, digest = entry.splitlines()
    assert pin.startswith(f"{INSTALLER}==") and pin.endswith("\\")
    assert digest.strip().startswith("--hash=sha256:")
    with pytest.raises(SystemExit, match="pins no absent-tool"):
        locked_entry("absent-tool", LOCK.read_text())


def test_byte_compiling_leaves_out_only_the_packages_own_test_suites():
    """Nothing imports a package's tests; its `testing` modules and the project's tests are imported."""
    skipped = re.compile(NOT_COMPILED).search
    site = Path(sysconfig.get_paths()["purelib"])
    assert skipped(str(site / "scipy" / "linalg" / "tests" / "test_basic.py"))
    assert skipped(str(site / "setuptools" / "test" / "test_egg.py"))
    assert not skipped(str(site / "torch" / "testing" / "_internal" / "common_utils.py"))
    assert not skipped(str(site / "numpy" / "testing" / "__init__.py"))
    assert not skipped(str(Path("tests") / "test_install.py"))
