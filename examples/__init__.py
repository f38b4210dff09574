"""
The paper's experiments, and the comparisons beyond it, one script each, run as modules from the repository root::

    python -m examples.catcher --quick

The scripts: :mod:`examples.catcher`, :mod:`examples.simple_maze`, :mod:`examples.exploration`,
:mod:`examples.key_maze` (with :mod:`examples.key_maze_diagnostics` and :mod:`examples.key_maze_summary`),
:mod:`examples.transfer` and :mod:`examples.minigrid`. What they share, one module each: the command-line flags
(:mod:`examples.cli`), what a result file records and the reading of run files (:mod:`examples.records`), the
statistics over seeds (:mod:`examples.stats`), resumable offline training (:mod:`examples.checkpoints`) and the
agent built from the paper's settings (:mod:`examples.agents`).
"""
