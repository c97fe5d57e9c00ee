"""Two sets of real-detector evaluations of the same policies side by side.

An evaluation folder holds ``<run>/seed<k>/eval.json`` (`control.experiments.evaluation.evaluate_runs`), each
with one record per episode, episode i on scene seed eval_seed + i. Two evaluations of one policy (another
detector in the loop, another schedule of it) on the same scenes pair up episode by episode: the scene is the
same, so the difference of the two outcomes is the detectors' alone and its mean has a much tighter interval than
two independent success rates would. `paired_bootstrap` is that interval: the mean difference resampled over
the pairs, with replacement (the seed-to-seed spread of the policies is not in it). Episodes pair by their scene
seed; two evaluations that do not hold the same scenes are refused (`PairingError`), not matched by position.

- `compare_eval_roots` / `paired_report`: every policy (run, seed) that the other folder evaluated and the base
  folder did too, per policy, per run and over all (and over Table 1's variants where there are others).
- On the hidden-start scenes (`control.experiments.eye.HIDDEN_START_VISIBLE`) `paired_report` also says which of
  the two finds the cube first, scene by scene (`first_detections`): the share of those scenes where the base's
  first detection comes at an earlier step than the other's, and where it comes later. A median step of the
  first detection moves in whole steps and ties easily; the paired share does not.
- `compare_runs` / `runs_report`: two runs (e.g. one variant trained with two simulated detectors) with the same
  detector: per seed, the Welch interval over seeds (`control.experiments.claims.welch`) and, for the seeds both
  have, the episode-paired difference.

The claims with another detector's evaluations are `control.experiments.claims.judge_claims` with ``eval_root``.
``pipelines/compare_evals.py`` wires these to the command line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from control.experiments.claims import CLAIM_MARGIN, verdict, welch
from control.experiments.evaluation import PAPER_TABLE1
from control.experiments.eye import HIDDEN_START_VISIBLE, has_eye_record
from control.experiments.stats import PairingError, episodes_by_scene, same_policies_test


def paired_bootstrap(diffs, resamples: int = 10_000, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """The percentile interval at ``level`` of the mean of paired differences ``diffs`` (one per pair): the mean
    of ``len(diffs)`` pairs drawn with replacement, ``resamples`` times, from ``np.random.default_rng(seed)``."""
    d = np.asarray(diffs, float)
    if d.ndim != 1 or len(d) == 0:
        raise ValueError(f"paired_bootstrap needs a 1-d array of at least one difference, got shape {d.shape}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    for start in range(0, resamples, 1000):  # resample i is the i-th draw of len(d) indices, in blocks of rows
        rows = min(1000, resamples - start)
        means[start:start + rows] = d[rng.integers(0, len(d), (rows, len(d)))].mean(axis=1)
    tail = (100 - 100 * level) / 2
    return float(np.percentile(means, tail)), float(np.percentile(means, 100 - tail))


def paired_outcomes(base: list[dict], other: list[dict], what: str = "the two evaluations") -> tuple[np.ndarray, np.ndarray]:
    """The success (0 / 1) of each scene in ``base`` and in ``other`` (episode records), paired by scene seed,
    in scene order. Raises PairingError where the two do not hold the same scenes."""
    a, b, scenes = _paired_scenes(base, other, what)
    return (np.array([a[s]["success"] for s in scenes], float), np.array([b[s]["success"] for s in scenes], float))


def _paired_scenes(base: list[dict], other: list[dict], what: str) -> tuple[dict, dict, list[int]]:
    """Scene seed -> episode of ``base`` and of ``other``, and their scenes in order; PairingError where the two
    do not hold the same scenes."""
    a, b = episodes_by_scene(base, what), episodes_by_scene(other, what)
    if set(a) != set(b):
        only_a, only_b = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        raise PairingError(
            f"{what} are not of the same scenes ({len(a)} and {len(b)} episodes; scenes only in the first: "
            f"{_some(only_a)}, only in the second: {_some(only_b)}): compare evaluations made with the same "
            f"episodes and eval_seed")
    return a, b, sorted(a)


def first_detections(base: list[dict], other: list[dict],
                     what: str = "the two evaluations") -> tuple[np.ndarray, np.ndarray] | None:
    """The step of the first detection (inf: never detected) in ``base`` and in ``other`` (episode records) of
    each scene whose cube starts hidden in ``base`` (visible fraction below HIDDEN_START_VISIBLE), paired by
    scene seed, in scene order; None where the records carry no eye record (evaluations before it was kept).
    Raises PairingError where the two do not hold the same scenes."""
    a, b, scenes = _paired_scenes(base, other, what)
    if not all(has_eye_record(e) for e in base + other):
        return None
    scenes = [s for s in scenes if a[s]["start_visible_fraction"] < HIDDEN_START_VISIBLE]

    def step(e: dict) -> float:
        return np.inf if e["first_detection_step"] is None else float(e["first_detection_step"])
    return np.array([step(a[s]) for s in scenes]), np.array([step(b[s]) for s in scenes])


def _median_step(first: np.ndarray) -> str:
    m = float(np.median(first)) if len(first) else np.inf
    return f"{m:g}" if np.isfinite(m) else "never"


def _some(scenes: list[int], n: int = 5) -> str:
    if not scenes:
        return "none"
    return ", ".join(map(str, scenes[:n])) + (f" and {len(scenes) - n} more" if len(scenes) > n else "")


def load_run(run_dir: Path) -> dict[int, dict]:
    """Seed -> eval.json record of one run's folder (<eval_root>/<run>/seed<k>/eval.json), by seed."""
    run_dir = Path(run_dir)
    found = {int(p.parent.name[4:]): json.loads(p.read_text()) for p in run_dir.glob("seed*/eval.json")
             if p.parent.name[4:].isdigit()}
    return dict(sorted(found.items()))


# ------------------------------------------------------------------------------------ two evaluation folders
class PolicyPair(NamedTuple):
    """One policy evaluated in both folders, its real-detector results paired by scene."""
    run: str
    seed: int
    base: np.ndarray
    """Success per scene, base folder."""
    other: np.ndarray
    """Success per scene, other folder (the same scenes, the same order)."""
    base_summary: dict
    other_summary: dict
    first: tuple[np.ndarray, np.ndarray] | None = None
    """`first_detections` of the pair: base's and other's first-detection step on the hidden-start scenes."""


class PairedStudy(NamedTuple):
    base_root: Path
    other_root: Path
    pairs: list[PolicyPair]
    unpaired: list[tuple[str, int]]
    """(run, seed) of the other folder that the base folder has not evaluated."""


def compare_eval_roots(base_root: Path, other_root: Path) -> PairedStudy:
    """Every (run, seed) that ``other_root`` evaluated (runs by name, seeds in order) paired with the same policy's
    evaluation in ``base_root``, real detector, scene by scene; those ``base_root`` lacks are named in
    ``unpaired``. Raises PairingError where a pair is not of the same scenes, or where no policy is in both."""
    base_root, other_root = Path(base_root), Path(other_root)
    if not other_root.is_dir():
        raise FileNotFoundError(f"no evaluation folder {other_root}")
    runs = sorted(d.name for d in other_root.iterdir() if d.is_dir() and any(d.glob("seed*/eval.json")))
    pairs, unpaired = [], []
    for run in runs:
        for seed, record in load_run(other_root / run).items():
            base_file = base_root / run / f"seed{seed}" / "eval.json"
            if not base_file.exists():
                unpaired.append((run, seed))
                continue
            b, s = json.loads(base_file.read_text())["results"]["real"], record["results"]["real"]
            bs, ss = paired_outcomes(b["episodes"], s["episodes"], f"{run} seed {seed} of {base_root} and {other_root}")
            what = f"{run} seed {seed} of {base_root} and {other_root}"
            pairs.append(PolicyPair(run, seed, bs, ss, b["summary"], s["summary"],
                                    first_detections(b["episodes"], s["episodes"], what)))
    if not pairs:
        raise PairingError(f"no policy is evaluated in both {base_root} and {other_root} (runs of the second: {runs})")
    return PairedStudy(base_root, other_root, pairs, unpaired)


def _paired_line(what: str, base: np.ndarray, other: np.ndarray, base_label: str, other_label: str) -> str:
    d = other - base
    lo, hi = paired_bootstrap(d)
    return (f"{what} {len(d)} episodes: {base_label} {base.mean():.3f} {other_label} {other.mean():.3f}; paired "
            f"difference {d.mean():+.3f} [{lo:+.3f}, {hi:+.3f}] (95 % paired bootstrap over episodes); "
            f"won/lost {int((d > 0).sum())}/{int((d < 0).sum())}")


def _policies_line(run: str, pairs: list[PolicyPair], base_label: str, other_label: str) -> str:
    """The difference over the policies (seeds) of ``run``, each paired with itself: `same_policies_test`."""
    t = same_policies_test(np.stack([p.other for p in pairs]), np.stack([p.base for p in pairs]))
    lo, hi = t["ci"]
    return (f"{run}, over its {len(pairs)} policies (seeds): {other_label} - {base_label} {t['diff']:+.3f} "
            f"[{lo:+.3f}, {hi:+.3f}] (95 % paired t over the policies, {t['df']} df, floored at the episodes' noise); "
            f"per policy {' '.join(f'{d:+.2f}' for d in t['per_policy'])}; '{base_label} beats {other_label}': "
            f"{verdict('greater', [-hi, -lo], CLAIM_MARGIN)} (the claims' rule, margin {CLAIM_MARGIN:.2f})")


def _first_line(p: PolicyPair, base_label: str, other_label: str) -> str:
    fb, fo = p.first
    return (f"; hidden starts ({len(fb)}): median step of first detection {_median_step(fb)} vs {_median_step(fo)}, "
            f"found first by the {base_label} on {(fb < fo).mean():.2f} of them, by the {other_label} on "
            f"{(fo < fb).mean():.2f}" if len(fb) else "")


def pooled_first_detections(pairs: list[PolicyPair]) -> tuple[np.ndarray, np.ndarray]:
    """The ``first`` steps (base, other) of ``pairs``, each policy's hidden-start scenes one after another."""
    return tuple(np.concatenate([p.first[k] for p in pairs]) for k in (0, 1))


def _sooner_line(run: str, pairs: list[PolicyPair], base_label: str, other_label: str) -> str:
    """Over the policies of ``run``, on the hidden-start scenes: the share of scenes the base finds the cube on
    first minus the share the other does (`same_policies_test` of the two indicators, each policy paired with
    itself), with the claims' verdict on the base finding it sooner, and the pooled median steps."""
    base_first = np.stack([(p.first[0] < p.first[1]).astype(float) for p in pairs])
    other_first = np.stack([(p.first[1] < p.first[0]).astype(float) for p in pairs])
    t = same_policies_test(base_first, other_first)
    lo, hi = t["ci"]
    fb, fo = pooled_first_detections(pairs)
    return (f"{run}, hidden starts over its {len(pairs)} policies ({base_first.shape[1]} scenes each): median step "
            f"of first detection {_median_step(fb)} vs {_median_step(fo)} pooled; scenes found first by the "
            f"{base_label} {base_first.mean():.3f}, by the {other_label} {other_first.mean():.3f}, difference "
            f"{t['diff']:+.3f} [{lo:+.3f}, {hi:+.3f}] (95 % paired t over the policies, {t['df']} df, floored at the "
            f"episodes' noise); per policy {' '.join(f'{d:+.2f}' for d in t['per_policy'])}; '{base_label} finds "
            f"the cube sooner than {other_label}': {verdict('greater', [lo, hi], CLAIM_MARGIN)} (the claims' rule, "
            f"margin {CLAIM_MARGIN:.2f})")


def paired_report(study: PairedStudy, base_label: str = "final", other_label: str = "snapshot") -> str:
    """The study as text: a line per policy (success, detection rate, estimate error, episodes won and lost by
    the other), a paired line per run where the other folder has more runs than cam-active-abstr alone, a line
    per run of two or more policies that generalises over them (`same_policies_test`: the seed-to-seed spread of
    the effect is in its interval, which the episodes' bootstrap leaves out), one
    over Table 1's variants where there are others too, and one over all episodes; the differences are other
    minus base."""
    runs = sorted({p.run for p in study.pairs} | {r for r, _ in study.unpaired})
    named = runs != ["cam-active-abstr"]
    lines, table1 = [], []
    for run in runs:
        mine = []
        policies = sorted([(p.seed, p) for p in study.pairs if p.run == run]
                          + [(s, None) for r, s in study.unpaired if r == run], key=lambda x: x[0])
        for seed, p in policies:
            if p is None:
                lines.append(f"{run} seed {seed}: not in {study.base_root}, left out of the pairs")
                continue
            b, s = p.base_summary, p.other_summary
            lines.append(
                f"{run + ' ' if named else ''}seed {seed}: success {base_label} {p.base.mean():.2f} {other_label} "
                f"{p.other.mean():.2f}; detection rate {b['detection_rate']:.3f} vs {s['detection_rate']:.3f}; "
                f"estimate error {100 * b['estimate_error_m']:.2f} vs {100 * s['estimate_error_m']:.2f} cm; "
                f"episodes won/lost by the {other_label} {int(((p.other == 1) & (p.base == 0)).sum())}/"
                f"{int(((p.other == 0) & (p.base == 1)).sum())}" + (_first_line(p, base_label, other_label)
                                                                   if p.first is not None else ""))
            mine.append(p)
        if named and mine:
            lines.append(_paired_line(f"{run}, all", *_joined(mine), base_label, other_label))
        if len(mine) >= 2 and len({len(p.base) for p in mine}) == 1:
            lines.append(_policies_line(run, mine, base_label, other_label))
            if all(p.first is not None for p in mine) and len({len(p.first[0]) for p in mine}) == 1 \
                    and len(mine[0].first[0]) >= 2:
                lines.append(_sooner_line(run, mine, base_label, other_label))
        table1 += mine if run in PAPER_TABLE1 else []
    if named and 0 < len(table1) < len(study.pairs):  # the Table-1 variants alone (not the extra runs such as from-scratch)
        lines.append(_paired_line("Table-1 variants, all", *_joined(table1), base_label, other_label))
    lines.append(_paired_line("all", *_joined(study.pairs), base_label, other_label))
    return "\n".join(lines) + "\n"


def _joined(pairs: list[PolicyPair]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([p.base for p in pairs]), np.concatenate([p.other for p in pairs])


# ------------------------------------------------------------------------------------ two runs
class RunsComparison(NamedTuple):
    runs: dict[str, dict[int, dict]]
    """Label -> seed -> eval.json record, in the order given."""
    welch: dict | None
    """`welch` of the second run's per-seed real-detector success against the first's (None: fewer than 2 seeds)."""
    paired_seeds: list[int]
    diffs: np.ndarray
    """Second minus first, episode by episode on the same scenes, over the seeds both have."""


def compare_runs(runs: dict[str, Path]) -> RunsComparison:
    """Two runs' evaluations (label -> a run's folder, <eval_root>/<run>, each seed<k>/eval.json), the second against
    the first: the Welch interval over seeds and the episode-paired differences for the seeds both have. Raises
    ValueError unless there are exactly two runs, FileNotFoundError for a run without evaluations, PairingError
    where a seed's two evaluations are not of the same scenes."""
    if len(runs) != 2:
        raise ValueError(f"compare two runs, got {len(runs)}: {list(runs)}")
    evals = {}
    for label, run_dir in runs.items():
        evals[label] = load_run(run_dir)
        if not evals[label]:
            raise FileNotFoundError(f"{label}: no seed*/eval.json in {run_dir}")
    (first, a), (second, b) = evals.items()
    rates = {k: np.array([r["results"]["real"]["summary"]["success_rate"] for r in v.values()]) for k, v in evals.items()}
    episodes = {k: sum(r["results"]["real"]["summary"]["episodes"] for r in v.values()) for k, v in evals.items()}
    test = (welch(rates[second], rates[first], episodes[second], episodes[first])
            if len(rates[first]) >= 2 and len(rates[second]) >= 2 else None)
    same = sorted(set(a) & set(b))
    diffs = []
    for seed in same:
        fa, fb = paired_outcomes(a[seed]["results"]["real"]["episodes"], b[seed]["results"]["real"]["episodes"],
                                 f"seed {seed} of {first} and {second}")
        diffs.append(fb - fa)
    return RunsComparison(evals, test, same, np.concatenate(diffs) if diffs else np.zeros(0))


def runs_report(cmp: RunsComparison) -> str:
    """The comparison as text: a markdown table of every seed of both runs (success with the real, the paper's
    simulated and the calibrated simulated detector, the real one's detection rate and estimate error, the
    camera's displacement, the last stage's env steps), then each run's mean over seeds, the Welch interval over
    seeds and the episode-paired difference with its bootstrap interval over scenes."""
    def rate(summaries: dict, mode: str) -> str:
        return f"{summaries[mode]['success_rate']:.2f}" if mode in summaries else "-"

    lines = ["| trained with | seed | real detector | simulated p(v) | calibrated simulated | detection rate | "
             "estimate error (cm) | camera displacement (cm) | env steps, last stage |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, by_seed in cmp.runs.items():
        for seed, r in by_seed.items():
            s = {k: v["summary"] for k, v in r["results"].items()}
            disp = np.mean([e["camera_displacement_m"] for e in r["results"]["real"]["episodes"]])
            trained = r["policy"].get("trained_with_sim_detector", {"choice": "paper"})["choice"]
            lines.append(f"| {label} ({trained}) | {seed} | {rate(s, 'real')} | {rate(s, 'simulated')} | "
                         f"{rate(s, 'calibrated')} | {s['real']['detection_rate']:.3f} | "
                         f"{100 * s['real']['estimate_error_m']:.2f} | {100 * disp:.1f} | {r['policy']['env_steps']} |")
    lines.append("")
    for label, by_seed in cmp.runs.items():
        x = np.array([r["results"]["real"]["summary"]["success_rate"] for r in by_seed.values()])
        spread = f" ± {100 * x.std(ddof=1) / np.sqrt(len(x)):.1f}" if len(x) > 1 else ""
        lines.append(f"{label}: seeds {sorted(by_seed)}, real-detector success {100 * x.mean():.1f}{spread} "
                     f"(mean ± s.e. over seeds)")
    first, second = cmp.runs
    w = cmp.welch
    if w is None:
        lines.append(f"{second} - {first}, over seeds: not measured (a Welch interval needs >= 2 seeds per run)")
    else:
        lines.append(f"{second} - {first}, over seeds: {100 * w['diff']:+.1f} points, 95 % Welch interval "
                     f"[{100 * w['ci'][0]:+.1f}, {100 * w['ci'][1]:+.1f}], one-sided p ({second} better) "
                     f"{w['p_greater']:.3f}")
    if cmp.paired_seeds:
        d = cmp.diffs
        lo, hi = paired_bootstrap(d)
        lines.append(f"seeds {cmp.paired_seeds}, episode by episode on the same scenes ({len(d)} pairs): "
                     f"{100 * d.mean():+.1f} points [{100 * lo:+.1f}, {100 * hi:+.1f}] (95 % bootstrap over scenes; "
                     f"seed-to-seed spread not in it); won / lost {int((d > 0).sum())} / {int((d < 0).sum())}")
    return "\n".join(lines) + "\n"
