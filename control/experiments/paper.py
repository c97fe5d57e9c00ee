"""The paper's experiments as one run: the grid of (variant, seed) cells trained through their curricula, the
real-detector evaluation, Table 1, Fig. 2, the claims and the grid's hours, with the export of the small results
as the cells finish. ``root`` is a preset's artifacts folder (artifacts/<preset>): runs under <root>/rl
(`control.experiments.runs.stage_dir`), evaluations under <root>/eval (validation scenes) or <root>/eval-test (test
scenes; `control.experiments.evaluation.default_eval_root`), Table 1 and Fig. 2 under <root>/paper.
``pipelines/paper.py`` (`make paper`) and ``pipelines/pipeline.py`` (`make pipeline`) wire it.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable, Sequence

from control.experiments.claims import claims_markdown, judge_claims
from control.experiments.curriculum import train_curriculum
from control.experiments.evaluation import EVAL_PRESETS, EvalConfig, default_eval_root, evaluate_runs, report
from control.experiments.export import borrow_stages, export_cell, export_grid_entries, restore_export
from control.experiments.figures import eye_figure, figure2
from control.experiments.grid import Cell, grid_time_markdown, record_cell, run_cells
from control.experiments.presets import PRESET_CONFIGS, apply_settings
from control.experiments.runs import ExperimentError, sim_detector_params
from control.experiments.variants import EVALUATED, OURS, VARIANTS
from data.io import write_bytes, write_json, write_text


def train_cell(variant: str, seed: int, *, preset: str, root: Path, tag: str = "", device: str = "auto",
               sim_detector: str | None = None, export: Path | None = None, settings: Sequence[str] = (),
               log: Callable[[str], None] = print) -> list[dict]:
    """One cell of the grid: `train_curriculum` of (variant, seed), the learner's ``settings`` (``--set``) applied;
    its stage summaries.
    With ``export``, the cell's small results go there after each stage (`export_cell`), so that a cell
    stopped mid-curriculum keeps its finished stages for `control.experiments.export.restore_cell`."""
    log(f"\n##### rl: {variant}, seed {seed} ({preset})")
    # a lender counts only where it trained with the simulated detector and settings this cell trains with
    choice = sim_detector or apply_settings(PRESET_CONFIGS[preset], list(settings)).sim_detector
    if lent := borrow_stages(root, variant, seed, tag, sim_detector=sim_detector_params(choice, root)[1],
                             settings=settings):
        log(f"stages {lent[1]} are {lent[0]}'s of seed {seed} (the same run: "
            f"control.experiments.variants.shared_stages); taken from it, not trained again")
    on_stage = None if export is None else (lambda _: export_cell(root, variant, seed, export, tag, video=False))
    return train_curriculum(variant, preset, seed, root, tag=tag, log=log, device=device, sim_detector=sim_detector,
                            settings=settings, on_stage=on_stage)


def run_paper(preset: str, root: Path, variants: list[str], seeds: list[int], *, train: bool = True,
              evaluate: bool = True, eval_cfg: EvalConfig | None = None, tag: str = "",
              log: Callable[[str], None] = print, progress: Callable | None = None, device: str = "auto",
              sim_detector: str | None = None, engine: str = "local", ray_cpus: int | None = None,
              cpus_per_cell: float = 2, retries: int = 2, export: Path | None = None,
              settings: Sequence[str] = ()) -> Path:
    """Train every (variant, seed) at ``preset`` through its curriculum under ``root`` (finished stages are
    skipped, interrupted ones resume), evaluate those of Table 1 with the real detector (``eval_cfg``,
    default the preset's EVAL_PRESETS entry; evaluated policies are not evaluated again; into the folder of its
    scenes, `default_eval_root`, from which the claims and the eye figure are drawn too), copy Table 1
    to <root>/paper and draw Fig. 2 there. Returns <root>/paper. Raises what `train_curriculum` and
    `evaluate_runs` raise (ExperimentError for an unknown variant). ``tag``: the runs of `make rl ARGS=--tag`
    (trained, evaluated and drawn from rl/<variant>+<tag>/). ``settings``: the learner's ``--set`` items, applied to
    every cell (`train_curriculum`; `control.experiments.registry.split_settings` picks them). ``device``: where
    updates, the real detector and the policies compute ('auto': CUDA when torch sees a GPU). ``sim_detector``: the
    simulated detector in training (None: the preset's; `control.experiments.runs.sim_detector_params`).
    ``engine``: 'local' trains the cells one after the other here, 'ray' as Ray tasks of ``cpus_per_cell`` CPUs each
    (`control.experiments.grid`; a local Ray of ``ray_cpus`` CPUs, or RAY_ADDRESS's cluster), each retried
    ``retries`` times; each cell's time goes to <root>/paper/grid.json as it finishes (`record_cell`) and, with
    ``export``, its small results there and after each of its stages (`train_cell`: a grid that is stopped
    keeps in ``export`` what finished), and all that ``export`` already holds (every cell's finished stages and
    policy, its evaluation, grid.json) is put back under ``root`` first (`restore_export`): not trained or
    evaluated again, and Fig. 2, the claims, Table 1 and grid.json cover the export's cells and seeds as well
    as the command's, so a grid goes on across checkouts that keep only ``export``, one piece at a time.
    Raises control.experiments.grid.GridError naming the cells that failed (after the others finished;
    nothing is evaluated then)."""
    root = Path(root)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise ExperimentError(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    out = root / "paper"
    eval_cfg = eval_cfg or EVAL_PRESETS[preset]
    ev = default_eval_root(root, eval_cfg)
    # what an earlier checkout trained, evaluated and exported is put back: not trained or evaluated again, and
    # Fig. 2, the claims, Table 1 and grid.json are drawn from the whole export, not only from this command's cells
    exported = restore_export(export, root, tag, log) if export is not None else []
    drawn_seeds = sorted(set(seeds) | {s for _, s in exported})
    if train:
        if sim_detector:  # a file that is no calibration: one error now, not one failed cell per Ray task
            sim_detector_params(sim_detector, root)
        cells = [Cell(v, s) for v in variants for s in seeds]
        # a Ray task logs through its own print (Ray forwards it); the local engine through ``log``
        cell_fn = functools.partial(train_cell, preset=preset, root=root, tag=tag, device=device,
                                    sim_detector=sim_detector, export=export, settings=list(settings),
                                    **({"log": log} if engine == "local" else {}))
        log(f"\n##### rl: {len(cells)} cells ({preset}, engine {engine})")

        def landed(cell: Cell, entry: dict) -> None:
            record_cell(out / "grid.json", cell, entry, engine, cpus_per_cell, tag)
            if export is not None:  # again in the driver: a cell that a cluster's node trained lands here too
                export_cell(root, cell.variant, cell.seed, export, tag, video=False)
                export_grid_entries(root, [(cell.variant, cell.seed)], Path(export), tag)

        run_cells(cells, cell_fn, engine=engine, num_cpus=ray_cpus, cpus_per_cell=cpus_per_cell,
                  gpus_per_cell=1 if device == "cuda" else 0, retries=retries, log=log, on_done=landed)
    if evaluate:
        in_table = [v for v in variants if v in EVALUATED + OURS]
        log(f"\n##### eval-real-detector: {in_table}, seeds {seeds}")
        evaluate_runs(preset, root, in_table, seeds, eval_cfg, out_root=ev, tag=tag, log=log,
                      progress=progress, device=device)
        log(report(ev))
        for name in ("table1.md", "table1.json"):
            write_bytes(out / name, (ev / name).read_bytes())
        eye_figure(ev, out)
    figure2(preset, root, drawn_seeds, out, tag)
    claims = judge_claims(root, drawn_seeds, tag, eval_root=ev)
    write_json(out / "claims.json", claims)
    write_text(out / "claims.md", claims_markdown(claims))
    if (out / "grid.json").exists():
        write_text(out / "grid_time.md", grid_time_markdown(json.loads((out / "grid.json").read_text()), cpus_per_cell))
    log(f"\nTable 1: {out / 'table1.md'}\nFig. 2: {out / 'fig2.png'} (curves: {out / 'fig2_curves.csv'})\n"
        f"claims of the paper, judged: {out / 'claims.md'}\n"
        + (f"where the eye goes: {out / 'eye_behaviour.png'}\n" if evaluate else "") +
        f"videos: {ev}/<variant>/seed<k>/episode000_real.gif")
    return out
