"""cam-active-abstr trained with the occlusion-calibrated simulated detector against the grid's runs trained with the
paper's p(v), both evaluated with the same real detector on the same 100 distractor scenes.

    python results/cpu/grid/calibrated/compare.py PAPER_EVAL_ROOT CALIBRATED_EVAL_ROOT > results/cpu/grid/calibrated/compare.txt

PAPER_EVAL_ROOT holds cam-active-abstr/seed<k>/eval.json, CALIBRATED_EVAL_ROOT cam-active-abstr+calib/seed<k>/eval.json.
Per seed: success with the real detector, the paper's simulated one and the calibrated simulated one, the real
detector's detection rate and estimate error, the camera's displacement; then the seeds' means with the Welch
interval of `control.claims.welch` (over seeds, each seed one policy), and for the seeds both have, the episode-paired
difference with a 95 % bootstrap interval over the scenes.
"""
import json
import sys
from pathlib import Path

import numpy as np

from control.claims import welch

paper_root, calib_root = Path(sys.argv[1]), Path(sys.argv[2])
runs = {"paper p(v)": paper_root / "cam-active-abstr", "calibrated": calib_root / "cam-active-abstr+calib"}


def load(run: Path) -> dict[int, dict]:
    return {int(p.parent.name[4:]): json.loads(p.read_text()) for p in sorted(run.glob("seed*/eval.json"))}


evals = {name: load(run) for name, run in runs.items()}
print("| trained with | seed | real detector | simulated p(v) | calibrated simulated | detection rate | estimate error (cm) | camera displacement (cm) | env steps, last stage |")
print("|---|---|---|---|---|---|---|---|---|")
for name, by_seed in evals.items():
    for seed, r in by_seed.items():
        s = {k: v["summary"] for k, v in r["results"].items()}
        disp = np.mean([e["camera_displacement_m"] for e in r["results"]["real"]["episodes"]])
        print(f"| {name} ({r['policy'].get('trained_with_sim_detector', {'choice': 'paper'})['choice']}) | {seed} | "
              f"{s['real']['success_rate']:.2f} | {s['simulated']['success_rate']:.2f} | {s['calibrated']['success_rate']:.2f} | "
              f"{s['real']['detection_rate']:.3f} | {100 * s['real']['estimate_error_m']:.2f} | {100 * disp:.1f} | {r['policy']['env_steps']} |")
print()
rates = {name: np.array([r["results"]["real"]["summary"]["success_rate"] for r in by_seed.values()]) for name, by_seed in evals.items()}
n = {name: sum(r["results"]["real"]["summary"]["episodes"] for r in by_seed.values()) for name, by_seed in evals.items()}
(pa, a), (ca, c) = rates.items()
for name, x in rates.items():
    print(f"{name}: seeds {sorted(evals[name])}, real-detector success {100 * x.mean():.1f} ± {100 * x.std(ddof=1) / np.sqrt(len(x)):.1f} (mean ± s.e. over seeds)")
w = welch(c, a, n[ca], n[pa])
print(f"calibrated - paper p(v), over seeds: {100 * w['diff']:+.1f} points, 95 % Welch interval "
      f"[{100 * w['ci'][0]:+.1f}, {100 * w['ci'][1]:+.1f}], one-sided p (calibrated better) {w['p_greater']:.3f}")
same = sorted(set(evals[pa]) & set(evals[ca]))
if same:
    diffs = []
    for seed in same:
        ep = {name: evals[name][seed]["results"]["real"]["episodes"] for name in (pa, ca)}
        assert [e["seed"] for e in ep[pa]] == [e["seed"] for e in ep[ca]], "not the same scenes"
        diffs.append(np.array([e["success"] for e in ep[ca]], float) - np.array([e["success"] for e in ep[pa]], float))
    d = np.concatenate(diffs)
    rng = np.random.default_rng(0)
    boot = [d[rng.integers(0, len(d), len(d))].mean() for _ in range(10000)]
    print(f"seeds {same}, episode by episode on the same scenes ({len(d)} pairs): {100 * d.mean():+.1f} points "
          f"[{100 * np.percentile(boot, 2.5):+.1f}, {100 * np.percentile(boot, 97.5):+.1f}] (95 % bootstrap over scenes; "
          f"seed-to-seed spread not in it); won / lost {int((d > 0).sum())} / {int((d < 0).sum())}")
