"""Kernel timing on CUDA from graph replays, so that launch and host overhead (cuSPARSELt builds its plan
on the host at every call) do not hide what the kernel costs: used to pick cuSPARSELt's algorithm
(modules.search_alg_id) and by bench.compress."""

from __future__ import annotations

from collections.abc import Callable

import torch


def cuda_graph(fn: Callable[[], object], warmup: int = 2) -> torch.cuda.CUDAGraph:
    """`fn` captured once, after `warmup` calls on a side stream (as capture requires)."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(warmup):
            fn()
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        fn()
    return graph


def graph_seconds(fn: Callable[[], object], reps: int = 20) -> float:
    """Mean seconds of one `fn`, from `reps` replays of its graph between two CUDA events."""
    graph = cuda_graph(fn)
    graph.replay()
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    for _ in range(reps):
        graph.replay()
    end.record()
    end.synchronize()
    return start.elapsed_time(end) / 1000 / reps
