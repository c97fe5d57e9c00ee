"""Run folders on disk as the experiments layer leaves them, for the tests of control/experiments: an untrained
checkpoint saved as `make rl` saves it, a stage's progress.csv and config.json, what `export_cell` leaves of a
cell, a calibration of the simulated detector as `make detector` writes it."""

import csv
import json

from control.experiments import export
from control.experiments.curriculum import build_stage
from control.experiments.presets import PRESET_CONFIGS
from control.experiments.variants import VARIANTS


def checkpoint(tmp_path, variant="cam-static"):
    """An untrained agent saved as `make rl` saves it."""
    _, stages = VARIANTS[variant]
    trainer, _ = build_stage(variant, stages[-1], PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
    trainer.save()
    return trainer.checkpoint_path


def progress(path, steps, success):
    """A stage folder ``path`` with a progress.csv of one row per (env steps, success)."""
    path.mkdir(parents=True)
    with (path / "progress.csv").open("w") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "env_steps", "eval_success_rate"])
        w.writerows([i + 1, s, y] for i, (s, y) in enumerate(zip(steps, success)))


def stage_files(run_dir, epochs_done, epochs, wall0=0.0):
    """A stage folder's progress.csv (``epochs_done`` rows) and config.json (``epochs`` asked for)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "progress.csv").open("w") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "env_steps", "wall_s", "eval_success_rate"])
        w.writerows([e + 1, 100 * (e + 1), 30.0 * (e + 1) + wall0, 0.5] for e in range(epochs_done))
    (run_dir / "config.json").write_text(json.dumps({"loop": {"epochs": epochs, "eval_episodes": 10}}))


def exported_cell(export_dir, variant, seed, done, policy):
    """What `export_cell` leaves of a cell whose first ``done`` stages finished (2 epochs each) and whose next
    one stopped after 1: per stage progress.csv and config.json, and the policy to go on from."""
    run = export_dir / "rl" / variant / f"seed{seed}"
    stages = VARIANTS[variant][1]
    for i, st in enumerate(stages):
        stage_files(run / st.name, 2 if i < done else 1, 2, wall0=i)
    export.export_policy(policy, run / "policy.pt" if done == len(stages) else run / stages[done - 1].name / "policy.pt")
    return run


def calibration(root, p_full=0.5):
    """A calibration.json of the simulated detector under <root>/detector, as `make detector` writes it."""
    from perception.detector import PiecewiseLinear, SimulatedDetectorParams

    params = SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0, 1.0), (0.0, p_full)), source="test")
    (root / "detector").mkdir(parents=True, exist_ok=True)
    params.to_json(root / "detector" / "calibration.json")
    return params
