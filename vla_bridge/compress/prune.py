"""Pruning one weight matrix: magnitude, Wanda and SparseGPT; unstructured or N:M.

Every function takes the (d_out, d_in) weight of a linear and returns a new pruned tensor (the input is not
touched). N:M groups are `m` consecutive input columns of one output row, the layout of PyTorch's 2:4
kernels; `n` of each group are kept. Unstructured pruning zeroes `ratio` of each row (Wanda compares
within a row), except SparseGPT, which picks its mask per column block as the original does.
"""

from __future__ import annotations

import torch

from vla_bridge.compress.spec import SparsityPattern

#: SparseGPT's defaults (IST-DASLab/sparsegpt): column block width and Hessian damping (fraction of mean diag)
SPARSEGPT_BLOCK = 128
SPARSEGPT_DAMP = 0.01


def _check_groups(weight: torch.Tensor, m: int) -> None:
    if weight.ndim != 2:
        raise ValueError(f"expected a (d_out, d_in) weight, got shape {tuple(weight.shape)}")
    if weight.shape[1] % m:
        raise ValueError(f"input dim {weight.shape[1]} is not a multiple of the group size M={m}")


def check_nm(weight: torch.Tensor, n: int, m: int) -> bool:
    """True when every group of `m` consecutive inputs of every row has at most `n` non-zeros."""
    _check_groups(weight, m)
    nonzero = (weight != 0).reshape(weight.shape[0], -1, m).sum(dim=-1)
    return bool((nonzero <= n).all())


def keep_mask(scores: torch.Tensor, pattern: SparsityPattern) -> torch.Tensor:
    """Boolean mask of the weights to keep: the highest scores of each N:M group, or of each row."""
    if pattern.is_nm:
        _check_groups(scores, pattern.m)
        groups = scores.reshape(scores.shape[0], -1, pattern.m)
        top = groups.topk(pattern.n, dim=-1).indices
        mask = torch.zeros_like(groups, dtype=torch.bool).scatter_(-1, top, True)
        return mask.reshape(scores.shape)
    n_drop = int(scores.shape[1] * pattern.ratio)
    drop = scores.topk(n_drop, dim=1, largest=False).indices
    return torch.ones_like(scores, dtype=torch.bool).scatter_(1, drop, False)


def wanda_scores(weight: torch.Tensor, feature_sq_sum: torch.Tensor) -> torch.Tensor:
    """Wanda's score |W_ij| * ||X_j||_2, from the per-input-feature sum of squares over calibration tokens."""
    return weight.abs().float() * feature_sq_sum.float().sqrt().unsqueeze(0)


def prune_magnitude(weight: torch.Tensor, pattern: SparsityPattern) -> torch.Tensor:
    return weight * keep_mask(weight.abs().float(), pattern)


def prune_wanda(weight: torch.Tensor, feature_sq_sum: torch.Tensor, pattern: SparsityPattern) -> torch.Tensor:
    return weight * keep_mask(wanda_scores(weight, feature_sq_sum), pattern)


def inverse_hessian_factor(hessian: torch.Tensor, damp: float) -> torch.Tensor:
    """Upper Cholesky factor of H^-1 (SparseGPT's `Hinv`), with dead inputs and damping handled."""
    h = hessian.double().clone()
    dead = torch.diag(h) == 0
    h[dead, dead] = 1.0
    h.diagonal().add_(damp * torch.diag(h).mean())
    inverse = torch.cholesky_inverse(torch.linalg.cholesky(h))
    return torch.linalg.cholesky(inverse, upper=True).to(hessian.dtype)


def prune_sparsegpt(
    weight: torch.Tensor,
    hessian: torch.Tensor,
    pattern: SparsityPattern,
    *,
    block: int = SPARSEGPT_BLOCK,
    damp: float = SPARSEGPT_DAMP,
) -> torch.Tensor:
    """SparseGPT: prune column by column, updating the not-yet-processed weights to cancel the error.

    `hessian` is X^T X (any positive scale) of the layer's calibration inputs. The N:M mask of a group is
    chosen just before the group is processed, from w^2 / [H^-1]_jj^2 as in the original.
    """
    if pattern.is_nm:
        _check_groups(weight, pattern.m)
        if block % pattern.m:
            raise ValueError(f"SparseGPT block {block} is not a multiple of M={pattern.m}")
    w = weight.float().clone()
    w[:, torch.diag(hessian) == 0] = 0.0
    hinv = inverse_hessian_factor(hessian.float(), damp)
    d_in = w.shape[1]
    for i1 in range(0, d_in, block):
        i2 = min(i1 + block, d_in)
        w1 = w[:, i1:i2].clone()
        err1 = torch.zeros_like(w1)
        hinv1 = hinv[i1:i2, i1:i2]
        diag1 = torch.diag(hinv1)
        saliency = w1.square() / diag1.square().unsqueeze(0)
        if pattern.is_nm:
            drop1 = torch.zeros_like(w1, dtype=torch.bool)
        else:
            threshold = saliency.flatten().sort().values[int(saliency.numel() * pattern.ratio)]
            drop1 = saliency <= threshold
        for i in range(i2 - i1):
            if pattern.is_nm and i % pattern.m == 0:
                group = w1[:, i : i + pattern.m].square() / diag1[i : i + pattern.m].square().unsqueeze(0)
                lowest = group.topk(pattern.m - pattern.n, dim=1, largest=False).indices
                drop1.scatter_(1, i + lowest, True)
            col = w1[:, i]
            kept = torch.where(drop1[:, i], torch.zeros_like(col), col)
            err = (col - kept) / hinv1[i, i]
            w1[:, i:] -= err.unsqueeze(1) * hinv1[i, i:].unsqueeze(0)
            w1[:, i] = kept
            err1[:, i] = err
        w[:, i1:i2] = w1
        w[:, i2:] -= err1 @ hinv[i1:i2, i2:]
    return w.to(weight.dtype)
