"""Whether an eye learned: what the camera achieved in an evaluation's episodes, beside success.

From the per-episode records of `control.experiments.evaluation.run_episode` (eval.json), pooled over a
run's seeds, on all scenes and on the hidden-start scenes (the cube's visible fraction at the start below
`HIDDEN_START_VISIBLE`), where only a camera that goes looking can find the cube:

- ``first_detection_median``: the median step of the first detection, an episode that never detects counted as
  never (past its last step), so the median is ``None`` when half the episodes or more never detect;
- ``ever_detected``: the fraction of episodes that detect the cube at least once;
- ``detected_steps``: the fraction of steps with the cube detected;
- ``visible_fraction``: the cube's mean visible fraction over the episode's steps;
- ``estimate_error_cm``: the mean distance of the estimate ô from the true cube over the steps;
- ``camera_travel_cm_per_step`` and ``camera_net_cm``: how far the camera went, step by step and start to end;
- ``success``.

A learned eye should find the cube sooner and keep it in view more often than a random or a static camera on
the hidden-start scenes; these are the numbers that say whether it does.
"""

from __future__ import annotations

import math

import numpy as np

#: A scene starts hidden when the cube's visible fraction at the start is below this.
HIDDEN_START_VISIBLE = 0.2
#: The metrics of `eye_metrics`, in the order tables show them, with their column titles.
METRICS = {
    "success": "success",
    "ever_detected": "ever detected",
    "first_detection_median": "median step of first detection",
    "detected_steps": "steps detected",
    "visible_fraction": "visible fraction",
    "estimate_error_cm": "estimate error (cm)",
    "camera_travel_cm_per_step": "camera travel (cm / step)",
    "camera_net_cm": "camera net move (cm)",
}
SCENES = ("all", "hidden start")


def has_eye_record(episode: dict) -> bool:
    """Whether an episode record carries what `eye_metrics` reads (evaluations before the camera's path was
    recorded do not)."""
    return all(k in episode for k in ("start_visible_fraction", "camera_travel_m", "camera_displacement_m",
                                      "first_detection_step"))


def eye_metrics(episodes: list[dict]) -> dict:
    """The metrics of ``episodes`` (eval.json episode records), as the module docstring defines them."""
    if not episodes:
        return {"episodes": 0, **{k: None for k in METRICS}}
    first = np.array([math.inf if e["first_detection_step"] is None else e["first_detection_step"]
                      for e in episodes], float)
    median = float(np.median(first))
    lengths = np.array([e["length"] for e in episodes], float)
    return {
        "episodes": len(episodes),
        "success": float(np.mean([e["success"] for e in episodes])),
        "ever_detected": float(np.isfinite(first).mean()),
        "first_detection_median": median if math.isfinite(median) else None,
        "detected_steps": float(np.sum([e["detection_rate"] * e["length"] for e in episodes]) / lengths.sum()),
        "visible_fraction": float(np.mean([e["visible_fraction"] for e in episodes])),
        "estimate_error_cm": float(100 * np.mean([e["estimate_error_m"] for e in episodes])),
        "camera_travel_cm_per_step": float(100 * np.sum([e["camera_travel_m"] for e in episodes]) / lengths.sum()),
        "camera_net_cm": float(100 * np.mean([e["camera_displacement_m"] for e in episodes])),
    }


def eye_by_scenes(episodes: list[dict]) -> dict[str, dict]:
    """`eye_metrics` on all of ``episodes`` and on the hidden-start ones; episodes without the record are left out."""
    episodes = [e for e in episodes if has_eye_record(e)]
    hidden = [e for e in episodes if e["start_visible_fraction"] < HIDDEN_START_VISIBLE]
    return {"all": eye_metrics(episodes), "hidden start": eye_metrics(hidden)}


def eye_rows(records: list[dict], mode: str = "real") -> dict[str, dict[str, dict]]:
    """Per run (eval.json's ``policy.run``), its seeds' ``mode``-detector episodes pooled: `eye_by_scenes`."""
    pooled: dict[str, list[dict]] = {}
    seeds: dict[str, int] = {}
    for r in records:
        run = r["policy"].get("run") or r["policy"]["variant"]
        pooled.setdefault(run, []).extend(r["results"].get(mode, {}).get("episodes", []))
        seeds[run] = seeds.get(run, 0) + 1
    return {run: {"seeds": seeds[run], **eye_by_scenes(eps)} for run, eps in sorted(pooled.items())}


def _cell(key: str, value) -> str:
    if value is None:
        return "never" if key == "first_detection_median" else "-"
    if key in ("success", "ever_detected", "detected_steps", "visible_fraction"):
        return f"{value:.2f}"
    return f"{value:.1f}"


def eye_markdown(rows: dict[str, dict], mode: str = "real") -> str:
    """The eye table: a row per run and scene set, a column per metric."""
    lines = [f"The eye, {mode} detector, distractor scenes, each run's seeds pooled; hidden start: the cube's visible "
             f"fraction at the start < {HIDDEN_START_VISIBLE}. A first detection that never comes counts as never.",
             "",
             "| run | seeds | scenes | episodes | " + " | ".join(METRICS.values()) + " |",
             "|---|---|---|---|" + "---|" * len(METRICS)]
    for run, row in rows.items():
        for scenes in SCENES:
            m = row[scenes]
            if not m["episodes"]:
                continue
            lines.append(f"| {run} | {row['seeds']} | {scenes} | {m['episodes']} | "
                         + " | ".join(_cell(k, m[k]) for k in METRICS) + " |")
    return "\n".join(lines) + "\n"
