"""`make paper`: the paper's experiments — every variant over several seeds through its curriculum,
evaluated with the real detector, aggregated into Table 1 and the two panels of Fig. 2.

    python -m pipelines.paper --preset cpu --variants cam-static cam-active-abstr --seeds 0 1

Finished stages are skipped and interrupted ones resume (pipelines.rl), evaluated policies are not
evaluated again (pipelines.eval_real_detector). Writes artifacts/<preset>/paper/: table1.md/.json,
fig2.png (success vs env steps, mean with shaded standard error over seeds), fig2_curves.csv.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

import numpy as np

from data.io import save_torch, write_bytes, write_text
from pipelines.common import PRESETS, artifacts_dir

#: docs/spec.md "Variants to run" (+ the no-pretraining active run of Fig. 2a, + ours: moving-camera pretraining).
GRID = ("cam-static", "cam-static-absolute", "cam-static-image", "cam-active-abstr", "cam-active-full", "cam-random",
        "cam-active-abstr-vis", "cam-active-abstr-scratch", "cam-active-abstr-nopretrain", "cam-active-abstr-randpre")
TABLE1 = ("cam-active-abstr", "cam-active-abstr-vis", "cam-active-full", "cam-random", "cam-static")

#: Fig. 2 panels: (label, variant, stages whose curves are drawn). The x axis is the variant's env steps
#: counted from the start of its curriculum, so pretraining costs show.
FIG2 = {
    "no distractors": (
        ("static", "cam-static", ("static-nodistr",)),
        ("static, absolute", "cam-static-absolute", ("static-nodistr",)),
        ("static, image only", "cam-static-image", ("static-nodistr",)),
        ("active + abstr", "cam-active-abstr-nopretrain", ("active-nodistr",)),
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


def read_curve(preset: str, variant: str, seed: int, stages: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """(cumulative env steps, eval success) of the given stages of one run; earlier curriculum stages
    shift the x axis. None where a stage has no progress yet."""
    from pipelines.rl import VARIANTS, stage_dir

    offset, xs, ys = 0, [], []
    for stage in VARIANTS[variant][1]:
        path = stage_dir(preset, variant, seed, stage.name) / "progress.csv"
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


def figure2(preset: str, seeds: list[int], out_dir: Path) -> list[dict]:
    """Draw the two panels from whatever runs exist; returns the aggregated curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    rows = []
    for ax, (panel, entries) in zip(axes, FIG2.items()):
        for label, variant, stages in entries:
            curves = [c for s in seeds if (c := read_curve(preset, variant, s, stages)) is not None]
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
    fig.suptitle(f"Fig. 2 ({preset} preset): mean and standard error over seeds {seeds}")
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


def export_results(preset: str, variants: list[str], seeds: list[int], dest: Path) -> list[Path]:
    """Copy what is worth keeping in the repository to ``dest``: per stage progress.csv and config.json,
    each run's final policy (weights and normaliser, no optimiser state: loads with `load_policy`), the
    evaluations, Table 1, Fig. 2 and the first episode video of each run."""
    import shutil

    from control.agents.train import load_checkpoint
    from pipelines.rl import VARIANTS, stage_dir

    root = artifacts_dir(preset)
    written = []

    def put(src: Path, rel: str) -> None:
        if src.exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest / rel)
            written.append(dest / rel)

    for v in variants:
        for s in seeds:
            run = f"rl/{v}/seed{s}"
            stages = VARIANTS[v][1]
            for stage in stages:
                d = stage_dir(preset, v, s, stage.name)
                put(d / "progress.csv", f"{run}/{stage.name}/progress.csv")
                put(d / "config.json", f"{run}/{stage.name}/config.json")
            last = stage_dir(preset, v, s, stages[-1].name) / "checkpoint.pt"
            if last.exists():
                ck = load_checkpoint(last)
                ck["agent"] = {k: val for k, val in ck["agent"].items() if not k.endswith("_opt")}
                ck.pop("rng", None), ck.pop("agent_rng", None), ck.pop("torch_rng", None)
                (dest / run).mkdir(parents=True, exist_ok=True)
                save_torch(dest / run / "policy.pt", ck)
                written.append(dest / run / "policy.pt")
            ev = root / "eval" / v / f"seed{s}"
            put(ev / "eval.json", f"eval/{v}/seed{s}/eval.json")
            if s == seeds[0]:  # one video per variant
                put(ev / "episode000_real.gif", f"eval/{v}/seed{s}/episode000_real.gif")
    for name in ("table1.md", "table1.json", "fig2.png", "fig2_curves.csv"):
        put(root / "paper" / name, name)
    return written


def run(preset: str, variants: list[str], seeds: list[int], train: bool = True, evaluate: bool = True,
        eval_args: list[str] | None = None) -> int:
    from pipelines import eval_real_detector, rl

    unknown = [v for v in variants if v not in rl.VARIANTS]
    if unknown:
        print(f"error: unknown variant(s) {unknown}; choose from {sorted(rl.VARIANTS)}", file=sys.stderr)
        return 2
    if train:
        for v in variants:
            for s in seeds:
                print(f"\n##### rl: {v}, seed {s} ({preset})")
                rc = rl.main(["--preset", preset, "--variant", v, "--seed", str(s)])
                if rc:
                    return rc
    out = artifacts_dir(preset) / "paper"
    out.mkdir(parents=True, exist_ok=True)
    if evaluate:
        in_table = [v for v in variants if v in TABLE1 or v in ("cam-active-abstr-scratch", "cam-active-abstr-randpre")]
        print(f"\n##### eval-real-detector: {in_table}, seeds {seeds}")
        rc = eval_real_detector.main(["--preset", preset, "--variants", *in_table, "--seeds", *map(str, seeds),
                                      *(eval_args or [])])
        if rc:
            return rc
        ev = artifacts_dir(preset) / "eval"
        for name in ("table1.md", "table1.json"):
            write_bytes(out / name, (ev / name).read_bytes())
    figure2(preset, seeds, out)
    print(f"\nTable 1: {out / 'table1.md'}\nFig. 2: {out / 'fig2.png'} (curves: {out / 'fig2_curves.csv'})\n"
          f"videos: {artifacts_dir(preset) / 'eval'}/<variant>/seed<k>/episode000_real.gif")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--variants", nargs="+", default=list(GRID))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--no-train", action="store_true", help="only evaluate and aggregate the runs that exist")
    p.add_argument("--no-eval", action="store_true", help="skip the real-detector evaluation")
    p.add_argument("--export", type=Path, default=None,
                   help="then copy the small results (curves, configs, final policies, evaluations, table, figure, "
                        "videos) to this folder, e.g. results/cpu")
    args = p.parse_args(argv)
    rc = run(args.preset, args.variants, args.seeds, train=not args.no_train, evaluate=not args.no_eval)
    if rc == 0 and args.export:
        written = export_results(args.preset, args.variants, args.seeds, args.export)
        print(f"exported {len(written)} files to {args.export}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
