"""``python -m ocm_experiment``."""

import sys

from . import experiment_main

if __name__ == '__main__':
    sys.exit(experiment_main())
