"""`navsim.runner.run_eval`, the import path scripts written for navsim's first layout use: the same
names as navsim.api, which is the documented one."""

from __future__ import annotations

from navsim.api import EvalSpec, RunSummary, run_eval

__all__ = ["EvalSpec", "RunSummary", "run_eval"]
