"""A base model's fingerprint: what a saved variant checks before it is loaded onto a model.

Hashing every weight of a 7B model takes seconds, so the digest covers every tensor's name, shape and
dtype plus an evenly strided sample of its values: enough to tell two checkpoints apart.
"""

from __future__ import annotations

import hashlib

import torch
from torch import nn

#: values sampled per tensor
SAMPLES_PER_TENSOR = 1024


@torch.no_grad()
def model_fingerprint(model: nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in model.state_dict(keep_vars=False).items():
        digest.update(f"{name}|{tuple(tensor.shape)}|{tensor.dtype}".encode())
        flat = tensor.reshape(-1)
        if flat.numel() == 0:
            continue
        count = min(SAMPLES_PER_TENSOR, flat.numel())
        # integer arithmetic: float32 linspace rounds past the end of tensors of 10^7+ elements
        index = torch.arange(count, device=flat.device) * (flat.numel() - 1) // max(count - 1, 1)
        sample = flat[index].double().cpu().numpy()
        digest.update(sample.tobytes())
    return digest.hexdigest()
