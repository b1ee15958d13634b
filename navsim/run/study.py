"""The pruned-vs-glued study of the reference VLA: which variants, in one place.

The ranks are scaled to the reference model's widths (384 text, 256 vision) as the paper's GLUESTICK-200
and -500 are to a 4,096-wide LLM (about 5% and 12% of the width); `svd-192` spends about the memory of
2:4 + GLUESTICK-48 on a plain low-rank factorisation of W (the paper's Q6 baseline).
"""

from __future__ import annotations

NAVIGATOR = "reference"
STUDY_VARIANTS = (
    "dense",
    "wanda-2:4",  # full sparse: every linear but the LM head
    "magnitude-2:4",
    "wanda-2:4@language",  # sparse language backbone
    "wanda-2:4@language:0.75",  # memory-matched sparse language backbone
    "wanda-2:4+gluestick-16",
    "wanda-2:4+gluestick-48",
    "wanda-2:4+eora-48",  # activation-aware, same memory as GLUESTICK-48
    "wanda-2:4+eora-budget-48",  # per-layer ranks within the bytes of uniform rank 48
    "svd-192",
    "wanda-2:4@vision",  # component sensitivity: the vision tower alone
    "int8",  # quantization alone, and with 2:4 (the correction fitted to what both left)
    "int4-g128",
    "wanda-2:4+int8",
    "wanda-2:4+int8+gluestick-48",
)
#: the study's core comparison on a subset (the main job runs it with the oracle and forward-only)
SHORT_VARIANTS = ("dense", "wanda-2:4", "wanda-2:4+gluestick-48")
SHORT_EPISODES = 20
