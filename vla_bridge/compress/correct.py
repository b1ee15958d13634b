"""Low-rank corrections of a pruned weight: GLUESTICK, EoRA, per-layer ranks, factor storage.

A correction is y = W_p x + A (B^T x) with A (d_out, r) and B (d_in, r).

* GLUESTICK (the paper): top-r SVD of the gap G = W - W_p, A = U_r S_r, B = V_r; minimises ||G - A B^T||_F.
* EoRA: whiten by the calibration covariance C = Q L Q^T: SVD of G Q L^1/2, A = U_r S_r,
  B = Q L^-1/2 V_r; minimises the output error ||(G - A B^T) X^T||_F on the calibration data.
* plain SVD of W itself (the paper's low-rank baseline) is GLUESTICK of W against a zero W_p.

Solvers: `svd` (torch.linalg.svd), `gram` (eigh of the smaller Gram matrix; exact up to rounding and
much faster for the top of the spectrum on a GPU), `randomized` (torch.svd_lowrank; use it with the
error check `check_error=True` against the exact spectrum: the gap of a 2:4 matrix has a flat spectrum).
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import torch

Solver = Literal["svd", "gram", "randomized"]
SOLVERS: tuple[str, ...] = ("svd", "gram", "randomized")
#: torch.svd_lowrank settings: extra columns beyond the rank and power iterations
RANDOMIZED_OVERSAMPLE = 16
RANDOMIZED_NITER = 2
#: eigenvalues of the covariance below this fraction of the largest are clamped before L^-1/2
EORA_EIG_FLOOR = 1e-6
INT8_MAX = 127


@dataclass(frozen=True)
class SpectrumError:
    """How far a (randomized) solve is from the exact one, measured on the matrix it factorized.

    `residual_ratio` is the achieved ||M - A V_r^T||_F over the optimum sqrt(sum of tail singular values^2)
    of M: 1.0 is as good as exact.
    """

    max_rel_singular_error: float
    residual_ratio: float


@dataclass
class LowRank:
    """Factors A (d_out, r), B (d_in, r) of one layer, with the spectrum of the matrix they approximate.

    `spectrum` holds the singular values found (descending, float32 CPU; all of them for exact solvers)
    and `energy` the squared Frobenius norm of that matrix, so the residual at rank k is
    sqrt(energy - sum(spectrum[:k]^2)) (Eckart-Young).
    """

    a: torch.Tensor
    b: torch.Tensor
    spectrum: torch.Tensor
    energy: float
    solver_error: SpectrumError | None = None

    @property
    def rank(self) -> int:
        return self.a.shape[1]

    def truncate(self, rank: int) -> LowRank:
        a, b = self.a[:, :rank].contiguous(), self.b[:, :rank].contiguous()
        return LowRank(a, b, self.spectrum, self.energy, self.solver_error)

    def residual(self, rank: int | None = None) -> float:
        """Optimal approximation error at `rank` (default: own rank) from the spectrum."""
        kept = self.spectrum[: self.rank if rank is None else rank].double().square().sum().item()
        return max(self.energy - kept, 0.0) ** 0.5


def _right_factors(matrix: torch.Tensor, rank: int, solver: Solver) -> tuple[torch.Tensor, torch.Tensor]:
    """(V_r (n, r), singular values found) of `matrix` (m, n), top first."""
    if solver == "svd":
        _, s, vh = torch.linalg.svd(matrix, full_matrices=False)
        return vh[:rank].T, s
    if solver == "randomized":
        _, s, v = torch.svd_lowrank(
            matrix, q=min(rank + RANDOMIZED_OVERSAMPLE, *matrix.shape), niter=RANDOMIZED_NITER
        )
        return v[:, :rank], s
    if solver == "gram":
        m, n = matrix.shape
        if m >= n:
            eigvals, eigvecs = torch.linalg.eigh(matrix.T @ matrix)
            return eigvecs.flip(1)[:, :rank], eigvals.flip(0).clamp_min(0).sqrt()
        eigvals, u = torch.linalg.eigh(matrix @ matrix.T)
        s = eigvals.flip(0).clamp_min(0).sqrt()
        u_r = u.flip(1)[:, :rank]
        return (matrix.T @ u_r) / s[:rank].clamp_min(torch.finfo(s.dtype).tiny), s
    raise ValueError(f"unknown solver {solver!r}: one of {', '.join(SOLVERS)}")


def _spectrum_error(
    matrix: torch.Tensor, a: torch.Tensor, v_r: torch.Tensor, found: torch.Tensor
) -> SpectrumError:
    exact = torch.linalg.svdvals(matrix).double().cpu()
    r = v_r.shape[1]
    rel = ((found[:r].double().cpu() - exact[:r]).abs() / exact[:r].clamp_min(1e-30)).max().item()
    residual = torch.linalg.matrix_norm((matrix - a @ v_r.T).double()).item()
    optimum = exact[r:].square().sum().sqrt().item()
    if optimum > 0:
        return SpectrumError(rel, residual / optimum)
    return SpectrumError(rel, 1.0 if residual == 0 else float("inf"))


def _factorize(
    matrix: torch.Tensor, rank: int, solver: Solver, check_error: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, SpectrumError | None]:
    rank = min(rank, *matrix.shape)
    v_r, s = _right_factors(matrix, rank, solver)
    a = matrix @ v_r
    return a, v_r, s, _spectrum_error(matrix, a, v_r, s) if check_error else None


def gluestick(
    gap: torch.Tensor,
    rank: int,
    solver: Solver = "svd",
    dtype: torch.dtype = torch.float32,
    check_error: bool = False,
) -> LowRank:
    """GLUESTICK factors of the gap W - W_p (computed in `dtype` on the gap's device)."""
    g = gap.to(dtype)
    a, b, s, err = _factorize(g, rank, solver, check_error)
    return LowRank(a, b, s.float().cpu(), float(g.double().square().sum()), err)


def whiten(gap: torch.Tensor, covariance: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(G Q L^1/2, Q, L^1/2) for C = Q L Q^T, with L floored so that L^-1/2 stays finite."""
    eigvals, q = torch.linalg.eigh(covariance.to(device=gap.device, dtype=gap.dtype))
    eigvals = eigvals.clamp_min(EORA_EIG_FLOOR * eigvals.max().clamp_min(torch.finfo(gap.dtype).tiny))
    sqrt_l = eigvals.sqrt()
    return (gap @ q) * sqrt_l.unsqueeze(0), q, sqrt_l


def eora(
    gap: torch.Tensor,
    covariance: torch.Tensor,
    rank: int,
    solver: Solver = "svd",
    dtype: torch.dtype = torch.float32,
    check_error: bool = False,
) -> LowRank:
    """EoRA factors: rank-r minimiser of the output error on the data whose covariance is given."""
    whitened, q, sqrt_l = whiten(gap.to(dtype), covariance)
    a, v_r, s, err = _factorize(whitened, rank, solver, check_error)
    b = q @ (v_r / sqrt_l.unsqueeze(1))
    return LowRank(a, b, s.float().cpu(), float(whitened.double().square().sum()), err)


def weight_error_curve(gap: torch.Tensor, factors: LowRank) -> torch.Tensor:
    """||G - A_k B_k^T||_F for every k = 0..rank, without forming any product of size G.

    ||G - A B^T||^2 = ||G||^2 - 2 tr(A^T G B) + tr((A^T A)(B^T B)), each term a prefix sum over ranks.
    """
    a, b = factors.a.double(), factors.b.double()
    g = gap.to(device=a.device, dtype=torch.float64)
    cross = torch.cumsum(((g @ b) * a).sum(dim=0), dim=0)
    gram = (a.T @ a) * (b.T @ b)
    square = torch.cumsum(torch.cumsum(gram, dim=0), dim=1).diagonal()
    curve = g.square().sum() - 2 * cross + square
    return torch.cat([g.square().sum().reshape(1), curve]).clamp_min(0).sqrt().cpu()


def allocate_ranks(
    candidates: Mapping[str, LowRank],
    cost_per_rank: Mapping[str, float],
    budget: float,
    normalize: bool = True,
    align: int = 1,
) -> dict[str, int]:
    """Per-layer ranks maximising the total error reduction within `budget` (units of `cost_per_rank`).

    The gain of a layer's k-th rank is its k-th squared singular value (weight error for GLUESTICK, output
    error for EoRA), divided by the layer's energy when `normalize` (relative errors are comparable across
    layers of different scale). Storage holds a rank padded to a multiple of `align`, so ranks are bought
    in steps of `align` at the price of the padded columns (a candidate's last, partial step costs a whole
    one); the stored bytes then stay within the budget. Gains fall with k, so taking the best gain per
    cost first is optimal for the fractional problem; ranks never exceed a candidate's rank.
    """
    ranks = dict.fromkeys(candidates, 0)
    gains = {}
    for name, cand in candidates.items():
        g = cand.spectrum[: cand.rank].double().square()
        g = g / cand.energy if normalize and cand.energy > 0 else g
        gains[name] = [float(g[k : k + align].sum()) for k in range(0, len(g), align)]
    heap = [(-gains[n][0] / (align * cost_per_rank[n]), n) for n in candidates if gains[n]]
    heapq.heapify(heap)
    left = budget
    steps = dict.fromkeys(candidates, 0)
    while heap:
        _, name = heapq.heappop(heap)
        cost = align * cost_per_rank[name]
        if cost > left:
            continue
        left -= cost
        steps[name] += 1
        ranks[name] = min(steps[name] * align, candidates[name].rank)
        k = steps[name]
        if k < len(gains[name]):
            heapq.heappush(heap, (-gains[name][k] / cost, name))
    return ranks


def quantize_int8(factor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric int8 per rank column: factor ~ q * scale[None, :] (scales float32)."""
    scale = factor.float().abs().amax(dim=0) / INT8_MAX
    scale = scale.clamp_min(torch.finfo(torch.float32).tiny)
    q = torch.round(factor.float() / scale).clamp_(-INT8_MAX, INT8_MAX).to(torch.int8)
    return q, scale
