"""The small results of a grid's runs, out of the artifacts folder and back: a stage's policy without its
optimiser state (the actor alone for a final policy), a (variant, seed) cell's curves, policies and evaluation
into an export folder (the repository's results/), a cell put back from an export so that the grid trains only
what is missing, and the first stages a cell takes from another variant that trained the same run
(`borrow_stages`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Sequence

from control.experiments.evaluation import EVAL_CAMERAS
from control.experiments.grid import cell_key, grid_time_markdown, merge_cells
from control.experiments.runs import (
    EVAL_FOLDERS, RESTORED_POLICY, ExperimentError, eval_folder, read_stage_record, recorded_sim_detector, run_name,
    stage_dir, stage_finished, stage_policy,
)
from control.experiments.variants import GRID, VARIANTS, shared_stages
from data.io import save_torch, write_bytes, write_json, write_text


#: Every folder of a preset's evaluations that an export carries: the policies' own eyes on each scene set, and the
#: same policies with their eye replaced (`control.experiments.evaluation.default_eval_root`).
EXPORTED_EVAL_FOLDERS = tuple(eval_folder(scenes, camera) for scenes in EVAL_FOLDERS for camera in EVAL_CAMERAS)

#: ``format`` of an actor-only policy.pt (`export_policy`); a full one has no ``format`` key
ACTOR_ONLY = "actor-only"


def export_policy(checkpoint: Path, dest: Path, actor_only: bool = False) -> Path:
    """The policy of a `make rl` stage checkpoint as ``dest`` (policy.pt), without optimiser state and RNG
    streams: all weights and normalisers (actor, critic and their targets: what a stage that starts from it needs),
    or with ``actor_only`` only what acting reads (the actor and its normaliser, the agent's identity and configs,
    ``format`` ACTOR_ONLY; about a quarter of the size), with the record, epoch, env_steps and wall_s.
    Both load with `control.experiments.curriculum.load_policy`; training refuses an actor-only one."""
    from control.agents.ddpg import ACTING_KEYS
    from control.agents.train import load_checkpoint

    ck = load_checkpoint(Path(checkpoint))
    if actor_only:
        ck = {"version": ck["version"], "format": ACTOR_ONLY, "epoch": ck["epoch"], "env_steps": ck["env_steps"],
              "wall_s": ck["wall_s"], "config": ck["config"],
              "agent": {k: val for k, val in ck["agent"].items() if k in ACTING_KEYS}}
    else:
        ck["agent"] = {k: val for k, val in ck["agent"].items() if not k.endswith("_opt")}
        for key in ("rng", "agent_rng", "torch_rng", "replay_index"):
            ck.pop(key, None)
    save_torch(Path(dest), ck)
    return Path(dest)


def copy_file(src: Path, dst: Path, written: list[Path]) -> None:
    """``src`` to ``dst`` (atomically) where it exists, noted in ``written``."""
    if src.exists():
        write_bytes(dst, src.read_bytes())
        written.append(dst)


def _copy_policy(src: Path, dst: Path, written: list[Path], actor_only: bool = False) -> None:
    """A stage's policy (`stage_policy`) to ``dst``: a restored policy as it is (full or actor-only, as it was
    exported), a checkpoint without its optimiser state (`export_policy`; ``actor_only``: the actor alone)."""
    if src.name == RESTORED_POLICY:
        copy_file(src, dst, written)
    else:
        written.append(export_policy(src, dst, actor_only))


def export_stage(stage: Path, dest: Path, policy: bool = True, actor_only: bool = False) -> list[Path]:
    """One stage's small results into ``dest``: its progress.csv and config.json and, with ``policy``, its
    checkpoint as policy.pt (`export_policy`, actor-only with ``actor_only``). Returns the files written (what
    exists of them)."""
    stage, dest = Path(stage), Path(dest)
    written: list[Path] = []
    for name in ("progress.csv", "config.json"):
        copy_file(stage / name, dest / name, written)
    if policy and (stage / "checkpoint.pt").exists():
        written.append(export_policy(stage / "checkpoint.pt", dest / "policy.pt", actor_only))
    return written


def export_cell(root: Path, variant: str, seed: int, dest: Path, tag: str = "", video: bool = True) -> list[Path]:
    """One (variant, seed) run's small results into ``dest``: per stage progress.csv and config.json, the final
    policy (`export_policy`, actor-only: evaluation is all that reads it, unless another variant goes on from the
    last stage; where the last stage has not finished, the full policy of the last finished stage in that stage's
    folder instead, so that `restore_cell` can go on from it), the full policies of the finished stages that
    another variant takes (`borrow_stages`) in their folders (one copy per export: a stage this cell borrowed keeps
    none where its lender's export in ``dest`` holds the same policy, `_lenders_copy`), its evaluations
    (EXPORTED_EVAL_FOLDERS: on the validation and on the test scenes, with its own eye and with another) and, with
    ``video``, their first episode videos (what exists)."""
    root, dest = Path(root), Path(dest)
    name = run_name(variant, tag)
    run = dest / "rl" / name / f"seed{seed}"
    stages = VARIANTS[variant][1]
    dirs = [stage_dir(root, variant, seed, st.name, tag) for st in stages]
    written = []
    for st, d in zip(stages, dirs):
        written += export_stage(d, run / st.name, policy=False)
    done = _finished_prefix(dirs)
    if done:
        src = stage_policy(dirs[done - 1])
        keep = run / "policy.pt" if done == len(stages) else run / stages[done - 1].name / "policy.pt"
        lent_names = _lent_stages(variant)
        lent = {run / st.name / "policy.pt": d for st, d in zip(stages[:done], dirs)
                if st.name in lent_names and stage_policy(d).exists()}
        if src.exists():
            # nothing trains on from a finished cell's last stage unless another variant's curriculum goes on from it
            _copy_policy(src, keep, written, actor_only=done == len(stages) and stages[-1].name not in lent_names)
            for dst, d in lent.items():
                if dst == keep:
                    continue
                if _lenders_copy(dest, d, variant, seed) is not None:  # a borrowed stage: one copy, the lender's
                    dst.unlink(missing_ok=True)
                else:
                    _copy_policy(stage_policy(d), dst, written)
            for old in [run / "policy.pt"] + [run / st.name / "policy.pt" for st in stages]:
                if old != keep and old not in lent and old.exists():
                    old.unlink()  # one policy per cell: the final one, or the one to go on from
    for folder in EXPORTED_EVAL_FOLDERS:  # its evaluations on each scene set, with its own eye and another
        ev = Path(folder) / name / f"seed{seed}"
        export_evaluation(root / ev / "eval.json", dest / ev / "eval.json", written)
        if video:
            copy_file(root / ev / "episode000_real.gif", dest / ev / "episode000_real.gif", written)
    return written


#: The detector whose per-episode records an exported eval.json keeps (`export_evaluation`).
EXPORTED_EPISODES = "real"


def export_evaluation(src: Path, dst: Path, written: list[Path]) -> None:
    """An eval.json (where it exists) as an export keeps it: every summary, and the per-episode records of the real
    detector alone (what the claims, the paired comparisons and the eye tables read; the simulated detectors' are
    two thirds of the file), ``episodes_kept`` naming them. What it leaves out is said in the file, never guessed."""
    if not src.exists():
        return
    record = json.loads(src.read_text())
    results = record.get("results", {})
    for mode, result in results.items():
        if mode != EXPORTED_EPISODES and isinstance(result, dict):
            result.pop("episodes", None)
    write_json(dst, {**record, "episodes_kept": [m for m in results if "episodes" in results[m]]}, indent=1)
    written.append(dst)


def _lent_stages(variant: str) -> set[str]:
    """The stages of ``variant`` after which another variant's curriculum goes its own way
    (`shared_stages`): their policies are what `borrow_stages` lends, so an export keeps them."""
    stages = VARIANTS[variant][1]
    return {stages[n - 1].name for other in VARIANTS if (n := shared_stages(variant, other))}


def _lender_policy(export: Path, stage: Path, seed: int, variant: str | None = None) -> Path | None:
    """Where ``stage`` (a stage folder whose config.json names the variant that trained it) was trained by another
    variant than ``variant`` (None: whatever variant its folder is of) and lent (`borrow_stages`): where that variant's
    export in ``export`` keeps the stage's policy (it may not exist). Else None."""
    if not (Path(stage) / "config.json").exists():
        return None
    record = read_stage_record(stage)
    trainer = record.get("variant")
    if trainer is None or trainer == variant or trainer not in VARIANTS:
        return None
    lender = Path(export) / "rl" / run_name(trainer, record.get("tag", "")) / f"seed{seed}"
    return lender / Path(stage).name / "policy.pt"


def _lenders_copy(dest: Path, stage: Path, variant: str, seed: int) -> Path | None:
    """Where ``stage`` (a stage folder of ``variant``'s cell) is a stage that another variant trained and lent and the
    lender's export in ``dest`` holds the same policy, byte for byte (`_lender_policy`): that copy (the borrower's
    export then keeps none of its own). Else None."""
    copy, policy = _lender_policy(dest, stage, seed, variant), stage_policy(stage)
    if copy is None or not (copy.exists() and policy.name == RESTORED_POLICY and policy.exists()
                            and copy.read_bytes() == policy.read_bytes()):
        return None
    return copy


def _exported_stage_policy(export: Path, stage: Path, seed: int) -> Path:
    """The policy of an exported stage folder ``stage``: its own policy.pt or, where it has none, the copy of the
    variant that trained and lent it (`_lender_policy`)."""
    own = Path(stage) / "policy.pt"
    return own if own.exists() else (_lender_policy(export, stage, seed) or own)


def _finished_prefix(dirs: list[Path]) -> int:
    """How many stages, from the first on, have finished (`stage_finished`)."""
    done = 0
    while done < len(dirs) and stage_finished(dirs[done]):
        done += 1
    return done


def export_results(root: Path, variants: list[str], seeds: list[int], dest: Path, tag: str = "") -> list[Path]:
    """Copy what is worth keeping in the repository to ``dest``: every run's `export_cell` (one episode
    video per variant), Table 1, Fig. 2, the claims, the eye figure and the grid's cell times."""
    root, dest = Path(root), Path(dest)
    written = []
    for v in sorted(variants, key=lambda v: list(VARIANTS).index(v) if v in VARIANTS else len(VARIANTS)):
        for s in seeds:  # a lender (VARIANTS' order) before its borrowers, whose lent stages are then the lender's copy
            written += export_cell(root, v, s, dest, tag, video=s == seeds[0])
    for name in ("table1.md", "table1.json", "fig2.png", "fig2_curves.csv", "claims.md", "claims.json",
                 "eye_behaviour.png", "eye_behaviour.csv"):
        copy_file(root / "paper" / name, dest / name, written)
    export_grid_entries(root, [(v, s) for v in variants for s in seeds], dest, tag, written)
    return written


def export_grid_entries(root: Path, cells: Sequence[tuple[str, int]], dest: Path, tag: str = "",
                        written: list[Path] | None = None) -> None:
    """The entries of ``cells`` ((variant, seed) of ``tag``) in the root's grid.json (``root``/paper) merged into
    ``dest``/grid.json, replacing those cells' entries there and keeping the other cells the export holds, and
    ``dest``/grid_time.md made from that record: an export counts the cells it holds, not every cell that
    trained under the same root (a study's tagged cells beside the grid's own)."""
    src = Path(root) / "paper" / "grid.json"
    if not src.exists():
        return
    want = {(v, tag, s) for v, s in cells}
    entries = [c for c in json.loads(src.read_text()).get("cells", []) if cell_key(c) in want]
    if not entries:
        return
    merge_cells(Path(dest) / "grid.json", entries)
    record = json.loads((Path(dest) / "grid.json").read_text())
    cpus = max(c.get("cpus_per_cell", 2) for c in record["cells"])
    write_text(Path(dest) / "grid_time.md", grid_time_markdown(record, cpus))
    if written is not None:
        written += [Path(dest) / "grid.json", Path(dest) / "grid_time.md"]


def restore_cell(export: Path, root: Path, variant: str, seed: int, tag: str = "") -> list[str]:
    """Put what an earlier checkout trained of a cell and exported (`export_cell` into ``export``) back under
    ``root``, so that the grid trains only what is missing: each finished stage's progress.csv and config.json
    into its folder, and the policy to go on from (the final one, or the last finished stage's) as that stage's
    RESTORED_POLICY (`control.experiments.runs.restored_policy`), as are the policies another variant takes
    (`borrow_stages`); `train_curriculum` then skips those stages and the
    next one starts from that policy. Nothing is put back where ``root`` has a run of the cell, or where the
    export has no finished stage with its policy. Returns the stages put back."""
    src = Path(export) / "rl" / run_name(variant, tag) / f"seed{seed}"
    stages = VARIANTS[variant][1]
    dirs = [stage_dir(root, variant, seed, st.name, tag) for st in stages]
    if _has_run(dirs):
        return []
    done = _finished_prefix([src / st.name for st in stages])
    if not done:
        return []
    policy = src / "policy.pt" if done == len(stages) else src / stages[done - 1].name / "policy.pt"
    if not policy.exists():
        return []
    written: list[Path] = []
    _put_prefix([src / st.name for st in stages[:done]], dirs, policy, written)
    for st, d in zip(stages[:done - 1], dirs):
        if st.name in _lent_stages(variant):  # the policy another variant goes on from (borrow_stages)
            copy_file(_exported_stage_policy(export, src / st.name, seed), d / RESTORED_POLICY, written)
    return [st.name for st in stages[:done]]


def exported_cells(export: Path, tag: str = "") -> list[tuple[str, int]]:
    """The (variant, seed) cells that ``export`` holds (rl/<variant>[+tag]/seed<k>/), in GRID's order."""
    cells = []
    for v in sorted(VARIANTS, key=lambda v: (GRID.index(v) if v in GRID else len(GRID), v)):
        run = Path(export) / "rl" / run_name(v, tag)
        if run.is_dir():
            cells += [(v, int(d.name[4:])) for d in sorted(run.glob("seed*"), key=lambda d: int(d.name[4:]))
                      if d.is_dir() and d.name[4:].isdigit()]
    return cells


def restore_export(export: Path, root: Path, tag: str = "", log: Callable[[str], None] = print) -> list[tuple[str, int]]:
    """Put back under ``root`` everything that ``export`` (of `export_cell` and `record_cell`) holds, so that a
    grid run in pieces, across checkouts, goes on where the last piece stopped and draws its products from all
    of it: every cell's finished stages and policy (`restore_cell`; nothing over a run of ``root``'s own), its
    real-detector eval.json of each evaluation folder (EXPORTED_EVAL_FOLDERS) where ``root`` has none
    (`evaluate_runs` then does not evaluate that policy again and Table 1 counts it), and grid.json's cells that
    ``root``'s record lacks. Returns the export's cells."""
    export, root = Path(export), Path(root)
    cells = exported_cells(export, tag)
    _check_export_json(export, cells, tag)
    for v, s in cells:
        if put_back := restore_cell(export, root, v, s, tag):
            log(f"{v} seed {s}: stages {put_back} put back from {export}; not trained again")
        for folder in EXPORTED_EVAL_FOLDERS:
            rel = Path(folder) / run_name(v, tag) / f"seed{s}" / "eval.json"
            if not (root / rel).exists():
                copy_file(export / rel, root / rel, [])
    if (export / "grid.json").exists():
        merge_cells(root / "paper" / "grid.json", json.loads((export / "grid.json").read_text()).get("cells", []),
                     replace=False)
    return cells


def _check_export_json(export: Path, cells: list[tuple[str, int]], tag: str) -> None:
    """Every JSON file of ``export`` that `restore_export` reads (grid.json, the cells' stage config.json and
    eval.json) is a JSON object, before anything is put back; else an ExperimentError naming the file and the fix."""
    files = [export / "grid.json"]
    for v, s in cells:
        run = Path(run_name(v, tag)) / f"seed{s}"
        files += [export / "rl" / run / st.name / "config.json" for st in VARIANTS[v][1]]
        files += [export / folder / run / "eval.json" for folder in EXPORTED_EVAL_FOLDERS]
    for path in (f for f in files if f.exists()):
        fix = f"restore it from git (git checkout -- {path}) or delete it to export it again"
        try:
            record = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ExperimentError(f"{path} is not valid JSON ({e}): a damaged file of the export {export}; "
                                  f"{fix}") from None
        if not isinstance(record, dict):
            raise ExperimentError(f"{path} is not a JSON object (a {type(record).__name__}): not a file the export "
                                  f"{export} writes; {fix}")


def _has_run(dirs: list[Path]) -> bool:
    """Whether any of a cell's stage folders holds something (a run of the cell's own)."""
    return any(d.exists() and any(d.iterdir()) for d in dirs)


def _put_prefix(src_dirs: list[Path], dirs: list[Path], policy: Path, written: list[Path]) -> None:
    """The finished stages ``src_dirs`` as a restored prefix of ``dirs``: each one's progress.csv and config.json,
    and ``policy`` (`_copy_policy`) as the last one's RESTORED_POLICY, which `train_curriculum` goes on from."""
    for src, d in zip(src_dirs, dirs):
        for file in ("progress.csv", "config.json"):
            copy_file(src / file, d / file, written)
    _copy_policy(policy, dirs[len(src_dirs) - 1] / RESTORED_POLICY, written)


def borrow_stages(root: Path, variant: str, seed: int, tag: str = "", sim_detector: dict | None = None,
                  settings: Sequence[str] = ()) -> tuple[str, list[str]] | None:
    """Where another variant has already trained, at this seed, the stages ``variant``'s curriculum begins with
    (`shared_stages`: the same architecture and stages, hence the same run), put them
    under ``variant``'s folders as a restored prefix, as `restore_cell` does: each stage's progress.csv and
    config.json (which names the variant that trained it), and the last one's policy as its RESTORED_POLICY;
    `train_curriculum` then trains only the stages after it. The variant with the most finished shared stages
    lends them. Nothing is done where ``variant`` has a run of its own under ``root``. A lender counts only where its
    first stage trained with the simulated detector that ``variant`` will train with (``sim_detector``: its record,
    `sim_detector_params`; None: the paper's p(v)) and with the same ``settings`` (``--set``): otherwise it is
    another run. Returns (the variant that lent, the stages taken), or None."""
    want = json.dumps(recorded_sim_detector({"sim_detector": sim_detector})["params"], sort_keys=True)

    def same_run(first_stage: Path) -> bool:
        record = read_stage_record(first_stage)
        return (json.dumps(recorded_sim_detector(record)["params"], sort_keys=True) == want
                and list(record.get("settings", [])) == list(settings))

    stages = VARIANTS[variant][1]
    dirs = [stage_dir(root, variant, seed, st.name, tag) for st in stages]
    if _has_run(dirs):
        return None
    lenders = []
    for other in VARIANTS:
        if n := shared_stages(variant, other):
            other_dirs = [stage_dir(root, other, seed, st.name, tag) for st in stages[:n]]
            done = _finished_prefix(other_dirs)
            if done and stage_policy(other_dirs[done - 1]).exists() and same_run(other_dirs[0]):
                lenders.append((done, other, other_dirs))
    if not lenders:
        return None
    done, other, other_dirs = max(lenders, key=lambda lender: lender[0])
    _put_prefix(other_dirs[:done], dirs, stage_policy(other_dirs[done - 1]), [])
    return other, [st.name for st in stages[:done]]

