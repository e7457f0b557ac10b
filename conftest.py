"""Test session setup: fixed torch threads (determinism), an isolated stream cache."""

from __future__ import annotations

import os
import tempfile

import torch

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)
if "UT3_GYM_CACHE" not in os.environ:
    os.environ["UT3_GYM_CACHE"] = tempfile.mkdtemp(prefix="ut3-gym-test-cache-")
