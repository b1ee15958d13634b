"""Shared test setup. MuJoCo chooses its OpenGL backend when first imported, and test modules import it in
collection order: pick a headless backend (EGL, else OSMesa) before any of them does. Likewise Triton's
interpreter on a machine without CUDA."""

import os

import torch

from locomotion.gl import configure_gl

# Without a GPU, our Triton kernels (vla_bridge/compress/kernels.py) run in Triton's CPU interpreter,
# which is chosen when they are defined: before any test module imports them.
if not torch.cuda.is_available():
    os.environ.setdefault("TRITON_INTERPRET", "1")

configure_gl()
