"""The figures drawn from a preset's runs: Fig. 2 (the training curves of the grid's variants, mean and standard
error over seeds) and where the learned eye goes (the camera's move and the success against the occlusion at an
episode's start, from the real-detector evaluations)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from control.experiments.evaluation import tabled_evaluations, write_eye_table
from control.experiments.eye import HIDDEN_START_VISIBLE, eye_rows
from control.experiments.runs import stage_dir
from control.experiments.variants import GRID, VARIANTS
from data.io import write_bytes, write_text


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


def _write_png(fig, path: Path, dpi: int = 110) -> None:
    """``fig`` as a PNG at ``path``, written atomically, and closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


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
    _write_png(fig, out_dir / "fig2.png")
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
    records = tabled_evaluations(eval_root)  # the evaluations Table 1 counts
    for path, record in records.items():
        per_run.setdefault(path.parent.parent.name, []).extend(record["results"].get(mode, {}).get("episodes", []))
    for run, episodes in per_run.items():
        episodes = [e for e in episodes if "camera_displacement_m" in e]
        if not episodes:
            continue
        moved = 100 * np.array([e["camera_displacement_m"] for e in episodes])
        success = np.array([e["success"] for e in episodes], float)
        which = _occlusion_bins(episodes)
        for b in range(len(EYE_BINS) - 1):
            m = which == b
            if m.any():
                rows.append({"run": run, "occlusion_lo": EYE_BINS[b], "occlusion_hi": EYE_BINS[b + 1],
                             "episodes": int(m.sum()), "camera_moved_cm": round(float(moved[m].mean()), 2),
                             "success": round(float(success[m].mean()), 3)})
    named = [{**r, "policy": {**r.get("policy", {}), "run": p.parent.parent.name}} for p, r in records.items()]
    eye = write_eye_table(named, out_dir) if mode == "real" else eye_rows(named, mode)
    fig, grid = plt.subplots(2, 3, figsize=(15, 8))
    axes = grid[0]
    _eye_bars(grid[1], eye)
    for run in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == run]
        x = [(r["occlusion_lo"] + r["occlusion_hi"]) / 2 for r in rs]
        n = sum(r["episodes"] for r in rs)
        axes[0].plot(x, [r["camera_moved_cm"] for r in rs], "o-", label=f"{run} ({n} episodes)")
        axes[1].plot(x, [r["success"] for r in rs], "o-", label=run)
    _detected_by_occlusion(axes[2], per_run)
    for ax, ylabel in zip(axes, ("camera's net move in the episode (cm)", "success rate")):
        ax.set_xlabel("occlusion of the cube at the start (1 - visible fraction)")
        ax.set_ylabel(ylabel)
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[1].set_ylim(-0.02, 1.02)
    if rows:
        axes[0].legend(fontsize=8)
    fig.suptitle(f"Where the eye goes and what it finds: distractor scenes, {mode} detector (top: episodes binned by "
                 f"the start's occlusion; bottom: all scenes and hidden-start scenes, v < {HIDDEN_START_VISIBLE})")
    fig.tight_layout()
    _write_png(fig, Path(out_dir) / "eye_behaviour.png")
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=["run", "occlusion_lo", "occlusion_hi", "episodes", "camera_moved_cm", "success"])
    w.writeheader()
    w.writerows(rows)
    write_text(Path(out_dir) / "eye_behaviour.csv", text.getvalue())
    return rows


def _occlusion_bins(episodes: list[dict]) -> np.ndarray:
    """Each episode's bin of EYE_BINS by the cube's occlusion at its start (1 - visible fraction)."""
    occ = 1 - np.array([e["start_visible_fraction"] for e in episodes])
    return np.clip(np.digitize(occ, EYE_BINS[1:-1], right=True), 0, len(EYE_BINS) - 2)


def _detected_by_occlusion(ax, per_run: dict[str, list[dict]]) -> None:
    """The fraction of steps with the cube detected against the start's occlusion, per run."""
    for run, episodes in per_run.items():
        episodes = [e for e in episodes if "start_visible_fraction" in e and "detection_rate" in e]
        if not episodes:
            continue
        det = np.array([e["detection_rate"] for e in episodes])
        which = _occlusion_bins(episodes)
        x = [(EYE_BINS[b] + EYE_BINS[b + 1]) / 2 for b in range(len(EYE_BINS) - 1) if (which == b).any()]
        y = [det[which == b].mean() for b in range(len(EYE_BINS) - 1) if (which == b).any()]
        ax.plot(x, y, "o-", label=run)
    ax.set_xlabel("occlusion of the cube at the start (1 - visible fraction)")
    ax.set_ylabel("fraction of steps with the cube detected")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)


def _eye_bars(axes, eye: dict[str, dict]) -> None:
    """Bars per run, all scenes beside hidden-start scenes: ever detected, the median step of the first detection
    (an episode that never detects past the last step), the estimate's error."""
    runs = list(eye)
    x = np.arange(len(runs))
    panels = (("ever_detected", "episodes that ever detect the cube"),
              ("first_detection_median", "median step of the first detection"),
              ("estimate_error_cm", "estimate error over the episode (cm)"))
    for ax, (key, title) in zip(axes, panels):
        for k, (scenes, hatch) in enumerate((("all", None), ("hidden start", "//"))):
            vals = [eye[r][scenes][key] for r in runs]
            never = [v is None and eye[r][scenes]["episodes"] > 0 for v, r in zip(vals, runs)]
            heights = [21.0 if n else (v or 0.0) for v, n in zip(vals, never)]
            bars = ax.bar(x + (k - 0.5) * 0.4, heights, 0.4, label=scenes, hatch=hatch, alpha=0.8)
            for b, n in zip(bars, never):
                if n:
                    ax.annotate("never", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", fontsize=7)
        ax.set_xticks(x, runs, rotation=30, ha="right", fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    if runs:
        axes[0].legend(fontsize=8)



#: The eye-swap figure's panels after the per-policy success: (metric of `eye_metrics`, title).
SWAP_PANELS = (("success", "success"), ("ever_detected", "episodes that ever detect the cube"),
               ("detected_steps", "fraction of steps with the cube detected"),
               ("visible_fraction", "cube's visible fraction over the episode"),
               ("estimate_error_cm", "estimate error over the episode (cm)"),
               ("camera_travel_cm_per_step", "camera travel (cm / step)"))


def eye_swap_figure(study, labels: tuple[str, str], out: Path, mode: str = "real") -> dict:
    """The same policies with two eyes (`control.experiments.compare.PairedStudy`: the policies' own evaluation
    and one with the camera replaced, or any two evaluations of them), side by side: each policy's success with the
    one and the other (a line joins a policy's two), then per run and eye, the seeds pooled, the eye's metrics
    (`control.experiments.eye`) on all scenes and on the hidden-start scenes, and which eye detects a hidden cube
    first (`_first_shares`). PNG at ``out``. Returns what it drew: {"policies": [(run, seed, base success, other
    success)], "eyes": {label: eye_rows}, "first": {run: (base first, other first, same step)}}."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roots = dict(zip(labels, (study.base_root, study.other_root)))
    records = {label: [{**json.loads((root / p.run / f"seed{p.seed}" / "eval.json").read_text()), "policy": {"run": p.run}}
                       for p in study.pairs] for label, root in roots.items()}
    eyes = {label: eye_rows(rs, mode) for label, rs in records.items()}
    policies = [(p.run, p.seed, float(p.base.mean()), float(p.other.mean())) for p in study.pairs]
    runs = sorted({p.run for p in study.pairs})
    fig, grid = plt.subplots(2, 4, figsize=(18, 8))
    ax = grid[0][0]
    for k, run in enumerate(runs):
        for _, seed, b, o in [q for q in policies if q[0] == run]:
            ax.plot([2 * k, 2 * k + 1], [b, o], "-", color="0.6", zorder=1)
            ax.scatter([2 * k, 2 * k + 1], [b, o], c=["C0", "C1"], zorder=2)
    ax.set_xticks([x for k in range(len(runs)) for x in (2 * k, 2 * k + 1)],
                  [f"{run}\n{lab}" if j == 0 else lab for run in runs for j, lab in enumerate(labels)],
                  fontsize=7, rotation=20, ha="right")
    ax.set_ylabel("success rate")
    ax.set_title("success in each of the two evaluations (a line per run and seed)", fontsize=9)
    ax.grid(alpha=0.3)
    bars = [a for row in grid for a in row][1:1 + len(SWAP_PANELS)]
    x = np.arange(len(runs))
    for ax, (key, title) in zip(bars, SWAP_PANELS):
        for j, label in enumerate(labels):
            for s, (scenes, hatch) in enumerate((("all", None), ("hidden start", "//"))):
                vals = [eyes[label][r][scenes][key] if r in eyes[label] else None for r in runs]
                ax.bar(x + (2 * j + s - 1.5) * 0.2, [v or 0.0 for v in vals], 0.2, color=f"C{j}", hatch=hatch,
                       alpha=0.55 + 0.3 * s, label=f"{label}, {scenes}")
        ax.set_xticks(x, runs, rotation=20, ha="right", fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    # one legend for every bar panel, below them all: inside a panel it hid that panel's bars
    handles, names = bars[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=8, frameon=False)
    first = _first_shares(study, runs)
    rest = [a for row in grid for a in row][1 + len(SWAP_PANELS):]
    if first and rest:
        ax = rest.pop(0)
        for j, (what, title) in enumerate(((0, f"{labels[0]} first"), (1, f"{labels[1]} first"), (2, "same step"))):
            ax.bar(x + (j - 1) * 0.27, [first[r][what] if r in first else 0.0 for r in runs], 0.27,
                   color=("C0", "C1", "0.7")[j], label=title)
        ax.set_xticks(x, runs, rotation=20, ha="right", fontsize=7)
        ax.set_title("hidden starts: which eye detects the cube first (share of scenes)", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")
    for ax in rest:
        ax.axis("off")
    episodes = len(study.pairs[0].base)
    # the two folders pair by run and seed: one policy with two eyes, or two policies of one run and seed
    fig.suptitle(f"{labels[0]} and {labels[1]}, paired by run, seed and scene: {mode} detector, {episodes} "
                 f"distractor scenes per pair (hatched: hidden-start scenes, v < {HIDDEN_START_VISIBLE})")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _write_png(fig, Path(out), dpi=100)
    return {"policies": policies, "eyes": eyes, "first": first}


def _first_shares(study, runs: list[str]) -> dict[str, tuple[float, float, float]]:
    """Per run whose every policy has `control.experiments.compare.first_detections`, its hidden-start scenes
    pooled over the policies: the shares where the base detects the cube at an earlier step, where the other
    does, and where both first detect it at the same step (or neither ever does)."""
    from control.experiments.compare import pooled_first_detections

    shares = {}
    for run in runs:
        pairs = [p for p in study.pairs if p.run == run]
        if not all(p.first is not None for p in pairs):
            continue
        fb, fo = pooled_first_detections(pairs)
        if len(fb):
            shares[run] = (float((fb < fo).mean()), float((fo < fb).mean()), float((fb == fo).mean()))
    return shares
