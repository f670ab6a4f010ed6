"""Atomic, `weights_only=True`-loadable checkpoints.

A checkpoint is a dict of tensors and plain python types only (model / optimiser state
dicts, counters, RNG states from `seeding.get_rng_state`, env states from
`env.unwrapped.get_state()`), so `torch.load(path, weights_only=True)` loads it without
unpickling arbitrary code. It is written to a temporary file in the same folder, fsynced
and moved over the old one with `os.replace`: a crash mid-write leaves the previous
checkpoint intact.
"""

import os
from pathlib import Path

import numpy as np
import torch

FORMAT_VERSION = 1


def to_plain(value):
    """Recursively turn numpy arrays / scalars and tuples into lists and python scalars."""
    if isinstance(value, dict):
        return {str(k) if not isinstance(k, (int, str)) else k: to_plain(v)
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_checkpoint(path, payload: dict) -> Path:
    """Write `payload` to `path` atomically (tmp file + fsync + os.replace + dir fsync)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.tmp.{os.getpid()}')
    try:
        with open(tmp, 'wb') as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    return path


def load_checkpoint(path) -> dict:
    """Load a checkpoint with `weights_only=True` (tensors and plain types only)."""
    return torch.load(Path(path), map_location='cpu', weights_only=True)
