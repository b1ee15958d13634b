"""Whether this machine can join a Ray cluster under Ray's token authentication (Ray's default mode,
RAY_AUTH_MODE=token; RAY_AUTH_MODE=disabled turns it off). The token is the one Ray itself would use,
found as Ray finds it: RAY_AUTH_TOKEN, else the file RAY_AUTH_TOKEN_PATH names, else ~/.ray/auth_token.
Whether there is one is asked of Ray's own token loader (the one `ray start` and `ray.init` use, in
ray._raylet); whether the head accepts it, of the head, through Ray's GCS client. The token's value is
never read here, so it cannot reach a message, a log or run.json. See https://docs.ray.io/en/latest/ray-security/token-auth.html.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Mapping

from scenes.errors import InputError

#: how long the cluster's head may take to answer the check of this machine's token
PROBE_TIMEOUT_S = 5.0
#: the fix for a token that is missing or refused, said in the refusal
TOKEN_FIX = (
    "put the head's token (`ray get-auth-token` on the head) in ~/.ray/auth_token here, in RAY_AUTH_TOKEN, "
    "or in a file RAY_AUTH_TOKEN_PATH names; for a cluster started with RAY_AUTH_MODE=disabled, set "
    "RAY_AUTH_MODE=disabled here too"
)


def token_source(environ: Mapping[str, str]) -> str:
    """Where Ray reads this machine's token from, by name (never the token)."""
    if environ.get("RAY_AUTH_TOKEN"):
        return "RAY_AUTH_TOKEN"
    if environ.get("RAY_AUTH_TOKEN_PATH"):
        return f"RAY_AUTH_TOKEN_PATH={environ['RAY_AUTH_TOKEN_PATH']}"
    return "~/.ray/auth_token"


def check_ray_token(address: str) -> None:
    """A cluster at `address` (HOST:PORT, or auto for one on this machine) that this machine cannot join
    is one InputError naming the fix, before the run starts: no token in token mode, a token the head
    refuses, or a head that wants a token while RAY_AUTH_MODE=disabled here."""
    try:
        from ray._raylet import AuthenticationMode, AuthenticationTokenLoader, get_authentication_mode
        from ray.exceptions import AuthenticationError
    except ImportError:
        return  # the run says the ray extra is missing
    loader = AuthenticationTokenLoader.instance()
    loader.reset_cache()  # the token as it is now, not as an earlier run of this process found it
    try:
        token_mode = get_authentication_mode() == AuthenticationMode.TOKEN
        has_token = loader.has_token(ignore_auth_mode=True)
    except (ValueError, AuthenticationError) as exc:
        raise InputError(f"Ray's token authentication: {str(exc).splitlines()[0]}") from exc
    if token_mode and not has_token:
        raise InputError(
            f"Ray cluster at {address}: token authentication is on (RAY_AUTH_MODE=token, Ray's default) "
            f"and this machine has no token: {TOKEN_FIX}"
        )
    if address != "auto":
        _probe(address, token_mode)


def _probe(address: str, token_mode: bool) -> None:
    """One call to the head's GCS, which checks the token as every later call will."""
    from ray._raylet import GcsClient
    from ray.exceptions import AuthenticationError, RpcError

    try:
        with _stderr_silenced():  # Ray's client logs each refusal itself: the refusal is said once, here
            GcsClient(address=address).internal_kv_exists(b"legnav", b"", timeout=PROBE_TIMEOUT_S)
    except AuthenticationError as exc:
        if token_mode:
            said = f"refused this machine's token (from {token_source(os.environ)})"
        else:
            said = "wants a token, and RAY_AUTH_MODE=disabled here sends none"
        raise InputError(f"the Ray cluster at {address} {said}: {TOKEN_FIX}") from exc
    except RpcError as exc:
        raise InputError(f"{address} answers, but not as a Ray cluster's head: {exc}") from exc


@contextlib.contextmanager
def _stderr_silenced() -> Iterator[None]:
    """File descriptor 2 to /dev/null for the block: Ray's C++ client writes there directly."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
