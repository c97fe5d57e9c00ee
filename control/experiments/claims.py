"""The paper's claims, each judged from our runs with a test that counts seeds (each seed one policy) and, where
every policy played the same scenes, scenes paired across the two runs.

A claim compares two runs on one measure: the real-detector success in distractor scenes (Table 1,
`control.experiments.evaluation`'s eval.json per policy); the success at the end of the first, no-distractor stage
(Fig. 2a, the last row of that stage's progress.csv); or how fast that stage learns, the mean of its
per-epoch evaluations (the area under Fig. 2a's curve: the paper's "object-centric ... leads to faster
learning", Sec. 3, which the end of the stage, where both runs have learned, does not see). A first stage
that has not run all its epochs is left out. The difference of the two means gets a 95 % interval: for the
real-detector success the two-level test of `control.experiments.stats` (seeds, and scenes paired by scene
seed; its standard error is never below what the episodes' noise alone gives), for the first-stage measures,
which have no scenes to pair, Welch's interval over seeds (its standard error never below the binomial one of
the pooled episodes). Beside each verdict: how many seeds per run would decide the claim if the observed
difference held (`control.experiments.stats.seeds_needed`). With ``margin`` the smallest difference that counts
(default 5 points):

- "A beats B" (``kind='greater'``): supported when the interval lies above 0, not supported when it lies
  below +margin (B is as good or better), inconclusive otherwise (too few seeds or episodes to tell);
- "A does not help over B" (``kind='no-gain'``): supported when the interval lies below +margin, not supported
  when it lies above 0, inconclusive otherwise.

`judge_claims` reads a preset's artifacts folder (its runs under rl/, their real-detector evaluations under eval/
or, with ``eval_root``, those of another detector elsewhere); `claims_markdown` is the claims table (claims.md, README).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from control.experiments.evaluation import tabled_evaluations
from control.experiments.stats import MAX_SEEDS, satterthwaite, scene_matrix, seeds_needed, two_level_test
from control.experiments.runs import run_name, stage_dir
from control.experiments.variants import VARIANTS

MEASURES = {"real": "success with the real detector, distractor scenes (Table 1)",
            "first-stage": "success at the end of the no-distractor stage (Fig. 2a, simulated detector)",
            "first-stage-curve": "mean success over the no-distractor stage's per-epoch evaluations (the area "
                                 "under Fig. 2a's curve: learning speed; simulated detector)"}


@dataclass(frozen=True)
class Claim:
    text: str
    a: str
    """The run the claim favours (for 'no-gain': the one claimed not to be better)."""
    b: str
    measure: str = "real"
    kind: str = "greater"


CLAIMS = (
    Claim("an active camera beats a static one in distractor scenes", "cam-active-abstr", "cam-static"),
    Claim("abstraction helps the hand (active + abstr beats active full)", "cam-active-abstr", "cam-active-full"),
    Claim("a learned camera beats a random one", "cam-active-abstr", "cam-random"),
    Claim("the visibility reward does not help", "cam-active-abstr-vis", "cam-active-abstr", kind="no-gain"),
    Claim("the curriculum is needed (curriculum beats training in distractor scenes from scratch)",
          "cam-active-abstr", "cam-active-abstr-scratch"),
    Claim("object-centric hand input learns faster than absolute", "cam-static", "cam-static-absolute",
          measure="first-stage-curve"),
    Claim("the frame alone (no detector estimate) fails", "cam-static", "cam-static-image", measure="first-stage"),
)


def welch(a: np.ndarray, b: np.ndarray, n_a: int, n_b: int, level: float = 0.95) -> dict:
    """Difference of means of per-seed rates a - b, its Welch interval at ``level`` and the one-sided p of
    a > b; the standard error is at least the binomial one of ``n_a`` and ``n_b`` pooled episodes."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"a two-sample test needs >= 2 seeds per run, got {len(a)} and {len(b)}")
    diff = float(a.mean() - b.mean())
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    pa, pb = a.mean(), b.mean()
    binom = (pa * (1 - pa) / n_a + pb * (1 - pb) / n_b)
    if va + vb >= binom and va + vb > 0:
        se = math.sqrt(va + vb)
        df = satterthwaite([(va, len(a) - 1), (vb, len(b) - 1)])
    else:  # seeds agree more than their episodes allow: the episodes' sampling error, normal approximation
        se, df = math.sqrt(binom), math.inf
    if se == 0:  # every episode of both runs the same outcome
        return {"diff": diff, "ci": [diff, diff], "p_greater": 0.0 if diff > 0 else 1.0, "se": 0.0, "df": None}
    q = float(stats.t.ppf(0.5 + level / 2, df)) if math.isfinite(df) else float(stats.norm.ppf(0.5 + level / 2))
    p = float(stats.t.sf(diff / se, df)) if math.isfinite(df) else float(stats.norm.sf(diff / se))
    return {"diff": diff, "ci": [diff - q * se, diff + q * se], "p_greater": p, "se": se,
            "df": df if math.isfinite(df) else None}


def verdict(kind: str, ci: list[float], margin: float) -> str:
    lo, hi = ci
    if kind == "greater":
        return "supported" if lo > 0 else "not supported" if hi < margin else "inconclusive"
    if kind == "no-gain":
        return "supported" if hi < margin else "not supported" if lo > 0 else "inconclusive"
    raise ValueError(f"kind must be 'greater' or 'no-gain', got {kind!r}")


def real_detector_matrix(root: Path, run: str, eval_root: Path | None = None) -> np.ndarray:
    """``run``'s real-detector successes as a (seeds, scenes) matrix, columns ordered by scene seed
    (`control.experiments.stats.scene_matrix`), from the evaluations its Table 1 counts."""
    records = [r for p, r in tabled_evaluations(Path(root) / "eval" if eval_root is None else Path(eval_root)).items()
               if p.parent.parent.name == run]
    return scene_matrix(records, "real")[0] if records else np.zeros((0, 0))


def real_detector_rates(root: Path, run: str, eval_root: Path | None = None) -> tuple[np.ndarray, int]:
    """Per-seed real-detector success of ``run`` (<eval_root>/<run>/seed*/eval.json, ``eval_root`` by default
    <root>/eval; those its Table 1 counts: `tabled_evaluations`) and the episodes in all."""
    rates, episodes = [], 0
    for path, record in tabled_evaluations(Path(root) / "eval" if eval_root is None else Path(eval_root)).items():
        if path.parent.parent.name != run:
            continue
        s = record["results"]["real"]["summary"]
        rates.append(s["success_rate"])
        episodes += s["episodes"]
    return np.array(rates, float), episodes


def first_stage_rates(root: Path, variant: str, seeds: list[int], tag: str = "",
                      curve: bool = False) -> tuple[np.ndarray, int]:
    """Per-seed success of ``variant``'s first stage and the episodes behind it: at its end (the last
    progress.csv row) or, with ``curve``, the mean over all its epochs' evaluations. Seeds whose stage has not
    run the epochs its config asks for are left out."""
    first = VARIANTS[variant][1][0].name
    rates, episodes = [], 0
    for seed in seeds:
        run = stage_dir(root, variant, seed, first, tag)
        if not (run / "progress.csv").exists():
            continue
        with (run / "progress.csv").open() as f:
            rows = list(csv.DictReader(f))
        loop = json.loads((run / "config.json").read_text())["loop"]
        if not rows or len(rows) < int(loop.get("epochs", len(rows))):
            continue
        per_epoch = [float(r["eval_success_rate"]) for r in rows]
        rates.append(float(np.mean(per_epoch)) if curve else per_epoch[-1])
        episodes += int(loop["eval_episodes"]) * (len(rows) if curve else 1)
    return np.array(rates, float), episodes


#: The smallest difference of success rates that counts (`verdict`): a 'beats' claim whose interval lies below it is
#: not supported.
CLAIM_MARGIN = 0.05


def judge_claims(root: Path, seeds: list[int], tag: str = "", margin: float = CLAIM_MARGIN,
                 claims: tuple[Claim, ...] = CLAIMS, eval_root: Path | None = None) -> list[dict]:
    """Every claim with our two runs' per-seed rates, the test and the verdict; a claim whose runs have fewer
    than 2 seeds each is 'not measured' (and says which runs to train). The real-detector measure reads the
    evaluations under ``eval_root`` (default <root>/eval): another detector's evaluations of the same policies
    judge the claims with that detector, the first-stage measures still read <root>/rl."""
    rows = []
    for c in claims:
        if c.measure not in MEASURES:
            raise ValueError(f"measure must be one of {sorted(MEASURES)}, got {c.measure!r}")
        rates = {}
        for v in (c.a, c.b):
            rates[v] = (real_detector_rates(root, run_name(v, tag), eval_root) if c.measure == "real"
                        else first_stage_rates(root, v, seeds, tag, curve=c.measure == "first-stage-curve"))
        row = {**asdict(c), "measure_text": MEASURES[c.measure],
               "per_seed": {v: r.tolist() for v, (r, _) in rates.items()}}
        (ra, na), (rb, nb) = rates[c.a], rates[c.b]
        if len(ra) < 2 or len(rb) < 2:
            rows.append({**row, "verdict": "not measured",
                         "missing": [v for v, (r, _) in rates.items() if len(r) < 2]})
            continue
        if c.measure == "real":  # the same scenes for every policy: the two-level test, paired by scene
            ma, mb = (real_detector_matrix(root, run_name(v, tag), eval_root) for v in (c.a, c.b))
            if ma.shape[1] != mb.shape[1]:
                raise ValueError(f"{c.a} and {c.b} were evaluated on different scenes ({ma.shape[1]} and "
                                 f"{mb.shape[1]}); evaluate both with the same --episodes")
            test = {"test": "two-level", **two_level_test(ma, mb)}
        else:  # a curve's rates per seed, no scenes to pair: Welch over seeds
            test = {"test": "welch", **welch(ra, rb, na, nb), "var_seed_a": float(ra.var(ddof=1)),
                    "var_seed_b": float(rb.var(ddof=1)), "se_scenes": 0.0}
        rows.append({**row, **test, "mean_a": float(ra.mean()), "mean_b": float(rb.mean()), "margin": margin,
                     "verdict": verdict(c.kind, test["ci"], margin),
                     "seeds_needed": seeds_needed(test, _deciding_threshold(c.kind, test["diff"], margin))})
    return rows


def _deciding_threshold(kind: str, diff: float, margin: float) -> float:
    """The bound the interval must clear for a verdict on the side the observed difference lies: 'A beats B' is
    supported above 0 and not supported below +margin; 'does not help' the other way round."""
    if kind == "greater":
        return 0.0 if diff > margin / 2 else margin
    return margin if diff < margin / 2 else 0.0


def _seeds_cell(r: dict) -> str:
    if "seeds_needed" not in r:
        return "-"
    return f"{r['seeds_needed']}" if r["seeds_needed"] is not None else f"> {MAX_SEEDS}"


def claims_markdown(rows: list[dict]) -> str:
    lines = ["| claim of the paper | measure | ours: A / B (seeds) | A - B [95 % CI] | p (A > B) | verdict | "
             "seeds per run to decide |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        ab = f"`{r['a']}` / `{r['b']}`"
        if r["verdict"] == "not measured":
            short = ", ".join(f"{v}: {len(r['per_seed'][v])}" for v in r["missing"])
            lines.append(f"| {r['text']} | {r['measure']} | {ab}: fewer than 2 seeds ({short}) | - | - | not measured | - |")
            continue
        n = f"{len(r['per_seed'][r['a']])} / {len(r['per_seed'][r['b']])}"
        lines.append(f"| {r['text']} | {r['measure']} | {ab}: {100 * r['mean_a']:.1f} / {100 * r['mean_b']:.1f} ({n}) | "
                     f"{100 * r['diff']:+.1f} [{100 * r['ci'][0]:+.1f}, {100 * r['ci'][1]:+.1f}] | "
                     f"{r['p_greater']:.3f} | **{r['verdict']}** | {_seeds_cell(r)} |")
    return "\n".join(lines) + "\n"
