"""Everything between a navigator and the simulator: NaVILA's text protocol, the Navigator interface,
model-free baselines, Hugging Face models, remote navigators, and the compression toolkit (compress/).

``make_navigator`` and ``serve`` are loaded on first use, so that importing the package stays light."""

from __future__ import annotations

import importlib

_LAZY = {"make_navigator": "vla_bridge.specs", "serve": "vla_bridge.remote.serve"}
__all__ = list(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'vla_bridge' has no attribute {name!r}")
