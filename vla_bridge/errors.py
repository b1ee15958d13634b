"""Errors a navigator raises; the engine records them as that episode's error instead of crashing a batch."""

from __future__ import annotations

from scenes.errors import InputError


class NavigatorError(RuntimeError):
    """A navigator could not answer: a dead or hanging server, a refused request, a model that failed."""


class NavigatorSpecError(InputError):
    """A navigator spec string (``oracle``, ``hf:PATH``, ``http://HOST:PORT`` ...) that cannot be used."""
