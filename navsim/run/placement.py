"""Which GPU each variant's navigator server runs on: a pure function of the GPUs' free memory and the
variants' sizes, so that it is tested without GPUs.

Servers are placed largest first, each on the GPU with the most memory still free (worst-fit
decreasing), which spreads them evenly over GPUs of equal size. A variant is never split across GPUs.
Variants that do not all fit at once are served in rounds: a round's servers run together, and the next
round starts when their episodes are done. A variant larger than every GPU's free memory is refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

GIB = 2**30


@dataclass(frozen=True)
class Device:
    """A GPU as the run sees it: its name (``cuda:1``, PyTorch's numbering) and its free memory."""

    name: str
    free_bytes: int


#: a round: variant -> the index of its device in the devices placed on
Round = dict[str, int]


class PlacementError(ValueError):
    """A variant fits on no device, or there is no device: the message names the sizes, in one line."""


def gib(n_bytes: int) -> str:
    return f"{n_bytes / GIB:.2f} GiB"


def place(devices: Sequence[Device], sizes: Mapping[str, int]) -> list[Round]:
    """The rounds of servers, in order, each mapping its variants to device indices; every variant of
    `sizes` is in exactly one round. Ties go to the variant given first, and to the device with fewer
servers, then to the lower index."""
    if not devices:
        raise PlacementError("no GPU to place the navigator servers on")
    if any(d.free_bytes < 0 for d in devices) or any(s < 0 for s in sizes.values()):
        raise PlacementError("free memory and variant sizes must be >= 0 bytes")
    largest = max(d.free_bytes for d in devices)
    too_big = [v for v, size in sizes.items() if size > largest]
    if too_big:
        needs = ", ".join(f"{v} needs {gib(sizes[v])}" for v in too_big)
        free = ", ".join(f"{d.name} {gib(d.free_bytes)}" for d in devices)
        raise PlacementError(f"a variant fits on no GPU ({needs}; free: {free})")
    waiting = sorted(sizes, key=lambda v: -sizes[v])  # stable: ties keep the given order
    rounds: list[Round] = []
    while waiting:
        free = [d.free_bytes for d in devices]
        count = [0] * len(devices)
        placed: Round = {}
        for variant in waiting:
            best = max(range(len(free)), key=lambda i: (free[i], -count[i], -i))
            if sizes[variant] <= free[best]:
                placed[variant] = best
                free[best] -= sizes[variant]
                count[best] += 1
        rounds.append(placed)
        waiting = [v for v in waiting if v not in placed]
    return rounds
