"""The run folders of a preset's artifacts (``<root>/rl/<variant>[+<tag>]/seed<k>/<stage>``): run names, stage
folders, the record each stage keeps (config.json), which policy a stage folder holds, whether it finished, the
simulated detector a run trained with; and the errors a user can fix."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

from control.agents import AgentConfigError
from control.experiments.variants import VARIANTS
from perception.detector import SimulatedDetectorParams


class ExperimentError(ValueError):
    """An experiment that does not exist: an unknown variant, a stage not in the variant's curriculum."""


def user_errors() -> tuple[type[BaseException], ...]:
    """What a user can fix, for a command line to say in one line (exit 2) rather than a traceback: an
    unknown variant or stage, a bad setting, a missing, unreadable or mismatched artifact (ExperimentError,
    AgentConfigError, DatasetError, WeightsError are ValueErrors), a diverged training run."""
    from control.agents.ddpg import NonFiniteLossError

    return (ValueError, FileNotFoundError, NonFiniteLossError)


def run_name(variant: str, tag: str = "") -> str:
    """``<variant>+<tag>``: a tag keeps an ablation's runs (and its evaluation row) apart."""
    return f"{variant}+{tag}" if tag else variant


def split_run_name(run: str) -> tuple[str, str]:
    """(variant, tag) of a `run_name` (tag '' for an untagged run)."""
    variant, _, tag = run.partition("+")
    return variant, tag


#: The folder of a preset's artifacts (and of an export) that holds the evaluations with the policies' own eyes on
#: each evaluation set of control.scenes.EVAL_SETS: <root>/<folder>/<variant>[+<tag>]/seed<k>/eval.json.
EVAL_FOLDERS = {"validation": "eval", "test": "eval-test"}


def eval_folder(scenes: str, camera: str | None = None) -> str:
    """The folder (EVAL_FOLDERS) of the evaluations on the scene set ``scenes``, with the policies' own eyes (``camera``
    None) or with the eye replaced by a 'random' or 'static' one: eval-test-random-camera."""
    return EVAL_FOLDERS[scenes] + (f"-{camera}-camera" if camera else "")


def stage_dir(root: Path, variant: str, seed: int, stage: str, tag: str = "") -> Path:
    """<root>/rl/<variant>[+<tag>]/seed<k>/<stage>, ``root`` a preset's artifacts folder (artifacts/<preset>)."""
    return Path(root) / "rl" / run_name(variant, tag) / f"seed{seed}" / stage


#: the policy of a finished stage whose folder holds no checkpoint: put back from an export of an earlier
#: checkout (`control.experiments.export.restore_cell`); such a stage counts as finished and cannot train further
RESTORED_POLICY = "policy.pt"


def restored_policy(run_dir: Path) -> Path | None:
    """``run_dir``'s RESTORED_POLICY where the folder has no checkpoint of its own, else None."""
    run_dir = Path(run_dir)
    if any((run_dir / n).exists() for n in ("checkpoint.pt", "checkpoint.prev.pt")):
        return None
    return run_dir / RESTORED_POLICY if (run_dir / RESTORED_POLICY).exists() else None


def stage_policy(run_dir: Path) -> Path:
    """The policy a stage folder holds: its checkpoint.pt, or its restored policy (`restored_policy`)."""
    return restored_policy(run_dir) or Path(run_dir) / "checkpoint.pt"


def stage_finished(run_dir: Path) -> bool:
    """Whether the stage folder's progress.csv reached the epochs its config.json asks for."""
    run_dir = Path(run_dir)
    if not ((run_dir / "progress.csv").exists() and (run_dir / "config.json").exists()):
        return False
    rows = list(csv.DictReader((run_dir / "progress.csv").open()))
    return bool(rows) and int(rows[-1]["epoch"]) >= int(read_stage_record(run_dir)["loop"]["epochs"])


def last_stage_checkpoint(root: Path, variant: str, seed: int, tag: str = "") -> Path:
    """The checkpoint of the last stage of ``variant``'s curriculum: the policy that evaluation takes (its
    restored policy where the stage was put back from an export, `restored_policy`)."""
    return stage_policy(stage_dir(root, variant, seed, VARIANTS[variant][1][-1].name, tag))


def read_stage_record(run_dir: Path) -> dict:
    """The config.json of a stage folder that `train_curriculum` wrote (variant, seed, stage, settings, tag)."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} is not a stage folder of `make rl` (no config.json)")
    return json.loads(path.read_text())


def recorded_sim_detector(record: dict) -> dict:
    """The ``sim_detector`` entry of a stage's record (config.json, a checkpoint's config); a record from
    before the option means the paper's p(v), the only one there was."""
    return record.get("sim_detector") or {"choice": "paper", "file": None, "params": asdict(SimulatedDetectorParams())}


def _has_trained(run_dir: Path) -> bool:
    """Whether a stage folder has a record and a policy (a checkpoint, or a policy put back from an export)."""
    run_dir = Path(run_dir)
    has_policy = restored_policy(run_dir) or any((run_dir / f).exists() for f in ("checkpoint.pt", "checkpoint.prev.pt"))
    return bool(has_policy) and (run_dir / "config.json").exists()


def run_sim_detector(root: Path, variant: str, seed: int, tag: str = "", resume: Path | None = None) -> dict | None:
    """The ``sim_detector`` record (`recorded_sim_detector`) of the run ``variant`` / ``seed`` / ``tag``: that of
    the stage folder ``resume`` where it has trained (it may lie outside ``root``), else that of the run's first
    stage under ``root`` that has trained; None where none has."""
    candidates = ([Path(resume)] if resume else []) + [stage_dir(root, variant, seed, st.name, tag)
                                                       for st in VARIANTS[variant][1]]
    for run_dir in candidates:
        if _has_trained(run_dir):
            return recorded_sim_detector(read_stage_record(run_dir))
    return None


def check_same_detector(run_dir: Path, det_record: dict) -> None:
    """A stage that has a checkpoint (or a restored policy) continues, or counts as finished, only with the
    simulated detector it trained with."""
    run_dir = Path(run_dir)
    if not _has_trained(run_dir):
        return
    before = recorded_sim_detector(read_stage_record(run_dir))
    if json.dumps(before["params"], sort_keys=True) != json.dumps(det_record["params"], sort_keys=True):
        raise AgentConfigError(
            f"{run_dir} trained with the {before['choice']} simulated detector ({before.get('file') or 'paper p(v)'}); "
            f"continuing it with the {det_record['choice']} one ({det_record.get('file') or 'paper p(v)'}) would mix "
            f"two detectors in one run: pass --sim-detector {before.get('file') or before['choice']}, or --tag a new run")


def sim_detector_params(choice: str, root: Path) -> tuple[SimulatedDetectorParams, dict]:
    """The simulated detector's parameters for ``choice`` ('paper', 'calibrated', 'auto' or a JSON path; see
    RLPreset.sim_detector) and the record config.json keeps of it (choice, file, params). ``root``: the
    preset's artifacts folder, where `make detector` wrote detector/calibration.json."""
    calib = Path(root) / "detector" / "calibration.json"
    if choice == "auto":
        choice = "calibrated" if calib.exists() else "paper"
    if choice == "paper":
        params, source = SimulatedDetectorParams(), None
    else:
        path = calib if choice == "calibrated" else Path(choice)
        if not path.exists():
            raise FileNotFoundError(
                f"--sim-detector {choice}: no calibration at {path}; run `make detector` first (it writes "
                f"{calib}), name a calibration JSON, or train with --sim-detector paper")
        from data.io import repo_relative

        try:
            params, source = SimulatedDetectorParams.from_json(path), repo_relative(path)
        except ValueError as e:  # not JSON, not the calibration's keys or shape: one line naming what to pass
            fix = ("rerun `make detector` to write it again, or pass --sim-detector paper" if path == calib else
                   f"pass --sim-detector a calibration.json written by `make detector` (e.g. {calib}), or one of "
                   f"paper|calibrated|auto")
            raise AgentConfigError(f"--sim-detector {choice}: {e}; {fix}") from None
    return params, {"choice": "paper" if source is None else ("calibrated" if choice == "calibrated" else "file"),
                    "file": source, "params": asdict(params)}

