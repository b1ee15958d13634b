"""Calibration statistics of linear inputs, gathered on the fly by forward hooks.

Only running sums are kept (per-input-feature sum of squares for Wanda, X^T X for SparseGPT and EoRA),
never the activations. Two procedures:

* one pass: hooks on every target, one forward over the calibration set (X^T X for all targets at once);
* block-sequential (Wanda's): the inputs of a list of blocks are captured once; each block's targets are
  measured on the still-dense block, compressed, and the block's outputs recomputed and fed to the next,
  so pruned activations propagate. Only one block's hidden states per calibration batch are held.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

Forward = Callable[[nn.Module, Any], Any]


@dataclass
class FeatureStats:
    """Running statistics of one linear's inputs (float32 sums over all calibration tokens)."""

    sq_sum: torch.Tensor
    n_tokens: int = 0
    xtx: torch.Tensor | None = None

    @classmethod
    def empty(cls, d_in: int, device: torch.device, covariance: bool) -> FeatureStats:
        xtx = torch.zeros(d_in, d_in, device=device) if covariance else None
        return cls(torch.zeros(d_in, device=device), 0, xtx)

    def add(self, x: torch.Tensor) -> None:
        rows = x.detach().reshape(-1, x.shape[-1]).float()
        self.sq_sum += rows.square().sum(dim=0)
        if self.xtx is not None:
            self.xtx.addmm_(rows.T, rows)
        self.n_tokens += rows.shape[0]

    def covariance(self) -> torch.Tensor:
        """C = X^T X / N (EoRA's calibration covariance)."""
        if self.xtx is None or self.n_tokens == 0:
            raise ValueError("no covariance was gathered for this layer")
        return self.xtx / self.n_tokens


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, Mapping):
        return {k: _to_device(v, device) for k, v in batch.items()}
    return batch


def default_forward(model: nn.Module, batch: Any) -> Any:
    """`model(**batch)` for a dict of model inputs (what a HF processor returns), `model(batch)` otherwise."""
    device = next(model.parameters()).device
    batch = _to_device(batch, device)
    return model(**batch) if isinstance(batch, Mapping) else model(batch)


class StatsRecorder:
    """Context manager: while open, every forward through `modules` adds its inputs to `stats`."""

    def __init__(self, modules: Mapping[str, nn.Module], covariance: bool) -> None:
        self.modules = dict(modules)
        self.covariance = covariance
        self.stats: dict[str, FeatureStats] = {}
        self._handles: list[torch.utils.hooks.RemovableHandle] = []

    def _hook(self, name: str) -> Callable[..., None]:
        def hook(module: nn.Module, args: tuple[Any, ...]) -> None:
            x = args[0]
            if name not in self.stats:
                self.stats[name] = FeatureStats.empty(x.shape[-1], x.device, self.covariance)
            self.stats[name].add(x)

        return hook

    def __enter__(self) -> StatsRecorder:
        self._handles = [m.register_forward_pre_hook(self._hook(n)) for n, m in self.modules.items()]
        return self

    def __exit__(self, *exc: object) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []


@torch.no_grad()
def run_calibration(model: nn.Module, batches: Iterable[Any], forward: Forward) -> int:
    """Run `forward` over every batch; returns the number of batches."""
    count = 0
    for batch in batches:
        forward(model, batch)
        count += 1
    return count


class _StopForward(Exception):
    """Raised by the capture hook once the first block's inputs are recorded."""


#: kwargs of a transformers decoder layer that carry a KV cache; dropped so replays do not grow it
_CACHE_KWARGS = ("past_key_values", "past_key_value")


@torch.no_grad()
def capture_block_inputs(
    model: nn.Module, first_block: nn.Module, batches: Iterable[Any], forward: Forward
) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
    """The (args, kwargs) `first_block` is called with, per batch; the rest of the model is not run."""
    captured: list[tuple[tuple[Any, ...], dict[str, Any]]] = []

    def hook(module: nn.Module, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        clean = {k: (None if k in _CACHE_KWARGS else v) for k, v in kwargs.items()}
        if "use_cache" in clean:
            clean["use_cache"] = False
        captured.append((args, clean))
        raise _StopForward

    handle = first_block.register_forward_pre_hook(hook, with_kwargs=True)
    try:
        for batch in batches:
            with contextlib.suppress(_StopForward):
                forward(model, batch)
    finally:
        handle.remove()
    return captured


def _main_output(output: Any) -> torch.Tensor:
    return output[0] if isinstance(output, tuple | list) else output


@torch.no_grad()
def replay_block(
    block: nn.Module, inputs: list[tuple[tuple[Any, ...], dict[str, Any]]]
) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
    """Run `block` on each captured input; return the inputs of the next block (hidden states replaced)."""
    out = []
    for args, kwargs in inputs:
        if args:
            hidden = _main_output(block(*args, **kwargs))
            out.append(((hidden, *args[1:]), kwargs))
        else:
            hidden = _main_output(block(**kwargs))
            out.append(((), {**kwargs, "hidden_states": hidden}))
    return out
