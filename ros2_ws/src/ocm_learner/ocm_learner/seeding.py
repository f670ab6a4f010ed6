"""One seed for every random number generator the learners touch.

`seed_everything(seed)` seeds python's `random`, numpy's global generator and torch. The
environments are seeded separately, and only, through `reset(seed=...)`.
`get_rng_state()` / `set_rng_state()` capture and restore those three generators as plain
python types (lists, ints, strings) so that checkpoints stay `weights_only=True`-loadable.
"""

import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed `random`, numpy's global RNG and torch (CPU) with the same integer."""
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def get_rng_state() -> dict:
    """Return the python, numpy and torch RNG states as plain python types."""
    version, state, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        'python': [int(version), [int(x) for x in state], gauss],
        'numpy': [str(kind), keys.tolist(), int(pos), int(has_gauss), float(cached)],
        'torch': torch.get_rng_state().tolist(),
    }


def set_rng_state(state: dict) -> None:
    """Restore the generators captured by `get_rng_state`."""
    version, inner, gauss = state['python']
    random.setstate((version, tuple(inner), gauss))
    kind, keys, pos, has_gauss, cached = state['numpy']
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(torch.tensor(state['torch'], dtype=torch.uint8))
