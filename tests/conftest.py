import os

import torch

# Two cores are shared by the whole suite: keep torch from oversubscribing them.
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

# The labs of the suite decide in their own process (one lab per test would otherwise start
# two policy worker processes each); tests/test_policy_workers.py runs the worker pool, and
# its `orepack lab` test the shipped default, with the workers on.
os.environ.setdefault("OREPACK_LAB_POLICY_WORKERS", "0")
