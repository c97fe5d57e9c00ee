"""A two-level test of "A beats B" that uses both levels of the design: policies (one per training seed) and
scenes (the same scenes for every policy, so paired across the two runs).

The data of one run are a matrix ``x[s, j]``: the outcome (success 0 / 1) of the policy of seed ``s`` on
scene ``j``. A run's estimate is the mean of the matrix; the difference of two runs' estimates varies with
(i) which policies the seeds happened to train, a part that shrinks only with more seeds, and (ii) which scenes
were drawn, a part that shrinks only with more scenes and cancels between two runs as far as they find the same
scenes hard. Welch's test on per-seed rates sees (i) but not (ii), an unpaired test on episodes sees (ii) without
its pairing, and neither says which of the two limits a claim.

`two_level_test` is the method-of-moments estimate of the crossed random-effects model
``x[s, j] = mu + u_s + v_j + w_j + e_sj`` of each run (seed effects u, scene effects v shared by both runs,
run-by-scene effects w, residual e):

    Var(diff) = Var(u_A) / n_A + Var(u_B) / n_B + Var(w_A - w_B) / J + residuals,

estimated as ``m_A / n_A + m_B / n_B + S / J``, where m is the variance of a run's per-seed mean outcomes (which
holds Var(u) and the residual's share), never taken below the residual's share nor, for 0 / 1 outcomes, below
the episodes' own binomial noise at each scene's pooled rate (two seeds that happen to agree do not make a
certain difference), and S is the variance over scenes of the paired per-scene differences
less the residual part that m already counts. The interval is the difference +- a t quantile times the standard
error, with the Satterthwaite degrees of freedom of the three parts (so two or three seeds get the wide quantile
they need). `seeds_needed` says how many seeds per run the observed difference would need for the interval to
exclude the threshold, at the same scenes: the seed part shrinks as 1 / n, the scene part does not.

`same_policies_test` is its counterpart for one run's policies under two conditions (each policy paired with itself,
e.g. its own camera and a random one): a paired t over the policies.

The verdict words and their rule are `control.experiments.claims.verdict`'s. The test holds its level on
synthetic data with no effect and finds a known effect as often as its power says
(tests/control/experiments/test_stats.py).
"""

from __future__ import annotations

import math

import numpy as np

#: The most seeds per run `seeds_needed` looks at.
MAX_SEEDS = 100


def _residual_var(x: np.ndarray) -> float:
    """The variance of the two-way residual x - seed mean - scene mean + grand mean (seed-by-scene effects and
    episode noise), with (n - 1)(J - 1) degrees of freedom."""
    n, J = x.shape
    r = x - x.mean(axis=1, keepdims=True) - x.mean(axis=0, keepdims=True) + x.mean()
    return float((r ** 2).sum() / ((n - 1) * max(J - 1, 1)))


def satterthwaite(parts: list[tuple[float, float]]) -> float:
    """Degrees of freedom of a sum of variance estimates (value, its degrees of freedom)."""
    total = sum(v for v, _ in parts)
    denom = sum(v ** 2 / d for v, d in parts if v > 0 and d > 0)
    return float(total ** 2 / denom) if denom > 0 else math.inf


def two_level_test(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> dict:
    """The difference of the mean outcomes of ``a`` and ``b`` (each (seeds, scenes), the same scenes in the same
    column order), its interval at ``level``, the one-sided p of a > b, the standard error and its parts.

    Returns diff, ci, p_greater, se, df, se_seeds (the part more seeds shrink), se_scenes (the part more scenes
    shrink) and var_seed_a, var_seed_b (the variance of one seed's mean outcome in each run, floored)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b must be (seeds, scenes) matrices over the same scenes, got {a.shape} and {b.shape}")
    (na, J), nb = a.shape, b.shape[0]
    if na < 2 or nb < 2:
        raise ValueError(f"a two-level test needs >= 2 seeds per run, got {na} and {nb}")
    if J < 2:
        raise ValueError(f"a two-level test needs >= 2 scenes, got {J}")
    diff = float(a.mean() - b.mean())
    ra, rb = _residual_var(a), _residual_var(b)
    # the floor of a seed's mean: its episodes' own noise, from each scene's rate pooled over both runs' seeds
    m = na + nb
    p = np.concatenate([a, b]).mean(axis=0)
    noise = float(np.mean(p * (1 - p)) * m / (m - 1)) if set(np.unique(np.concatenate([a, b]))) <= {0.0, 1.0} else 0.0
    va = max(float(a.mean(axis=1).var(ddof=1)), ra / J, noise / J)
    vb = max(float(b.mean(axis=1).var(ddof=1)), rb / J, noise / J)
    d = a.mean(axis=0) - b.mean(axis=0)
    scene = max(float(d.var(ddof=1)) - ra / na - rb / nb, 0.0) / J
    seeds_part = va / na + vb / nb
    se = math.sqrt(seeds_part + scene)
    df = satterthwaite([(va / na, na - 1), (vb / nb, nb - 1), (scene, J - 1)])
    parts = {"se_seeds": math.sqrt(seeds_part), "se_scenes": math.sqrt(scene), "var_seed_a": va, "var_seed_b": vb}
    return {**_t_interval(diff, se, df, level), "df": None if se == 0 or not math.isfinite(df) else df, **parts}


def _t_interval(diff: float, se: float, df: float, level: float) -> dict:
    """diff, its interval at ``level`` (diff +- a t quantile at ``df`` times ``se``; [diff, diff] where se is 0),
    the one-sided p of a difference above 0, and se."""
    from scipy import stats

    if se == 0:
        return {"diff": diff, "ci": [diff, diff], "p_greater": 0.0 if diff > 0 else 1.0, "se": 0.0}
    q = float(stats.t.ppf(0.5 + level / 2, df))
    return {"diff": diff, "ci": [diff - q * se, diff + q * se], "p_greater": float(stats.t.sf(diff / se, df)), "se": se}


def same_policies_test(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> dict:
    """The difference of ``a`` and ``b``, each (policies, scenes) over the same scenes, where row s of both is the
    *same* policy under two conditions (e.g. its own camera and a random one): the policies pair too, so their
    spread cancels from the difference, and what is left to generalise over is how much the effect varies from
    one policy to the next. A paired t over the policies' mean differences d_s (n - 1 degrees of freedom), its
    variance never below the episodes' own noise (the mean over policies of Var_j(d_sj) / J), so that policies that
    happen to agree do not make a certain difference. Returns diff, ci, p_greater, se, df and per_policy (the d_s).
    `two_level_test` is the test for two runs whose policies are different ones."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"a and b must be (policies, scenes) matrices of the same policies and scenes, got {a.shape} "
                         f"and {b.shape}")
    (n, J) = a.shape
    if n < 2 or J < 2:
        raise ValueError(f"a test over policies needs >= 2 policies and >= 2 scenes, got {n} and {J}")
    d = (a - b).mean(axis=1)
    var = max(float(d.var(ddof=1)), float(np.mean((a - b).var(axis=1, ddof=1))) / J)
    return {**_t_interval(float(d.mean()), math.sqrt(var / n), n - 1, level), "df": n - 1, "per_policy": d.tolist()}


def seeds_needed(test: dict, threshold: float = 0.0, level: float = 0.95) -> int | None:
    """The fewest seeds per run for which, at the observed difference, seed-level variance and scene-level error
    of ``test`` (`two_level_test`), the interval would leave ``threshold`` on the difference's side: the number
    of seeds that would decide the claim if the difference held. None: not within `MAX_SEEDS` (the scene-level
    error alone is too large, or the difference too close to the threshold)."""
    from scipy import stats

    gap = abs(test["diff"] - threshold)
    va, vb, scene = test["var_seed_a"], test["var_seed_b"], test["se_scenes"] ** 2
    for n in range(2, MAX_SEEDS + 1):
        se = math.sqrt((va + vb) / n + scene)
        df = satterthwaite([(va / n, n - 1), (vb / n, n - 1), (scene, math.inf)])
        q = stats.t.ppf(0.5 + level / 2, df) if math.isfinite(df) else stats.norm.ppf(0.5 + level / 2)
        if q * se < gap:
            return n
    return None


class PairingError(ValueError):
    """Evaluations that cannot be compared episode by episode: not the same scenes."""


def episodes_by_scene(episodes: list[dict], what: str = "an evaluation") -> dict[int, dict]:
    """Scene seed -> episode record; a scene evaluated twice is refused."""
    out: dict[int, dict] = {}
    for e in episodes:
        scene = int(e["seed"])
        if scene in out:
            raise PairingError(f"{what} holds scene {scene} twice")
        out[scene] = e
    return out


def scene_matrix(records: list[dict], mode: str = "real") -> tuple[np.ndarray, list[int]]:
    """The (seeds, scenes) success matrix of one run's evaluations (eval.json records, one per seed), columns
    ordered by scene seed; every seed must have played the same scenes (PairingError otherwise)."""
    by_seed = [episodes_by_scene(r["results"][mode]["episodes"]) for r in records]
    scenes = sorted(by_seed[0]) if by_seed else []
    for d in by_seed[1:]:
        if sorted(d) != scenes:
            raise PairingError("the run's seeds played different scenes; evaluate them on the same scenes "
                               "(the same --episodes and eval seed)")
    return np.array([[float(d[s]["success"]) for s in scenes] for d in by_seed]), scenes
