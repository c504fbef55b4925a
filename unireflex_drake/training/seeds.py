"""Seeds derived from tuples of integers, so each batch's noise depends only on (seed, step, ...)."""

import numpy as np


def derive_seed(*parts: int) -> int:
    """A 63-bit seed for torch.Generator.manual_seed from `parts` (numpy's SeedSequence)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1, dtype=np.uint64)[0] >> 1)
