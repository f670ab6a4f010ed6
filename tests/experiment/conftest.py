"""Make ocm_learner importable without a sourced workspace; keep torch on one thread."""

import os
from pathlib import Path
import sys

_ROOT = Path(__file__).resolve().parents[2]
_LEARNER = _ROOT / 'ros2_ws' / 'src' / 'ocm_learner'
_HERE = Path(__file__).resolve().parent
for _p in (str(_LEARNER), str(_HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)
os.environ.setdefault('OMP_NUM_THREADS', '1')
