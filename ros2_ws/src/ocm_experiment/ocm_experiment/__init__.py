"""The ``experiment`` command: Table 1 and Figures 6-8 of Liu et al. 2020 from one command.

``experiment_main(argv)`` builds the grid (:mod:`.grid`), runs it on the core budget
(:mod:`.runner`, resumable), and writes the results folder (:mod:`.report`, :mod:`.plots`):
table.md, table.csv, runs.csv, verdicts.md and the figures. Metrics: :mod:`.metrics`
(docs/metrics.md); statistics: :mod:`.stats`; sb3 peers: :mod:`.peers`. See
docs/experiment.md.
"""

from .cli import build_parser, experiment_main

__all__ = ['build_parser', 'experiment_main']
