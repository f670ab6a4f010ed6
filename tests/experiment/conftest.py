"""Make ocm_experiment and what it needs importable from the source tree; torch on one thread."""

import os
from pathlib import Path
import sys

_ROOT = Path(__file__).resolve().parents[2]
_SRC = _ROOT / 'ros2_ws' / 'src'
_HERE = Path(__file__).resolve().parent
for _p in (*(str(_SRC / p) for p in ('ocm_core', 'ocm_learner', 'ocm_experiment')), str(_HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)
os.environ.setdefault('OMP_NUM_THREADS', '1')
