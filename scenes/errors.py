"""The one error type for input a user can fix (a file, a record, an option), as opposed to a bug.

Loaders raise it (or wrap a library's error in it) with a message that names the file, the record and
the field; `navsim` prints such errors as one or two lines without a traceback. It lives in `scenes`,
the package the others build on, so all four packages can raise it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Fix:
    """The option that fixes an error and the values it takes, e.g. convention: habitat or zup_wxyz."""

    option: str
    values: tuple[str, ...]

    def python(self) -> str:
        return f"pass {self.option}=" + " or ".join(repr(v) for v in self.values)

    def cli(self) -> str:
        return f"pass --{self.option.replace('_', '-')} " + " or ".join(self.values)


class InputError(ValueError):
    """Input that cannot be used; `str()` is the message with the fix in Python's terms, `cli_message()`
    with the command line's option names."""

    def __init__(self, message: str, fix: Fix | None = None):
        super().__init__(message if fix is None else f"{message}: {fix.python()}")
        self.message = message
        self.fix = fix

    def cli_message(self) -> str:
        return self.message if self.fix is None else f"{self.message}: {self.fix.cli()}"
