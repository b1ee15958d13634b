"""Where a run's navigator servers go: the GPUs this machine shows (or those `gpus` keeps), each
variant's estimated size, and the plan `placement.place` makes of them; one round of one server per
variant, in turn, on the CPU.

GPUs are counted by PyTorch, which honours CUDA_VISIBLE_DEVICES, and their free memory is read in a
short-lived process: one that reads it holds a CUDA context on every GPU, which the run's process then
would for the whole run. `FAKE_GPUS_ENV` declares GPUs instead (the process layout of a multi-GPU run,
tested on a machine without them): their servers are placed as on GPUs and compute on the CPU.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from navsim.run.placement import Device, PlacementError, place
from scenes.errors import Fix, InputError

#: comma-separated free bytes of GPUs to pretend exist, e.g. 8000000000,8000000000; empty: none (tests only)
FAKE_GPUS_ENV = "LEGNAV_FAKE_GPUS"
#: what a server needs beyond its weights, counted per server: its CUDA context and the activations of
#: one batch of queries; a server that needs more fails the run with its log, out of memory
SERVER_RESERVE_BYTES = 2 * 2**30
_PROBE = (
    "import json, torch\n"
    "print(json.dumps([torch.cuda.mem_get_info(i)[0] for i in range(torch.cuda.device_count())]))"
)


@dataclass(frozen=True)
class Slot:
    """One variant's server: its PyTorch device, and the GPU it is placed on (None on the CPU), which
    its process alone sees, as CUDA_VISIBLE_DEVICES."""

    variant: str
    device: str  # cpu | cuda
    gpu: str | None = None  # cuda:1
    visible_devices: str | None = None


#: rounds of servers, each round's up together
ServerPlan = tuple[tuple[Slot, ...], ...]


def fake_gpus() -> tuple[Device, ...] | None:
    """The GPUs `FAKE_GPUS_ENV` declares, None where it is unset."""
    text = os.environ.get(FAKE_GPUS_ENV)
    if text is None:
        return None
    try:
        free = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        expected = "expected comma-separated free bytes, e.g. 8000000000,8000000000"
        raise InputError(f"{FAKE_GPUS_ENV}={text!r}: {expected}") from None
    return tuple(Device(f"cuda:{i}", b) for i, b in enumerate(free))


def visible_gpus() -> tuple[Device, ...]:
    """The GPUs PyTorch sees here with their free memory (the fake ones where declared)."""
    fake = fake_gpus()
    if fake is not None:
        return fake
    import torch

    if torch.cuda.device_count() == 0:
        return ()
    probe = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        tail = " ".join(probe.stderr.split()[-40:])
        raise InputError(f"the GPUs' free memory could not be read: {tail}")
    return tuple(Device(f"cuda:{i}", b) for i, b in enumerate(json.loads(probe.stdout)))


def chosen_gpus(devices: Sequence[Device], gpus: Sequence[int]) -> tuple[int, ...]:
    """PyTorch's numbers of the GPUs `gpus` names (all of them where it names none); a number this
    machine has no GPU of is the user's error, in one line."""
    missing = [g for g in gpus if g >= len(devices)]
    if missing:
        shown = ", ".join(str(i) for i in range(len(devices))) or "none"
        raise InputError(
            f"gpus {','.join(map(str, gpus))}: no GPU {', '.join(map(str, missing))} here "
            f"(PyTorch sees {len(devices)}: {shown})"
        )
    return tuple(gpus) or tuple(range(len(devices)))


def server_bytes(navigator: str) -> int:
    """What one variant's server holds on its GPU, estimated before any is built: the dense model's
    weights in the dtype it runs in on a GPU (a server loads the dense model, then installs or builds the
    variant on it) and SERVER_RESERVE_BYTES. Navigators without a model (the baselines, plugins) count
    the reserve alone."""
    from vla_bridge.specs import model_skeleton_of

    target = model_skeleton_of(navigator)
    if target is None:
        return SERVER_RESERVE_BYTES
    from vla_bridge.hf import resolve_dtype

    skeleton, dtype = target
    element = resolve_dtype(dtype, "cuda").itemsize
    weights = sum(p.numel() * element for p in skeleton.parameters())
    weights += sum(b.numel() * b.element_size() for b in skeleton.buffers())
    return weights + SERVER_RESERVE_BYTES


def visible_devices_value(index: int) -> str:
    """CUDA_VISIBLE_DEVICES for a process that is to see only PyTorch's GPU `index` of this process."""
    inherited = os.environ.get("CUDA_VISIBLE_DEVICES")
    if inherited is None:
        return str(index)
    return [part.strip() for part in inherited.split(",")][index]


def server_plan(mode: str, navigator: str, variants: Sequence[str], gpus: Sequence[int] = ()) -> ServerPlan:
    """The rounds of servers of a run (`mode` auto, cpu or cuda): on the GPUs for `cuda`, and for `auto`
    with a model navigator where there are GPUs (a baseline's server computes nothing on one). InputError,
    in one line, where the GPUs asked for are not here or a variant fits on none of them."""
    from vla_bridge.specs import MODEL_KINDS, spec_kind

    on_cpu = tuple((Slot(v, "cpu"),) for v in variants)
    if mode == "cpu" or (mode == "auto" and spec_kind(navigator) not in MODEL_KINDS):
        return on_cpu
    devices = visible_gpus()
    if not devices and mode == "auto":
        return on_cpu
    if not devices:
        raise InputError(
            "a navigator server on CUDA was asked for, but PyTorch sees no CUDA device here",
            Fix("navigator_server", ("auto", "cpu")),
        )
    numbers = chosen_gpus(devices, gpus)
    try:
        rounds = place([devices[g] for g in numbers], dict.fromkeys(variants, server_bytes(navigator)))
    except PlacementError as exc:
        raise InputError(f"navigator {navigator!r}: {exc}") from exc
    compute = "cpu" if fake_gpus() is not None else "cuda"
    return tuple(
        tuple(
            Slot(v, compute, devices[numbers[i]].name, visible_devices_value(numbers[i]))
            for v, i in placed.items()
        )
        for placed in rounds
    )


def describe(plan: ServerPlan) -> str:
    """The plan in one line for the log: each round's variants and their devices."""
    return "; ".join(", ".join(f"{s.variant} on {s.gpu or s.device}" for s in servers) for servers in plan)
