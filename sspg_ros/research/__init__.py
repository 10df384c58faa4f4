"""
Research tooling, apart from what runs on a robot: sweeps on Ray Tune, their report, a baseline.

``python -m sspg_ros.research.sweep EXPERIMENT.yaml`` runs a grid of training runs,
``python -m sspg_ros.research.report SWEEP_DIR --out docs/results/NAME`` scores them as the field
does (rliable), and ``sspg_ros.research.sb3_sac`` is the Stable-Baselines3 SAC reference. They
need ``requirements-sweep.txt`` (and ``requirements-results.txt`` for the baseline); nothing
under ``sspg_ros.nodes`` imports them.
"""
