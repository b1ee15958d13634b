"""The checks every server applies to a request before using it (the HTTP and NaVILA TCP navigator
servers, and the evaluation service): JSON of bounded nesting depth and bounded numbers, and text that is
fit to name a file. Each failure is a RequestError, a 4xx naming the field, never a server error: a
parser's recursion limit, an integer too long to convert or a NUL byte handed to the file system would
otherwise surface as a 500 or a dropped connection."""

from __future__ import annotations

import json
import math
import re

import numpy as np

#: deeper than any request of these protocols (theirs are 2 or 3 levels deep)
MAX_JSON_DEPTH = 32
#: characters of one JSON number: a float's 17 significant digits, sign and exponent, with room to spare
MAX_NUMBER_CHARS = 40
#: characters of a text that names a file or folder (Linux's PATH_MAX)
MAX_PATH_CHARS = 4096
#: bytes of one component of such a name (Linux's NAME_MAX)
MAX_NAME_BYTES = 255
#: the control characters (C0 and DEL), which no name of a file or folder may hold
_CONTROL_CLASS = r"\x00-\x1f\x7f"
#: text without control characters, as a JSON Schema (ECMA 262) and Python pattern
NO_CONTROL_PATTERN = f"^[^{_CONTROL_CLASS}]*$"
#: such a text with more than white space (a name that is not blank), in both dialects too
NAME_PATTERN = f"^[^{_CONTROL_CLASS}]*[^\\s{_CONTROL_CLASS}][^{_CONTROL_CLASS}]*$"
_CONTROL = re.compile(f"[{_CONTROL_CLASS}]")
#: every byte but brackets and quotes, dropped from a body to measure its nesting
_NOT_STRUCTURE = bytes(sorted(set(range(256)) - set(b'[]{}"')))
_STRING = re.compile(rb'"[^"]*"')
_OPEN, _CLOSE = np.frombuffer(b"[{", np.uint8), np.frombuffer(b"]}", np.uint8)
#: a JSON escape of a UTF-16 surrogate; only a body holding one can decode to a lone surrogate
_SURROGATE_ESCAPE = re.compile(rb"\\u[dD][89a-fA-F]")


class RequestError(Exception):
    """A request a server refuses; ``status`` is the HTTP status, ``detail`` names the bad field."""

    def __init__(self, status: int, detail: str):
        super().__init__(detail)
        self.status, self.detail = status, detail


def json_depth(body: bytes) -> int:
    """The deepest nesting of arrays and objects in a JSON text, counted without parsing it: escaped
    backslashes and quotes are dropped, then all but brackets and quotes, then the strings (where
    brackets mean nothing); what is left is the bracket skeleton, short even for megabytes of frames."""
    skeleton = body.replace(b"\\\\", b"").replace(b'\\"', b"").translate(None, _NOT_STRUCTURE)
    codes = np.frombuffer(_STRING.sub(b"", skeleton), np.uint8)
    brackets = codes[np.isin(codes, _OPEN) | np.isin(codes, _CLOSE)]
    if brackets.size == 0:
        return 0
    steps = np.where(np.isin(brackets, _OPEN), 1, -1).astype(np.int32)
    return int(np.cumsum(steps).max())


def _number(text: str, convert):
    if len(text) > MAX_NUMBER_CHARS:
        raise RequestError(422, f"a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})")
    value = convert(text)
    if isinstance(value, float) and not math.isfinite(value):
        raise RequestError(422, f"number {text} is out of range")
    return value


def _constant(name: str):
    raise RequestError(422, f"{name} is not a JSON number")


def _not_unicode(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _lone_surrogate(value: object, where: str) -> str | None:
    """Where in `value` a string or key holds a lone UTF-16 surrogate (JSON lets ``"\\ud800"`` through;
    such text cannot be encoded, so a file name, a database row or an answer echoing it would fail)."""
    if isinstance(value, str):
        return where if _not_unicode(value) else None
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        if isinstance(key, str) and _not_unicode(key):
            return f"{where}: key {ascii(key)}"
        found = _lone_surrogate(item, f"{where}.{key}" if isinstance(key, str) else f"{where}[{key}]")
        if found is not None:
            return found
    return None


def parse_json(body: bytes, max_depth: int = MAX_JSON_DEPTH) -> object:
    """The JSON value of a request body: RequestError 400 when it is not JSON, 422 when it nests deeper
    than `max_depth`, holds a number too long, out of float range, NaN or Infinity, or a string or key
    with a lone UTF-16 surrogate (not Unicode text)."""
    if isinstance(body, str):
        body = body.encode("utf-8")
    depth = json_depth(body)
    if depth > max_depth:
        raise RequestError(422, f"body nests {depth} levels deep (at most {max_depth})")
    try:
        value = json.loads(
            body,
            parse_int=lambda t: _number(t, int),
            parse_float=lambda t: _number(t, float),
            parse_constant=_constant,
        )
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(400, f"body is not JSON: {exc}") from None
    except RecursionError:  # json_depth saw less nesting than the parser did: still the client's body
        raise RequestError(422, f"body nests deeper than {max_depth} levels") from None
    found = _lone_surrogate(value, "body") if _SURROGATE_ESCAPE.search(body) else None
    if found is not None:
        raise RequestError(422, f"{found}: holds a lone UTF-16 surrogate (\\uD800-\\uDFFF), not Unicode text")
    return value


def path_text_problem(text: str) -> str | None:
    """Why `text` cannot name a file or folder (a NUL or another control character, over-long), else None."""
    if len(text) > MAX_PATH_CHARS:
        return f"longer than {MAX_PATH_CHARS} characters"
    if any(len(part.encode("utf-8", "surrogatepass")) > MAX_NAME_BYTES for part in text.split("/")):
        return f"has a path component longer than {MAX_NAME_BYTES} bytes"
    bad = _CONTROL.search(text)
    if bad is not None:
        return f"holds the control character {bad.group()!r}"
    return None


def check_path_text(text: str, field: str) -> str:
    """`text` if it can name a file; RequestError 422 naming `field` otherwise."""
    problem = path_text_problem(text)
    if problem is not None:
        raise RequestError(422, f"{field}: {problem}")
    return text
