"""The paper's experiments as a library: the grid of variants, Fig. 2 from the runs' training curves,
the run that ties training, real-detector evaluation and aggregation together, and the export of the
small results. ``root`` is a preset's artifacts folder (artifacts/<preset>): runs under <root>/rl
(`control.experiments.stage_dir`), evaluations under <root>/eval, Table 1 and Fig. 2 under <root>/paper.
``pipelines/paper.py`` (`make paper`) and ``pipelines/pipeline.py`` (`make pipeline`) wire it.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from control.claims import claims_markdown, judge_claims
from control.evaluation import tabled_evaluations
from control.experiments import VARIANTS, ExperimentError, run_name, stage_dir
from control.grid import Cell, makespan, run_cells
from data.io import save_torch, write_bytes, write_json, write_text

if TYPE_CHECKING:
    from control.evaluation import EvalConfig

#: docs/spec.md "Variants to run" (+ the no-pretraining active run of Fig. 2a, + ours: moving-camera pretraining).
GRID = ("cam-static", "cam-static-absolute", "cam-static-image", "cam-active-abstr", "cam-active-full", "cam-random",
        "cam-active-abstr-vis", "cam-active-abstr-scratch", "cam-active-abstr-nopretrain", "cam-active-abstr-randpre")
TABLE1 = ("cam-active-abstr", "cam-active-abstr-vis", "cam-active-full", "cam-random", "cam-static")
#: The variants evaluated with the real detector in distractor scenes: Table 1's, and the from-scratch run of the
#: curriculum claim and ours (rows below the paper's). The others of GRID are read at their first stage (Fig. 2a).
EVALUATED = TABLE1 + ("cam-active-abstr-scratch", "cam-active-abstr-randpre")

#: Fig. 2 panels: (label, variant, stages whose curves are drawn). The x axis is the variant's env steps
#: counted from the start of its curriculum, so pretraining costs show.
FIG2 = {
    "no distractors": (
        ("static", "cam-static", ("static-nodistr",)),
        ("static, absolute", "cam-static-absolute", ("static-nodistr",)),
        ("static, image only", "cam-static-image", ("static-nodistr",)),
        ("active + abstr, no pretraining", "cam-active-abstr-nopretrain", ("active-nodistr",)),
        ("active + abstr, pretrained static", "cam-active-abstr", ("static-nodistr", "active-nodistr")),
        ("active + abstr, pretrained moving camera (ours)", "cam-active-abstr-randpre", ("random-nodistr", "active-nodistr")),
    ),
    "distractors": (
        ("active + abstr", "cam-active-abstr", ("distractors",)),
        ("active + abstr + visibility", "cam-active-abstr-vis", ("distractors",)),
        ("active full", "cam-active-full", ("distractors",)),
        ("random camera", "cam-random", ("distractors",)),
        ("static", "cam-static", ("distractors",)),
        ("active + abstr, from scratch", "cam-active-abstr-scratch", ("distractors",)),
        ("active + abstr, pretrained moving camera (ours)", "cam-active-abstr-randpre", ("distractors",)),
    ),
}


def read_curve(root: Path, variant: str, seed: int, stages: tuple[str, ...],
               tag: str = "") -> tuple[np.ndarray, np.ndarray] | None:
    """(cumulative env steps, eval success) of the given stages of one run; earlier curriculum stages
    shift the x axis. None where a stage has no progress yet."""
    offset, xs, ys = 0, [], []
    for stage in VARIANTS[variant][1]:
        path = stage_dir(root, variant, seed, stage.name, tag) / "progress.csv"
        if not path.exists():
            if stage.name in stages:
                return None
            break
        rows = list(csv.DictReader(path.open()))
        if stage.name in stages:
            xs += [offset + int(r["env_steps"]) for r in rows]
            ys += [float(r["eval_success_rate"]) for r in rows]
        if rows:
            offset += int(rows[-1]["env_steps"])
    return (np.array(xs), np.array(ys)) if xs else None


def mean_se(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 50):
    """Seeds' curves interpolated on a common grid (over the range all of them cover): mean, SE."""
    lo, hi = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
    x = np.linspace(lo, hi, points) if hi > lo else np.array([hi])
    y = np.stack([np.interp(x, cx, cy) for cx, cy in curves])
    se = y.std(axis=0, ddof=1) / np.sqrt(len(curves)) if len(curves) > 1 else np.zeros(len(x))
    return x, y.mean(axis=0), se


def figure2(preset: str, root: Path, seeds: list[int], out_dir: Path, tag: str = "") -> list[dict]:
    """Draw the two panels from whatever runs of ``root`` exist (``preset`` names them in the title; ``tag``:
    the runs made with that tag) into <out_dir>/fig2.png and fig2_curves.csv; returns the aggregated curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    rows = []
    for ax, (panel, entries) in zip(axes, FIG2.items()):
        for label, variant, stages in entries:
            curves = [c for s in seeds if (c := read_curve(root, variant, s, stages, tag)) is not None]
            if not curves:
                continue
            x, m, se = mean_se(curves)
            color = plt.cm.tab10(GRID.index(variant) % 10)  # one colour per variant in both panels
            ax.plot(x, m, color=color, label=f"{label} ({len(curves)} seed{'s' if len(curves) > 1 else ''})")
            ax.fill_between(x, m - se, m + se, color=color, alpha=0.2)
            rows += [{"panel": panel, "curve": label, "variant": variant, "seeds": len(curves), "env_steps": int(a),
                      "success_mean": round(float(b), 4), "success_se": round(float(c), 4)} for a, b, c in zip(x, m, se)]
        ax.set_title(f"{panel} (simulated detector, per-epoch evaluation)")
        ax.set_xlabel("env steps (from the start of the curriculum)")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8, loc="upper left")
    fig.suptitle(f"Fig. 2 ({preset} preset{f', runs tagged {tag}' if tag else ''}): mean and standard error over seeds {seeds}")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(out_dir / "fig2.png", buf.getvalue())
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=["panel", "curve", "variant", "seeds", "env_steps", "success_mean", "success_se"])
    w.writeheader()
    w.writerows(rows)
    write_text(out_dir / "fig2_curves.csv", text.getvalue())
    return rows


#: occlusion at the start of an episode (1 - the cube's visible fraction), the eye figure's bins
EYE_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)


def eye_figure(eval_root: Path, out_dir: Path, mode: str = "real") -> list[dict]:
    """Where the learned eye goes, at a glance: for every evaluated run under ``eval_root`` (<root>/eval), the
    camera's net move (cm) and the success against the occlusion at the episode's start, binned (EYE_BINS),
    over all its seeds' ``mode``-detector episodes; <out_dir>/eye_behaviour.png and .csv. Runs evaluated
    before the eye record existed are left out. Returns the csv's rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eval_root = Path(eval_root)
    rows = []
    per_run: dict[str, list[dict]] = {}
    for path, record in tabled_evaluations(eval_root).items():  # the evaluations Table 1 counts
        per_run.setdefault(path.parent.parent.name, []).extend(record["results"].get(mode, {}).get("episodes", []))
    for run, episodes in per_run.items():
        episodes = [e for e in episodes if "camera_displacement_m" in e]
        if not episodes:
            continue
        occ = 1 - np.array([e["start_visible_fraction"] for e in episodes])
        moved = 100 * np.array([e["camera_displacement_m"] for e in episodes])
        success = np.array([e["success"] for e in episodes], float)
        which = np.clip(np.digitize(occ, EYE_BINS[1:-1], right=True), 0, len(EYE_BINS) - 2)
        for b in range(len(EYE_BINS) - 1):
            m = which == b
            if m.any():
                rows.append({"run": run, "occlusion_lo": EYE_BINS[b], "occlusion_hi": EYE_BINS[b + 1],
                             "episodes": int(m.sum()), "camera_moved_cm": round(float(moved[m].mean()), 2),
                             "success": round(float(success[m].mean()), 3)})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for run in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == run]
        x = [(r["occlusion_lo"] + r["occlusion_hi"]) / 2 for r in rs]
        n = sum(r["episodes"] for r in rs)
        axes[0].plot(x, [r["camera_moved_cm"] for r in rs], "o-", label=f"{run} ({n} episodes)")
        axes[1].plot(x, [r["success"] for r in rs], "o-", label=run)
    for ax, ylabel in zip(axes, ("camera's net move in the episode (cm)", "success rate")):
        ax.set_xlabel("occlusion of the cube at the start (1 - visible fraction)")
        ax.set_ylabel(ylabel)
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[1].set_ylim(-0.02, 1.02)
    if rows:
        axes[0].legend(fontsize=8)
    fig.suptitle(f"Where the eye goes: distractor scenes, {mode} detector, episodes binned by the start's occlusion")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(Path(out_dir) / "eye_behaviour.png", buf.getvalue())
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=["run", "occlusion_lo", "occlusion_hi", "episodes", "camera_moved_cm", "success"])
    w.writeheader()
    w.writerows(rows)
    write_text(Path(out_dir) / "eye_behaviour.csv", text.getvalue())
    return rows


def export_policy(checkpoint: Path, dest: Path) -> Path:
    """The policy of a `make rl` stage checkpoint as ``dest`` (policy.pt): weights and normalisers, no
    optimiser state and no RNG streams; loads with `control.experiments.load_policy`."""
    from control.agents.train import load_checkpoint

    ck = load_checkpoint(Path(checkpoint))
    ck["agent"] = {k: val for k, val in ck["agent"].items() if not k.endswith("_opt")}
    for key in ("rng", "agent_rng", "torch_rng", "replay_index"):
        ck.pop(key, None)
    save_torch(Path(dest), ck)
    return Path(dest)


def _copy(src: Path, dst: Path, written: list[Path]) -> None:
    """``src`` to ``dst`` (atomically) where it exists, noted in ``written``."""
    if src.exists():
        write_bytes(dst, src.read_bytes())
        written.append(dst)


def _copy_policy(src: Path, dst: Path, written: list[Path]) -> None:
    """A stage's policy (`control.experiments.stage_policy`) to ``dst``: a restored policy as it is, a
    checkpoint without its optimiser state (`export_policy`)."""
    from control.experiments import RESTORED_POLICY

    if src.name == RESTORED_POLICY:
        _copy(src, dst, written)
    else:
        written.append(export_policy(src, dst))


def export_stage(stage: Path, dest: Path, policy: bool = True) -> list[Path]:
    """One stage's small results into ``dest``: its progress.csv and config.json and, with ``policy``, its
    checkpoint as policy.pt (`export_policy`). Returns the files written (what exists of them)."""
    stage, dest = Path(stage), Path(dest)
    written: list[Path] = []
    for name in ("progress.csv", "config.json"):
        _copy(stage / name, dest / name, written)
    if policy and (stage / "checkpoint.pt").exists():
        written.append(export_policy(stage / "checkpoint.pt", dest / "policy.pt"))
    return written


def export_cell(root: Path, variant: str, seed: int, dest: Path, tag: str = "", video: bool = True) -> list[Path]:
    """One (variant, seed) run's small results into ``dest``: per stage progress.csv and config.json, the final
    policy (`export_policy`; where the last stage has not finished, the policy of the last finished stage in
    that stage's folder instead, so that `restore_cell` can go on from it), the policies of the finished stages
    that another variant takes (`borrow_stages`) in their folders, its evaluation and, with ``video``, its first
    episode video (what exists)."""
    from control.experiments import stage_policy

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
        lent = {run / st.name / "policy.pt": d for st, d in zip(stages[:done], dirs)
                if st.name in _lent_stages(variant) and stage_policy(d).exists()}
        if src.exists():
            _copy_policy(src, keep, written)
            for dst, d in lent.items():
                if dst != keep:
                    _copy_policy(stage_policy(d), dst, written)
            for old in [run / "policy.pt"] + [run / st.name / "policy.pt" for st in stages]:
                if old != keep and old not in lent and old.exists():
                    old.unlink()  # one policy per cell: the final one, or the one to go on from
    ev = root / "eval" / name / f"seed{seed}"
    for file in ("eval.json",) + (("episode000_real.gif",) if video else ()):
        _copy(ev / file, dest / "eval" / name / f"seed{seed}" / file, written)
    return written


def _lent_stages(variant: str) -> set[str]:
    """The stages of ``variant`` after which another variant's curriculum goes its own way
    (`control.experiments.shared_stages`): their policies are what `borrow_stages` lends, so an export keeps them."""
    from control.experiments import shared_stages

    stages = VARIANTS[variant][1]
    return {stages[n - 1].name for other in VARIANTS if (n := shared_stages(variant, other))}


def _finished_prefix(dirs: list[Path]) -> int:
    """How many stages, from the first on, have finished (`control.experiments.stage_finished`)."""
    from control.experiments import stage_finished

    done = 0
    while done < len(dirs) and stage_finished(dirs[done]):
        done += 1
    return done


def export_results(root: Path, variants: list[str], seeds: list[int], dest: Path, tag: str = "") -> list[Path]:
    """Copy what is worth keeping in the repository to ``dest``: every run's `export_cell` (one episode
    video per variant), Table 1, Fig. 2, the claims, the eye figure and the grid's cell times."""
    root, dest = Path(root), Path(dest)
    written = []
    for v in variants:
        for s in seeds:
            written += export_cell(root, v, s, dest, tag, video=s == seeds[0])
    for name in ("table1.md", "table1.json", "fig2.png", "fig2_curves.csv", "claims.md", "claims.json",
                 "eye_behaviour.png", "eye_behaviour.csv", "grid.json", "grid_time.md"):
        _copy(root / "paper" / name, dest / name, written)
    return written


def restore_cell(export: Path, root: Path, variant: str, seed: int, tag: str = "") -> list[str]:
    """Put what an earlier checkout trained of a cell and exported (`export_cell` into ``export``) back under
    ``root``, so that the grid trains only what is missing: each finished stage's progress.csv and config.json
    into its folder, and the policy to go on from (the final one, or the last finished stage's) as that stage's
    RESTORED_POLICY (`control.experiments.restored_policy`), as are the policies another variant takes
    (`borrow_stages`); `train_curriculum` then skips those stages and the
    next one starts from that policy. Nothing is put back where ``root`` has a run of the cell, or where the
    export has no finished stage with its policy. Returns the stages put back."""
    from control.experiments import RESTORED_POLICY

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
            _copy(src / st.name / "policy.pt", d / RESTORED_POLICY, written)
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
    real-detector eval.json where ``root`` has none (`evaluate_runs` then does not evaluate that policy again
    and Table 1 counts it), and grid.json's cells that ``root``'s record lacks. Returns the export's cells."""
    export, root = Path(export), Path(root)
    cells = exported_cells(export, tag)
    for v, s in cells:
        if put_back := restore_cell(export, root, v, s, tag):
            log(f"{v} seed {s}: stages {put_back} put back from {export}; not trained again")
        rel = Path("eval") / run_name(v, tag) / f"seed{s}" / "eval.json"
        if not (root / rel).exists():
            _copy(export / rel, root / rel, [])
    if (export / "grid.json").exists():
        _merge_cells(root / "paper" / "grid.json", json.loads((export / "grid.json").read_text()).get("cells", []),
                     replace=False)
    return cells


def _merge_cells(grid_json: Path, new: list[dict], replace: bool = True) -> None:
    """``grid_json``'s record with the cell entries ``new``, sorted by (variant, seed): an entry of a cell the
    record has replaces it (``replace``) or is dropped."""
    record = json.loads(grid_json.read_text()) if grid_json.exists() else {"cells": []}
    key = lambda c: (c["variant"], c["seed"])  # noqa: E731
    have, incoming = {key(c) for c in record.get("cells", [])}, {key(c) for c in new}
    kept = [c for c in record.get("cells", []) if not (replace and key(c) in incoming)]
    added = [c for c in new if replace or key(c) not in have]
    if added:
        record["cells"] = sorted(kept + added, key=key)
        write_json(grid_json, record)


def _has_run(dirs: list[Path]) -> bool:
    """Whether any of a cell's stage folders holds something (a run of the cell's own)."""
    return any(d.exists() and any(d.iterdir()) for d in dirs)


def _put_prefix(src_dirs: list[Path], dirs: list[Path], policy: Path, written: list[Path]) -> None:
    """The finished stages ``src_dirs`` as a restored prefix of ``dirs``: each one's progress.csv and config.json,
    and ``policy`` (`_copy_policy`) as the last one's RESTORED_POLICY, which `train_curriculum` goes on from."""
    from control.experiments import RESTORED_POLICY

    for src, d in zip(src_dirs, dirs):
        for file in ("progress.csv", "config.json"):
            _copy(src / file, d / file, written)
    _copy_policy(policy, dirs[len(src_dirs) - 1] / RESTORED_POLICY, written)


def borrow_stages(root: Path, variant: str, seed: int, tag: str = "") -> tuple[str, list[str]] | None:
    """Where another variant has already trained, at this seed, the stages ``variant``'s curriculum begins with
    (`control.experiments.shared_stages`: the same architecture and stages, hence the same run), put them
    under ``variant``'s folders as a restored prefix, as `restore_cell` does: each stage's progress.csv and
    config.json (which names the variant that trained it), and the last one's policy as its RESTORED_POLICY;
    `train_curriculum` then trains only the stages after it. The variant with the most finished shared stages
    lends them. Nothing is done where ``variant`` has a run of its own under ``root``. Returns (the variant that
    lent, the stages taken), or None."""
    from control.experiments import shared_stages, stage_policy

    stages = VARIANTS[variant][1]
    dirs = [stage_dir(root, variant, seed, st.name, tag) for st in stages]
    if _has_run(dirs):
        return None
    lenders = []
    for other in VARIANTS:
        if n := shared_stages(variant, other):
            other_dirs = [stage_dir(root, other, seed, st.name, tag) for st in stages[:n]]
            done = _finished_prefix(other_dirs)
            if done and stage_policy(other_dirs[done - 1]).exists():
                lenders.append((done, other, other_dirs))
    if not lenders:
        return None
    done, other, other_dirs = max(lenders, key=lambda lender: lender[0])
    _put_prefix(other_dirs[:done], dirs, stage_policy(other_dirs[done - 1]), [])
    return other, [st.name for st in stages[:done]]


def record_cell(grid_json: Path, cell: Cell, entry: dict, engine: str, cpus_per_cell: float) -> None:
    """Add (or replace) one finished cell's times in ``grid_json``, so the record grows cell by cell and a
    grid resumed in another run keeps the cells of the earlier ones. ``wall_s``: this run's time on the cell
    (near 0 where its stages had finished before); ``stages_wall_s``: its stages' own clocks, which carry
    over resumes, i.e. what the cell cost in all (less the stages it took from another variant). A cell whose
    stages were all put back from an export (none trained here) keeps the entry the record has, with the time
    and date of the run that trained it; it is added only where the record lacks it."""
    # train_cell's stage summaries; a stage another variant trained (borrow_stages) is that variant's time
    stages_wall = round(sum(st["wall_s"] for st in entry["result"] if "trained_by" not in st), 1)
    put_back = bool(entry["result"]) and all(st.get("restored") for st in entry["result"])
    _merge_cells(Path(grid_json), replace=not put_back, new=[{
        "variant": cell.variant, "seed": cell.seed, "wall_s": entry["wall_s"], "stages_wall_s": stages_wall,
        "engine": engine, "cpus_per_cell": cpus_per_cell, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "machine": entry.get("machine"), "stages": entry["result"]}])


def _machine_name(m: dict | None) -> str:
    if not m:
        return "not recorded (an entry from before grid.json named machines)"
    return ", ".join([m["cpu"]] + ([f"cache {m['cache']}"] if m.get("cache") else []) + [f"{m['cpus']} CPUs"]
                     + ([m["gpu"]] if m.get("gpu") else []))


def grid_time_markdown(record: dict, cpus_per_cell: float = 2, cores: Sequence[int] = (2, 8, 16, 32, 64)) -> str:
    """What the grid of ``record`` (grid.json) cost, from its cells' measured training times: the cell-hours
    on each machine they ran on, one cell at a time (the time on a 2-core machine), and the hours it would take
    on N cores with ``cpus_per_cell`` CPUs per cell (`control.grid.makespan`: N // cpus_per_cell cells at once,
    longest first). On N cores a cell that takes its first stages from another variant (`borrow_stages`) may
    start beside its lender and train them itself, so there it counts them; one at a time it does not. The
    real-detector evaluation after training is not in grid.json and not counted."""
    cells = record.get("cells", [])
    if not cells:
        return "# What the grid cost\n\nNo cell recorded yet.\n"
    own = [c["stages_wall_s"] for c in cells]
    alone = [sum(st["wall_s"] for st in c["stages"]) for c in cells]  # with the stages it borrowed
    by_machine: dict[str, list[dict]] = {}
    for c in cells:
        by_machine.setdefault(_machine_name(c.get("machine")), []).append(c)
    lines = ["# What the grid cost", "",
             f"{len(cells)} cells of grid.json, their stages' own clocks (training only; the real-detector evaluation "
             f"is not counted). Made by `control.paper.grid_time_markdown`.", "",
             "| machine | cells | training hours |", "|---|---|---|"]
    for name, group in sorted(by_machine.items()):
        lines.append(f"| {name} | {len(group)} | {sum(c['stages_wall_s'] for c in group) / 3600:.1f} |")
    lines += [f"| all | {len(cells)} | {sum(own) / 3600:.1f} |", "",
              f"On N cores, {cpus_per_cell:g} CPUs per cell, longest cell first, each cell at its measured time "
              f"(on whichever machine above measured it), a cell that borrows stages training them itself:", "",
              "| cores | cells at once | hours |", "|---|---|---|"]
    for n in cores:
        slots = max(int(n // cpus_per_cell), 1)
        hours = (sum(own) if slots == 1 else makespan(alone, slots)) / 3600
        lines.append(f"| {n} | {slots} | {hours:.1f} |")
    return "\n".join(lines) + "\n"


def train_cell(variant: str, seed: int, *, preset: str, root: Path, tag: str = "", device: str = "auto",
               sim_detector: str | None = None, export: Path | None = None,
               log: Callable[[str], None] = print) -> list[dict]:
    """One cell of the grid: `control.experiments.train_curriculum` of (variant, seed); its stage summaries.
    With ``export``, the cell's small results go there after each stage (`export_cell`), so that a cell
    stopped mid-curriculum keeps its finished stages for `restore_cell`."""
    from control.experiments import train_curriculum

    log(f"\n##### rl: {variant}, seed {seed} ({preset})")
    if lent := borrow_stages(root, variant, seed, tag):
        log(f"stages {lent[1]} are {lent[0]}'s of seed {seed} (the same run: control.experiments.shared_stages); "
            f"taken from it, not trained again")
    on_stage = None if export is None else (lambda _: export_cell(root, variant, seed, export, tag, video=False))
    return train_curriculum(variant, preset, seed, root, tag=tag, log=log, device=device, sim_detector=sim_detector,
                            on_stage=on_stage)


def run_paper(preset: str, root: Path, variants: list[str], seeds: list[int], *, train: bool = True,
              evaluate: bool = True, eval_cfg: EvalConfig | None = None, tag: str = "",
              log: Callable[[str], None] = print, progress: Callable | None = None, device: str = "auto",
              sim_detector: str | None = None, engine: str = "local", ray_cpus: int | None = None,
              cpus_per_cell: float = 2, retries: int = 2, export: Path | None = None) -> Path:
    """Train every (variant, seed) at ``preset`` through its curriculum under ``root`` (finished stages are
    skipped, interrupted ones resume), evaluate those of Table 1 with the real detector (``eval_cfg``,
    default the preset's EVAL_PRESETS entry; evaluated policies are not evaluated again), copy Table 1
    to <root>/paper and draw Fig. 2 there. Returns <root>/paper. Raises what `train_curriculum` and
    `evaluate_runs` raise (ExperimentError for an unknown variant). ``tag``: the runs of `make rl ARGS=--tag`
    (trained, evaluated and drawn from rl/<variant>+<tag>/). ``device``: where updates, the real detector and
    the policies compute ('auto': CUDA when torch sees a GPU). ``sim_detector``: the simulated detector in
    training (None: the preset's; `control.experiments.sim_detector_params`). ``engine``: 'local' trains the
    cells one after the other here, 'ray' as Ray tasks of ``cpus_per_cell`` CPUs each (`control.grid`; a local
    Ray of ``ray_cpus`` CPUs, or RAY_ADDRESS's cluster), each retried ``retries`` times; each cell's time goes
    to <root>/paper/grid.json as it finishes (`record_cell`) and, with ``export``, its small results there and
    after each of its stages (`train_cell`: a grid that is stopped keeps in ``export`` what finished), and all
    that ``export`` already holds (every cell's finished stages and policy, its evaluation, grid.json) is put back
    under ``root`` first (`restore_export`): not trained or evaluated again, and Fig. 2, the claims, Table 1 and
    grid.json cover the export's cells and seeds as well as the command's, so a grid goes on across checkouts
    that keep only ``export``, one piece at a time. Raises control.grid.GridError naming the cells that failed
    (after the others finished; nothing is evaluated then)."""
    from control.evaluation import EVAL_PRESETS, evaluate_runs, report

    root = Path(root)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise ExperimentError(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    out = root / "paper"
    # what an earlier checkout trained, evaluated and exported is put back: not trained or evaluated again, and
    # Fig. 2, the claims, Table 1 and grid.json are drawn from the whole export, not only from this command's cells
    exported = restore_export(export, root, tag, log) if export is not None else []
    drawn_seeds = sorted(set(seeds) | {s for _, s in exported})
    if train:
        cells = [Cell(v, s) for v in variants for s in seeds]
        # a Ray task logs through its own print (Ray forwards it); the local engine through ``log``
        cell_fn = functools.partial(train_cell, preset=preset, root=root, tag=tag, device=device,
                                    sim_detector=sim_detector, export=export,
                                    **({"log": log} if engine == "local" else {}))
        log(f"\n##### rl: {len(cells)} cells ({preset}, engine {engine})")

        def landed(cell: Cell, entry: dict) -> None:
            record_cell(out / "grid.json", cell, entry, engine, cpus_per_cell)
            if export is not None:  # again in the driver: a cell that a cluster's node trained lands here too
                export_cell(root, cell.variant, cell.seed, export, tag, video=False)
                _copy(out / "grid.json", Path(export) / "grid.json", [])

        run_cells(cells, cell_fn, engine=engine, num_cpus=ray_cpus, cpus_per_cell=cpus_per_cell,
                  gpus_per_cell=1 if device == "cuda" else 0, retries=retries, log=log, on_done=landed)
    if evaluate:
        in_table = [v for v in variants if v in EVALUATED]
        log(f"\n##### eval-real-detector: {in_table}, seeds {seeds}")
        ev = root / "eval"
        evaluate_runs(preset, root, in_table, seeds, eval_cfg or EVAL_PRESETS[preset], out_root=ev, tag=tag, log=log,
                      progress=progress, device=device)
        log(report(ev))
        for name in ("table1.md", "table1.json"):
            write_bytes(out / name, (ev / name).read_bytes())
        eye_figure(ev, out)
    figure2(preset, root, drawn_seeds, out, tag)
    claims = judge_claims(root, drawn_seeds, tag)
    write_json(out / "claims.json", claims)
    write_text(out / "claims.md", claims_markdown(claims))
    if (out / "grid.json").exists():
        write_text(out / "grid_time.md", grid_time_markdown(json.loads((out / "grid.json").read_text()), cpus_per_cell))
    log(f"\nTable 1: {out / 'table1.md'}\nFig. 2: {out / 'fig2.png'} (curves: {out / 'fig2_curves.csv'})\n"
        f"claims of the paper, judged: {out / 'claims.md'}\n"
        + (f"where the eye goes: {out / 'eye_behaviour.png'}\n" if evaluate else "") +
        f"videos: {root / 'eval'}/<variant>/seed<k>/episode000_real.gif")
    return out
