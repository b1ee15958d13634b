"""A plugin navigator for the tests: a tiny VILA-shaped torch model (`llm`, `vision_tower`, `mm_projector`)
that is not a transformers model, wrapped as a Navigator with `model` and `encode`, so it can be compressed.
The tests load it as `py:tests.plugin_navigator:build` and through a `legnav.navigators` entry point."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from vla_bridge.actions import STOP, NavAction, forward, turn
from vla_bridge.errors import NavigatorError
from vla_bridge.history import select_frames
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation

ACTIONS = (forward(25), turn(15, left=True), turn(15, left=False), STOP)
#: frames are pooled to this many pixels a side before the vision tower
POOLED_PX = 4


class Block(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.up = nn.Linear(width, 2 * width)
        self.down = nn.Linear(2 * width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.down(torch.relu(self.up(x)))


class Stack(nn.Module):
    def __init__(self, width: int, depth: int):
        super().__init__()
        self.layers = nn.ModuleList(Block(width) for _ in range(depth))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x)
        return x


class TinyVila(nn.Module):
    """Frames (B, F, 3 * POOLED_PX**2) -> scores over `ACTIONS`."""

    def __init__(self, width: int):
        super().__init__()
        self.vision_tower = nn.Sequential(nn.Linear(3 * POOLED_PX**2, width), Stack(width, 1))
        self.mm_projector = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, width))
        self.llm = Stack(width, 2)
        self.llm.lm_head = nn.Linear(width, len(ACTIONS))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        tokens = self.llm(self.mm_projector(self.vision_tower(frames)))
        return self.llm.lm_head(tokens[:, -1])


class TinyVilaNavigator(Navigator):
    def __init__(self, width: int, seed: int):
        torch.manual_seed(seed)
        self.model = TinyVila(width).eval()

    def encode(self, observation: Observation) -> dict:
        frames = np.stack(select_frames(observation.frames)).astype(np.float32) / 255.0
        pooled = nn.functional.adaptive_avg_pool2d(torch.from_numpy(frames).permute(0, 3, 1, 2), POOLED_PX)
        return {"frames": pooled.reshape(1, len(frames), -1)}

    def act(self, observation: Observation) -> NavAction:
        with torch.inference_mode():
            scores = self.model(**self.encode(observation))
        return ACTIONS[int(scores.argmax())]


def build(width: int = 16, seed: int = 0) -> TinyVilaNavigator:
    return TinyVilaNavigator(width, seed)


build.preferred_frame_size_px = 32  # the frames a run renders for it unless told otherwise


def not_a_navigator() -> str:
    return "move forward 25 cm"


class BrokenWhileFlagged(Navigator):
    """A model that fails (NavigatorError, not a link's failure) while the file `flag` exists."""

    def __init__(self, flag: str):
        self.flag = Path(flag)

    def act(self, observation: Observation) -> NavAction:
        if self.flag.exists():
            raise NavigatorError(f"the model failed ({self.flag} exists)")
        return ACTIONS[0]


def broken_while_flagged(flag: str) -> BrokenWhileFlagged:
    return BrokenWhileFlagged(flag)
