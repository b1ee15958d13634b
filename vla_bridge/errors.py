"""Errors a navigator raises; the engine records them as that episode's error instead of crashing a batch."""

from __future__ import annotations

from scenes.errors import InputError


class NavigatorError(RuntimeError):
    """A navigator could not answer: a dead or hanging server, a refused request, a model that failed."""


class NavigatorUnreachable(NavigatorError):
    """A remote navigator's server could not be reached or did not answer in time: the link failed, not
    the model, so an episode it ends is run again when its run resumes."""


class NavigatorSpecError(InputError):
    """A navigator spec string (``oracle``, ``hf:PATH``, ``http://HOST:PORT`` ...) that cannot be used."""
