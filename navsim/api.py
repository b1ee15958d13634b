"""navsim's Python API: what the command line and the service call, under names that stay where they are
while the rooms behind them move. `run_eval(EvalSpec(...))` runs or resumes a batch and returns its
`RunSummary`; `load_run` reads a run folder back.

    from navsim.api import BUILTIN, DatasetSpec, EvalSpec, run_eval
"""

from __future__ import annotations

from navsim.run.results import load_run
from navsim.run.runner import Progress, RunFailedError, RunSummary, run_eval
from navsim.run.sources import BUILTIN, DatasetSpec
from navsim.run.spec import EvalSpec, eval_spec

__all__ = [
    "BUILTIN",
    "DatasetSpec",
    "EvalSpec",
    "Progress",
    "RunFailedError",
    "RunSummary",
    "eval_spec",
    "load_run",
    "run_eval",
]
