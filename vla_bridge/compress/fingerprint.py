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
        index = torch.linspace(0, flat.numel() - 1, min(SAMPLES_PER_TENSOR, flat.numel()), device=flat.device)
        sample = flat[index.long()].double().cpu().numpy()
        digest.update(sample.tobytes())
    return digest.hexdigest()
