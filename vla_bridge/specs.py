"""Navigator spec strings -> navigators. The grammar (what ``navsim --navigator`` and ``navsim navigator
serve`` accept)::

    oracle                  geodesic oracle (needs privileged state; cannot be served)
    teacher                 the reference VLA's demonstration teacher (privileged, as the oracle)
    forward[:CM]            always ``move forward CM cm`` (25 by default)
    random[:SEED]           uniform over NaVILA's actions, seeded (0 by default)
    hf:PATH                 a local Hugging Face image-text-to-text checkpoint
    reference               the reference VLA shipped in vla_bridge/reference/checkpoint
    http://HOST:PORT        our HTTP navigator server (https:// too)
    navila-tcp://HOST:PORT  a NaVILA-Bench VLM server (or ours speaking its protocol)

Keyword options go to the navigator's constructor (``device``, ``dtype``, ``token``, ``read_timeout_s``,
...). Heavy modules (torch, transformers, httpx) are imported only by the specs that need them.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

from vla_bridge.errors import NavigatorSpecError
from vla_bridge.navigator import Navigator

#: the bearer token an ``http://`` navigator sends when no ``token`` option is given
TOKEN_ENV = "LEGNAV_NAVIGATOR_TOKEN"
SPEC_FORMS = (
    "oracle",
    "teacher",
    "forward[:CM]",
    "random[:SEED]",
    "hf:PATH",
    "reference",
    "http://HOST:PORT",
    "navila-tcp://HOST:PORT",
)


def _int(spec: str, part: str, what: str) -> int:
    try:
        return int(part)
    except ValueError:
        raise NavigatorSpecError(f"{spec!r}: {what} {part!r} is not an integer") from None


def _host_port(spec: str) -> tuple[str, int]:
    try:
        parts = urlsplit(spec)
        host, port = parts.hostname, parts.port
    except ValueError as exc:  # urlsplit's own message names the bad port
        raise NavigatorSpecError(f"{spec!r}: {exc}") from None
    if not host:
        raise NavigatorSpecError(f"{spec!r}: missing HOST in {parts.scheme}://HOST:PORT")
    if port is None:
        raise NavigatorSpecError(f"{spec!r}: missing PORT in {parts.scheme}://HOST:PORT")
    if parts.path not in ("", "/"):
        raise NavigatorSpecError(f"{spec!r}: unexpected path {parts.path!r} after HOST:PORT")
    return host, port


def _build(spec: str, kind: str, factory: Callable, *args, **options):
    """``factory(*args, **options)``, options checked against its signature first so that a typo names
    itself (and a TypeError from inside the navigator is not mistaken for one)."""
    try:
        inspect.signature(factory).bind(*args, **options)
    except TypeError as exc:
        raise NavigatorSpecError(f"{spec!r}: bad options {sorted(options)} for {kind}: {exc}") from None
    return factory(*args, **options)


def reference_checkpoint() -> Path:
    """The reference VLA's checkpoint folder; NavigatorSpecError when it has not been built/shipped."""
    from vla_bridge.reference import checkpoint_path

    path = checkpoint_path()
    if not (path / "config.json").is_file():
        raise NavigatorSpecError(f"'reference': no reference checkpoint at {path} (config.json missing)")
    return path


def make_navigator(spec: str, **options) -> Navigator:
    """The navigator a spec string names (grammar in the module docstring)."""
    if not isinstance(spec, str) or not spec.strip():
        raise NavigatorSpecError(f"empty navigator spec; expected one of {', '.join(SPEC_FORMS)}")
    spec = spec.strip()
    kind, _, arg = spec.partition(":")
    if kind == "oracle" and not arg:
        from vla_bridge.oracle import OracleConfig, OracleNavigator

        return OracleNavigator(_build(spec, kind, OracleConfig, **options))
    if kind == "teacher" and not arg:
        from vla_bridge.teacher import PursuitTeacher, TeacherConfig

        return PursuitTeacher(_build(spec, kind, TeacherConfig, **options))
    if kind == "forward":
        from vla_bridge.baselines import ForwardOnlyNavigator

        if arg:
            options["amount_cm"] = _int(spec, arg, "forward step (cm)")
        return _build(spec, kind, ForwardOnlyNavigator, **options)
    if kind == "random":
        from vla_bridge.baselines import RandomNavigator

        seed = _int(spec, arg, "seed") if arg else 0
        return _build(spec, kind, RandomNavigator, seed, **options)
    if kind == "hf":
        if not arg:
            raise NavigatorSpecError(f"{spec!r}: missing PATH in hf:PATH")
        path = Path(arg).expanduser()
        if not path.is_dir():
            raise NavigatorSpecError(f"{spec!r}: {path} is not a directory")
        from vla_bridge.hf import HFNavigator

        return _build(spec, kind, HFNavigator, path, **options)
    if kind == "reference" and not arg:
        from vla_bridge.hf import HFNavigator

        return _build(spec, kind, HFNavigator, reference_checkpoint(), **options)
    if kind in ("http", "https"):
        from vla_bridge.remote.http_client import HTTPNavigator

        _host_port(spec)
        options.setdefault("token", os.environ.get(TOKEN_ENV))
        return _build(spec, kind, HTTPNavigator, spec, **options)
    if kind == "navila-tcp":
        from vla_bridge.remote.navila_tcp import NavilaTCPNavigator

        host, port = _host_port(spec)
        return _build(spec, kind, NavilaTCPNavigator, host, port, **options)
    raise NavigatorSpecError(f"{spec!r}: unknown navigator {kind!r}; expected one of {', '.join(SPEC_FORMS)}")
