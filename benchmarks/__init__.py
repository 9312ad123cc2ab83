"""mbw's benchmarks: scripts that measure speed and accuracy and print markdown tables, with the
helpers they share. Their results, with the command and the machine, are in docs/benchmarks.md.

Run one from the repository root as a module, so that the working tree's ``mbw`` is imported (not
an installed one)::

    python -m benchmarks.NAME --help
    python -m benchmarks.NAME [OPTIONS] --json results.json

Every script prints its tables through :mod:`benchmarks.table` and, with ``--json PATH``, writes
the same rows (as values) to ``PATH``. The scripts: ``detector``, ``detector_settings``,
``detector_throughput``, ``error_analysis``, ``final_3d``, ``flow``, ``label``, ``lift_speed``,
``likelihood``, ``multiview_prediction``, ``nrsfm``, ``pipeline``, ``prior_diagnosis``,
``prior_seeds``, ``prior_step_time``, ``prior_training_set``, ``restart_ranking``, ``swaps``,
``sync_tracks``, ``trust``, ``video_seek``. The helpers (no command line): ``table`` (the table
printer), ``corrupt`` (corruption regimes of 2D candidates), ``lowrank`` (the linear low-rank
NRSfM baseline), ``correction`` (the measured correction stage, outside the loop) and
``detector_training`` (a detector Trainer and the CPU/GPU presets).

The package is not installed with mbw, and the tests never import it (tests/test_imports.py).
"""
