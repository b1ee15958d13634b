"""Errors a navigator raises; the engine records them as that episode's error instead of crashing a batch."""

from __future__ import annotations


class NavigatorError(RuntimeError):
    """A navigator could not answer: a dead or hanging server, a refused request, a model that failed."""


class NavigatorSpecError(ValueError):
    """A navigator spec string (``oracle``, ``hf:PATH``, ``http://HOST:PORT`` ...) that cannot be used."""
