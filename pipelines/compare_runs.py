"""Learning curves of several `make rl` stage runs side by side: deterministic evaluation success
against env steps and against training minutes (evaluation time left out where the run logged it).

    python -m pipelines.compare_runs LABEL=RUN_DIR [LABEL=RUN_DIR ...] --out curves.png [--csv table.csv]

RUN_DIR is a stage folder (or any folder with a progress.csv). Runs with the same LABEL are seeds of one
setting: each is drawn thin, their mean thick. The table lists, per run, the final and best success
with the env steps and minutes where they were reached, and the first epoch at or above --target.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from data.io import replace_atomically, repo_relative, write_text


def read_progress(run: Path) -> list[dict]:
    path = run / "progress.csv" if run.is_dir() else run
    if not path.exists():
        raise FileNotFoundError(f"no progress.csv in {run}; give a stage folder of `make rl`")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no rows yet")
    return rows


def minutes(row: dict) -> float:
    """Training minutes: train_wall_s where logged (evaluation left out), else wall_s."""
    return float(row.get("train_wall_s") or row["wall_s"]) / 60


def summary(label: str, run: Path, rows: list[dict], target: float) -> dict:
    success = np.array([float(r["eval_success_rate"]) for r in rows])
    best = int(success.argmax())
    reached = [i for i, s in enumerate(success) if s >= target]
    first = reached[0] if reached else None
    return {"setting": label, "run": repo_relative(run), "epochs": len(rows), "final_success": success[-1],
            "final_env_steps": int(rows[-1]["env_steps"]), "final_minutes": round(minutes(rows[-1]), 1),
            "best_success": success[best], "best_env_steps": int(rows[best]["env_steps"]),
            "best_minutes": round(minutes(rows[best]), 1),
            f"first_env_steps_at_{target:g}": int(rows[first]["env_steps"]) if first is not None else "",
            f"first_minutes_at_{target:g}": round(minutes(rows[first]), 1) if first is not None else ""}


def plot(groups: dict[str, list[list[dict]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    legend_rows = (len(groups) + 1) // 2
    height = 4 + 0.22 * legend_rows  # the legend goes below both panels, two columns
    fig, axes = plt.subplots(1, 2, figsize=(11, height), sharey=True)
    for k, (label, runs) in enumerate(groups.items()):
        colour = f"C{k}"
        for x_of, ax in ((lambda r: int(r["env_steps"]) / 1000, axes[0]), (minutes, axes[1])):
            for rows in runs:
                ax.plot([x_of(r) for r in rows], [float(r["eval_success_rate"]) for r in rows], color=colour,
                        alpha=0.35, lw=1)
            n = min(len(rows) for rows in runs)
            xs = np.mean([[x_of(r) for r in rows[:n]] for rows in runs], axis=0)
            ys = np.mean([[float(r["eval_success_rate"]) for r in rows[:n]] for rows in runs], axis=0)
            ax.plot(xs, ys, color=colour, lw=2.5, label=f"{label} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
    axes[0].set_xlabel("env steps (thousands)")
    axes[1].set_xlabel("training minutes (2-core CPU, evaluation excluded where logged)")
    axes[0].set_ylabel("deterministic success")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, (0.22 * legend_rows + 0.1) / height, 1, 1))
    replace_atomically(out, lambda tmp: fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".") or "png"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    p.add_argument("--out", type=Path, required=True, help="the figure (png)")
    p.add_argument("--csv", type=Path, default=None, help="the per-run table (default: next to the figure)")
    p.add_argument("--target", type=float, default=0.9)
    args = p.parse_args(argv)
    groups: dict[str, list[list[dict]]] = defaultdict(list)
    table = []
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep or not path:
            print(f"error: {item!r} is not LABEL=RUN_DIR", file=sys.stderr)
            return 2
        try:
            rows = read_progress(Path(path))
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        groups[label].append(rows)
        table.append(summary(label, Path(path), rows, args.target))
    plot(groups, args.out)
    out_csv = args.csv or args.out.with_suffix(".csv")
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=list(table[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(table)
    write_text(out_csv, text.getvalue())
    for row in table:
        print(", ".join(f"{k}={v}" for k, v in row.items() if k != "run"))
    print(f"wrote {args.out} and {out_csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
