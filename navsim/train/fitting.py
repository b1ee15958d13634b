"""One fit: AdamW on a training set for a number of steps, with a warm-up and cosine learning rate, a
held-out curve, and the weights of the best held-out loss at the end (on 23 k samples a fit overfitted
after a third of its steps, held-out accuracy falling from 0.55 to 0.48). Under a deadline the step count
is re-fitted to the measured rate, so that the learning rate still decays to its end."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import torch

from navsim.train.dataset import IGNORE_INDEX, TrainingSet

_WARM_STEPS = 10  # the first steps include CUDA start-up and autotuning; they are not timed
#: the step count is re-fitted to the deadline at these steps, from the mean step time since _WARM_STEPS:
#: the first estimate is pessimistic (start-up costs linger), later ones are closer
_RETIME_STEPS = (40, 200, 1000)


@dataclass(frozen=True)
class FitResult:
    step: int  # the run's step count after this fit (the steps before it included)
    best_step: int | None  # the step whose weights the fit ended with (None: no held-out point)


def lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total - warmup)))


def autocast(device: str):
    return (
        torch.autocast("cuda", dtype=torch.bfloat16)
        if device.startswith("cuda")
        else torch.autocast("cpu", enabled=False)
    )


@torch.no_grad()
def teacher_forced(model, data: TrainingSet, device: str, batch_size: int, max_samples: int) -> dict:
    """Loss and answer accuracy (every answer token right) with the true prompt, on held-out samples."""
    model.eval()
    losses, correct = [], 0
    total = min(len(data), max_samples)
    for start in range(0, total, batch_size):
        rows = torch.arange(start, min(start + batch_size, total), device=device)
        batch = data.batch(rows)
        with autocast(device):
            out = model(**batch)
        logits = out.logits[:, :-1].float()
        target = batch["labels"][:, 1:]
        mask = target != IGNORE_INDEX
        right = (logits.argmax(-1) == target) | ~mask
        correct += int(right.all(dim=1).sum())
        losses.append(float(out.loss) * len(rows))
    model.train()
    return {"loss": sum(losses) / total, "answer_accuracy": correct / total}


def affordable_steps(asked: int, step: int, left_s: float, per_step_s: float) -> int:
    """The round's step count that ends by the deadline at the measured rate: never above what was asked,
    never at or below the step already reached (the loop then ends after one more step)."""
    return max(step + 1, min(asked, step + int(left_s / per_step_s)))


class _Schedule:
    """The fit's step count, re-fitted to the deadline from the measured step time, and its learning rate."""

    def __init__(self, asked: int, deadline: float, warmup_steps: int):
        self.asked = self.total = asked
        self.deadline = deadline
        self.warmup_steps = warmup_steps
        self.warm = time.perf_counter()

    def retime(self, step: int) -> str | None:
        """At _RETIME_STEPS under a deadline, the step count the rate affords; a note when it changes."""
        if step == _WARM_STEPS:
            self.warm = time.perf_counter()
        if step not in _RETIME_STEPS or not math.isfinite(self.deadline):
            return None
        per_step_s = (time.perf_counter() - self.warm) / (step - _WARM_STEPS)
        fitted = affordable_steps(self.asked, step, self.deadline - time.time(), per_step_s)
        if fitted == self.total:
            return None
        self.total = fitted
        rate = f"{per_step_s * 1000:.1f} ms/step"
        return f"steps set to {fitted} of the {self.asked} asked by the time limit ({rate})"

    def lr_factor(self, step: int) -> float:
        return lr_factor(step, self.total, self.warmup_steps)


class _HeldOutCurve:
    """The curve's held-out points, and the weights of the best held-out loss so far."""

    def __init__(self, model, heldout: TrainingSet, cfg, curve: list[dict], step0: int):
        self.model, self.heldout, self.cfg, self.curve, self.step0 = model, heldout, cfg, curve, step0
        self.start = time.perf_counter()
        self.best: tuple[float, int, dict] | None = None  # held-out loss, step, weights
        self.last = 0  # the last step (of this fit) with a point

    def point(self, done: int, loss: torch.Tensor) -> None:
        self.last = done
        metrics = teacher_forced(self.model, self.heldout, self.cfg.device, 256, self.cfg.heldout_samples)
        point = {
            "step": self.step0 + done,
            "train_loss": loss.item(),
            "seconds": time.perf_counter() - self.start,
            **{f"heldout_{k}": v for k, v in metrics.items()},
        }
        self.curve.append(point)
        print(json.dumps(point), flush=True)
        if self.best is None or metrics["loss"] < self.best[0]:
            weights = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
            self.best = (metrics["loss"], self.step0 + done, weights)

    def restore_best(self, end_step: int) -> int | None:
        """Load the best point's weights if the fit did not end on them; the step they are from."""
        if self.best is None:
            return None
        loss, step, weights = self.best
        if step != end_step:
            self.model.load_state_dict(weights)
            self.curve.append(
                {"step": end_step, "note": f"weights of step {step} restored (held-out loss {loss:.4f})"}
            )
        return step


def _optimiser(model, cfg) -> torch.optim.Optimizer:
    decay = [p for _, p in model.named_parameters() if p.ndim >= 2]
    no_decay = [p for _, p in model.named_parameters() if p.ndim < 2]
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.lr,
        betas=(0.9, 0.98),
    )


def _step(model, optimiser, data: TrainingSet, cfg, generator: torch.Generator, lr: float) -> torch.Tensor:
    for group in optimiser.param_groups:
        group["lr"] = lr
    rows = torch.randint(0, len(data), (cfg.batch_size,), generator=generator).to(cfg.device)
    batch = data.batch(rows)
    with autocast(cfg.device):
        loss = model(**batch).loss
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimiser.step()
    return loss


def fit(
    model,
    data: TrainingSet,
    heldout: TrainingSet,
    cfg,
    *,
    steps: int,
    generator: torch.Generator,
    curve: list[dict],
    deadline: float = math.inf,
    step0: int = 0,
) -> FitResult:
    """Optimise for `steps` steps (fewer if the deadline comes first), appending held-out points and notes
    to `curve` (steps counted from `step0`), and end with the weights of the best held-out loss."""
    optimiser = _optimiser(model, cfg)
    model.train()
    schedule = _Schedule(steps, deadline, cfg.warmup_steps)
    points = _HeldOutCurve(model, heldout, cfg, curve, step0)
    loss = torch.tensor(math.nan)  # the last step's, for the curve
    step = 0
    while step < schedule.total:
        if time.time() > deadline:  # the machine slowed down after the schedule was fitted
            curve.append(
                {
                    "step": step0 + step,
                    "note": f"stopped at the time limit, {schedule.total - step} steps early",
                }
            )
            if step > points.last:  # the weights that end the fit get their point
                points.point(step, loss)
            schedule.total = step
            break
        note = schedule.retime(step)
        if note is not None:
            curve.append({"step": step0 + step, "note": note})
        loss = _step(model, optimiser, data, cfg, generator, cfg.lr * schedule.lr_factor(step))
        if (step + 1) % cfg.eval_every == 0 or step + 1 == schedule.total:
            points.point(step + 1, loss)
        step += 1
    end = step0 + schedule.total
    return FitResult(step=end, best_step=points.restore_best(end))
