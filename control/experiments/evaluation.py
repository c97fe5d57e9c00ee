"""Trained policies with the real detector in the loop (paper Table 1), as a library.

For every (variant, seed) whose last curriculum stage has a checkpoint, `evaluate_runs` runs N
deterministic episodes (default 100) in distractor scenes three times, on the same scenes (episode i
uses seed eval_seed + i):
  real        the Faster R-CNN of `make detector` (detected when its top score >= the threshold;
              before the first detection the estimate is the gripper xy, docs/spec.md);
  simulated   the paper's simulated detector p(v), the one the policies trained with;
  calibrated  the simulated detector fitted to the real one (calibration.json of `make detector`).
It writes <out_root>/<variant>[+<tag>]/seed<k>/eval.json (per-episode records and summaries), GIF
videos of the first episodes (the policy's 64x64 view with the detector's box, next to an overview
with the camera's moves as arrows, paper Fig. 4), and the aggregated table over seeds
<out_root>/table1.{md,json}. A (variant, seed) already evaluated on the same checkpoint, detector and
settings is skipped. ``pipelines/eval_real_detector.py`` wires it to the command line.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np

from control.envs import OBSERVATION_FIELDS
from control.experiments.curriculum import load_policy, policy_observation_kwargs
from control.experiments.eye import eye_by_scenes, eye_markdown, eye_rows
from control.experiments.grid import machine
from control.experiments.runs import eval_folder, last_stage_checkpoint, recorded_sim_detector, run_name, split_run_name
from control.experiments.variants import VARIANTS
from control.scenes import EVAL_SETS, VALIDATION, check_scenes
from data.io import replace_atomically, repo_relative, run_info, write_json, write_text
from perception.boxes import iou_xyxy
from perception.detector import Detection, Frame, SimulatedDetector, SimulatedDetectorParams
from perception.devices import resolve_device

EVAL_ENV_ID = "control.envs:OccludedPushDistractors-v0"
DETECTOR_MODES = ("real", "simulated", "calibrated")
EST = slice(OBSERVATION_FIELDS.index("cube_est_x"), OBSERVATION_FIELDS.index("cube_est_y") + 1)

#: Table 1 of the paper: real detector, distractor scenes, mean and standard error over 5 seeds (%).
PAPER_TABLE1 = {
    "cam-active-abstr": (71.0, 2.2),
    "cam-active-abstr-vis": (68.4, 1.5),
    "cam-active-full": (64.6, 1.5),
    "cam-random": (55.7, 5.7),
    "cam-static": (55.8, 6.6),
}
ROW_NAMES = {
    "cam-active-abstr": "active + abstr",
    "cam-active-abstr-vis": "active + abstr + visibility reward",
    "cam-active-abstr-scratch": "active + abstr, no curriculum (distractors from scratch)",
    "cam-active-full": "active full",
    "cam-random": "random camera",
    "cam-static": "static",
    "cam-active-abstr-camera-l2": "active + abstr, camera action L2 0.1 (ours)",
    "cam-active-abstr-mem": "active + abstr, memory (ours)",
    "cam-random-mem": "random camera, memory (ours)",
    "cam-static-mem": "static, memory (ours)",
    "cam-active-abstr-mem-info": "active + abstr, memory + information reward (ours)",
}


#: EvalConfig.camera: the policy's own eye (None), or one put in its place at evaluation.
EVAL_CAMERAS = (None, "random", "static")


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = 100
    """Deterministic episodes per policy and detector (paper: 100)."""
    eval_seed: int = 20_000
    """Episode i uses scene seed eval_seed + i: every policy and detector sees the same scenes. 20,000: the
    validation scenes (studies compare settings there); 50,000: the test scenes, which nothing is tuned on
    (control/scenes.py; a range that leaves its set is refused)."""
    score_threshold: float | None = None
    """Real detector's threshold; None: the one `make detector` evaluated and calibrated at."""
    videos: int = 1
    """GIFs of the first episodes with the real detector."""
    video_scale: int = 4
    """The 64x64 policy view is shown this many times larger."""
    camera: str | None = None
    """None: each policy moves the camera as it was trained to. 'random' or 'static': the eye replaced at evaluation,
    the same hand with another eye (the env moves the camera uniformly at random, or holds it, whatever the policy's
    camera head says), which asks whether a learned eye does better than chance for the hand it was trained with.
    The default folder of such evaluations is <root>/eval-<camera>-camera."""

    def __post_init__(self) -> None:
        if self.camera not in EVAL_CAMERAS:
            raise ValueError(f"eval.camera must be null (the policy's own eye), random or static, got {self.camera!r}")
        if self.episodes < 1:
            raise ValueError("episodes must be >= 1")
        if self.videos < 0 or self.video_scale < 1:
            raise ValueError("videos must be >= 0 and video_scale >= 1")
        sets = [r for r in EVAL_SETS.values() if self.eval_seed in r]
        check_scenes(self.eval_seed, self.episodes, sets[0] if sets else VALIDATION,
                     "eval.eval_seed / eval.episodes (validation 20,000 + i, test 50,000 + i)")


#: smoke: a handful of episodes for CI; cpu and paper: the paper's 100.
EVAL_PRESETS = {"smoke": EvalConfig(episodes=3, videos=1), "cpu": EvalConfig(), "paper": EvalConfig()}


#: a detection is of the cube when its box overlaps the cube's amodal box by at least this IoU (as in `make detector`)
IOU_MATCH = 0.5
#: the visibility above which the in-loop detection rate is counted (`make detector`'s "v >= 0.3")
VISIBLE_V = 0.3


class RecordingDetector:
    """Passes detections through, keeps the last one (for drawing the box in videos) and counts, against the frame's
    ground truth, how the detector does in the loop: ``frames``, ``wrong`` (fires whose box misses the cube, IoU <
    0.5, or with the cube out of view), ``visible`` (frames with the cube at v >= 0.3) and ``visible_missed`` (of
    those, the ones without a detection of the cube)."""

    def __init__(self, inner):
        self.inner, self.last = inner, None
        self.frames = self.wrong = self.visible = self.visible_missed = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.inner.reset(rng)
        self.last = None
        self.frames = self.wrong = self.visible = self.visible_missed = 0

    def detect(self, frame: Frame) -> Detection:
        self.last = d = self.inner.detect(frame)
        truth = frame.amodal_box_xyxy
        hit = d.detected and truth is not None and iou_xyxy(d.box_xyxy, truth) >= IOU_MATCH
        self.frames += 1
        self.wrong += int(d.detected and not hit)
        if truth is not None and frame.visible_fraction >= VISIBLE_V:
            self.visible += 1
            self.visible_missed += int(not hit)
        return d


# ---------------------------------------------------------------------------------------- episodes
def run_episode(env, agent, seed: int, recorder: RecordingDetector, video: list | None = None,
                video_scale: int = EvalConfig.video_scale) -> dict:
    """One deterministic episode; ``video`` (a list) receives its frames (policy view x ``video_scale``)."""
    obs, info = env.reset(seed=seed)
    start_visible = float(info["visible_fraction"])
    agent.rng = np.random.default_rng(seed)  # cam-random's executed camera moves: the same per episode
    base = env.unwrapped
    det_steps, vis, est_err, first_det = [], [], [], None
    cam_path = [base.world.camera_pose().position.copy()]
    ret, success, length = 0.0, False, 0
    if video is not None:
        video.append(_frame(base, obs, recorder.last, cam_path, 0, info, False, video_scale))
    while True:
        image = obs.get("image")
        a = agent.act(obs["observation"][None], obs["desired_goal"][None], None if image is None else image[None],
                      explore=False)[0]
        obs, reward, term, trunc, info = env.step(a)
        length += 1
        ret += float(reward)
        success |= bool(info["is_success"])
        det_steps.append(bool(info["detected"]))
        if info["detected"] and first_det is None:
            first_det = length
        vis.append(float(info["visible_fraction"]))
        est = obs["observation"][EST]
        est_err.append(float(np.linalg.norm(est - info["cube_xy"])))
        cam_path.append(base.world.camera_pose().position.copy())
        if video is not None:
            video.append(_frame(base, obs, recorder.last, cam_path, length, info, success, video_scale))
        if term or trunc:
            break
    path = np.asarray(cam_path)[:, :2]
    return {"seed": seed, "success": success, "return": ret, "length": length,
            "detection_rate": float(np.mean(det_steps)), "visible_fraction": float(np.mean(vis)),
            "first_detection_step": first_det, "estimate_error_m": float(np.mean(est_err)),
            "final_distance_m": float(np.linalg.norm(info["cube_xy"] - obs["desired_goal"])),
            # where the eye went: the cube's visible fraction at the start, the camera's net and total xy moves
            "start_visible_fraction": start_visible,
            "camera_displacement_m": float(np.linalg.norm(path[-1] - path[0])),
            "camera_travel_m": float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
            # the detector in the loop, against the truth (RecordingDetector)
            "frames": recorder.frames, "wrong_fires": recorder.wrong,
            "visible_frames": recorder.visible, "visible_missed": recorder.visible_missed}


def summarize(episodes: list[dict]) -> dict:
    s = np.array([e["success"] for e in episodes], float)
    return {"episodes": len(episodes), "success_rate": float(s.mean()),
            "success_se": float(s.std(ddof=1) / np.sqrt(len(s))) if len(s) > 1 else 0.0,
            **{k: float(np.mean([e[k] for e in episodes]))
               for k in ("return", "length", "detection_rate", "visible_fraction", "estimate_error_m")},
            **loop_detection(episodes)}


def loop_detection(episodes: list[dict]) -> dict:
    """The detector as the loop saw it, pooled over the episodes' frames: the wrong fires per frame and the detection
    rate of the cube at v >= 0.3 (`make detector`'s two operating-point numbers, on the policy's own views); None
    for records written before they were counted."""
    if not episodes or any("frames" not in e for e in episodes):
        return {"wrong_fire_rate": None, "detection_rate_v_at_least_0.3": None}
    frames, visible = sum(e["frames"] for e in episodes), sum(e["visible_frames"] for e in episodes)
    return {"wrong_fire_rate": sum(e["wrong_fires"] for e in episodes) / frames if frames else None,
            "detection_rate_v_at_least_0.3": 1 - sum(e["visible_missed"] for e in episodes) / visible if visible else None}


# ---------------------------------------------------------------------------------------- videos
def _frame(base, obs, detection: Detection | None, cam_path: list, step: int, info: dict, success: bool,
           scale: int) -> np.ndarray:
    """Policy view (upscaled, detector box in green) | overview with the camera's moves as arrows."""
    import cv2

    view = np.ascontiguousarray(np.repeat(np.repeat(obs["image"], scale, 0), scale, 1))
    if detection is not None and detection.detected and detection.box_xyxy is not None:
        x0, y0, x1, y1 = (np.asarray(detection.box_xyxy) * scale).round().astype(int)
        cv2.rectangle(view, (x0, y0), (x1, y1), (0, 255, 0), 2)
        cv2.putText(view, f"{detection.score:.2f}", (x0, max(12, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 0), 1)
    h = view.shape[0]
    over = np.ascontiguousarray(base.world.render_overview(h, int(h * 4 / 3)))
    uv = base.world.project_to_overview(np.array(cam_path), h, int(h * 4 / 3))
    if np.all(np.isfinite(uv[0])):
        cv2.circle(over, tuple(uv[0].round().astype(int)), 4, (255, 60, 60), -1)  # where the camera started
    for a, b in zip(uv[:-1], uv[1:]):
        n = float(np.linalg.norm(b - a)) if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) else 0.0
        if n > 0.5:  # one arrow per step, heads ~6 px whatever the step's length
            cv2.arrowedLine(over, tuple(a.round().astype(int)), tuple(b.round().astype(int)), (255, 60, 60), 2,
                            line_type=cv2.LINE_AA, tipLength=min(0.9, 6.0 / n))
    text = f"step {step}  v={info['visible_fraction']:.2f}  {'detected' if info['detected'] else 'miss'}"
    cv2.putText(over, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    if success:
        cv2.putText(over, "success", (6, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (80, 255, 80), 1)
    return np.concatenate([view, np.full((h, 4, 3), 255, np.uint8), over], axis=1)


def write_gif(frames: list[np.ndarray], path: Path, fps: float = 4.0) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames + [frames[-1]] * 3]  # linger on the last frame
    replace_atomically(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                        duration=int(1000 / fps), loop=0))


# ---------------------------------------------------------------------------------------- one policy
def detectors_for(preset: str, detector_path: Path, threshold: float | None,
                  device: str = "cpu") -> tuple[dict, dict]:
    """The three detectors of the comparison (calibrated only where `make detector` wrote one); the real one
    computes on ``device``."""
    from perception.frcnn import FasterRCNNDetector

    det_dir = detector_path.parent
    if threshold is None:
        metrics = det_dir / "metrics.json"
        if not metrics.exists():
            raise FileNotFoundError(f"no {metrics}: pass --score-threshold, or run `make detector PRESET={preset}`")
        threshold = float(json.loads(metrics.read_text())["score_threshold"])
    dets = {"real": FasterRCNNDetector.from_checkpoint(detector_path, threshold, resolve_device(device)),
            "simulated": SimulatedDetector()}
    calib = det_dir / "calibration.json"
    if calib.exists():
        dets["calibrated"] = SimulatedDetector(SimulatedDetectorParams.from_json(calib))
    # the weights and the calibration by content: a detector retrained to the same path is another detector
    return dets, {"detector": repo_relative(detector_path), "detector_weights": dets["real"].weights_sha256,
                  "score_threshold": threshold, "calibration": repo_relative(calib) if calib.exists() else None,
                  "calibration_sha256": hashlib.sha256(calib.read_bytes()).hexdigest() if calib.exists() else None}


def evaluate_policy(checkpoint: Path, detectors: dict, cfg: EvalConfig, out_dir: Path, log=print,
                    progress: Callable | None = None, device: str = "cpu") -> dict:
    """``progress(total, desc, unit=)``: a bar factory (the pipelines pass pipelines.common.progress); None:
    no bar, the per-detector summary line only. ``device``: where the policy acts."""
    results, observation = {}, policy_observation_kwargs(checkpoint)
    for mode, det in detectors.items():
        recorder = RecordingDetector(det)
        eye = {"camera_mode": cfg.camera} if cfg.camera else {}  # another eye in the policy's place
        env = gym.make(EVAL_ENV_ID, detector=recorder, **observation, **eye)  # what the policy observed in training
        agent, record = load_policy(checkpoint, env, device=device)
        t0 = time.time()
        episodes = []
        bar = progress(cfg.episodes, f"  {mode} detector", unit="episode") if progress else None
        for i in range(cfg.episodes):
            frames = [] if (mode == "real" and i < cfg.videos) else None
            episodes.append(run_episode(env, agent, cfg.eval_seed + i, recorder, frames, cfg.video_scale))
            if frames:
                write_gif(frames, out_dir / f"episode{i:03d}_real.gif")
            if bar:
                bar.update(1)
        if bar:
            bar.close()
        env.close()
        results[mode] = {"summary": {**summarize(episodes), "wall_s": round(time.time() - t0, 1)},
                         "eye": eye_by_scenes(episodes), "episodes": episodes}
        s, hidden = results[mode]["summary"], results[mode]["eye"]["hidden start"]
        log(f"  {mode:10s} success {s['success_rate']:.2f} +- {s['success_se']:.2f}  detection rate "
            f"{s['detection_rate']:.2f} (at v >= {VISIBLE_V} {_rate(s['detection_rate_v_at_least_0.3'])}, wrong fires "
            f"{_rate(s['wrong_fire_rate'])})  estimate error {100 * s['estimate_error_m']:.1f} cm  ({s['wall_s']:.0f} s)"
            + (f"; hidden start ({hidden['episodes']}): ever detected {hidden['ever_detected']:.2f}, first detection "
               f"at step {_step(hidden['first_detection_median'])} (median)" if hidden["episodes"] else ""))
    trained_with = recorded_sim_detector(record)
    return {"policy": {"checkpoint": repo_relative(checkpoint), "variant": record["variant"], "seed": record["seed"],
                       "epoch": record["epoch"], "env_steps": record["env_steps"], "wall_s": record["wall_s"],
                       "trained_with_sim_detector": {k: trained_with.get(k) for k in ("choice", "file")}},
            "results": results}


# ---------------------------------------------------------------------------------------- table
def aggregate(evals: list[dict]) -> dict:
    """Per variant: each mode's success mean and standard error over seeds (each seed = one policy)."""
    rows: dict[str, dict] = {}
    for e in evals:
        v = e["policy"].get("run", e["policy"]["variant"])
        row = rows.setdefault(v, {"seeds": [], "env_steps": [], "trained_with": []})
        row["seeds"].append(e["policy"]["seed"])
        row["env_steps"].append(e["policy"]["env_steps"])
        row["trained_with"].append(e["policy"].get("trained_with_sim_detector", {"choice": "paper"})["choice"])
        for mode, r in e["results"].items():
            row.setdefault(mode, []).append(r["summary"]["success_rate"])
    out = {}
    for v, row in rows.items():
        out[v] = {"seeds": row["seeds"], "env_steps_last_stage": row["env_steps"],
                  "trained_with_sim_detector": sorted(set(row["trained_with"]))}
        for mode in DETECTOR_MODES:
            if mode in row:
                x = np.array(row[mode])
                out[v][mode] = {"per_seed": x.tolist(), "mean": float(x.mean()),
                                "se": float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else None}
    return out


def table_markdown(agg: dict, episodes: int, camera: str | None = None) -> str:
    """``camera``: EvalConfig.camera, said in the table's first line where the policies' eye was replaced."""
    def cell(m):
        if m is None:
            return "-"
        return f"{100 * m['mean']:.1f}" + (f" ± {100 * m['se']:.1f}" if m["se"] is not None else "")

    eye = f", every policy's camera replaced by a {camera} one at evaluation" if camera else ""
    lines = [f"Success (%) in distractor scenes{eye}, {episodes} episodes per policy, mean ± standard error over seeds.",
             "",
             "| Method | seeds | real detector | simulated p(v) | calibrated simulated | paper (real detector, 5 seeds) |",
             "|---|---|---|---|---|---|"]
    order = [v for v in PAPER_TABLE1 if v in agg] + sorted(v for v in agg if v not in PAPER_TABLE1)
    for v in order:
        a = agg[v]
        base, tag = split_run_name(v)
        paper = PAPER_TABLE1.get(base)
        name = ROW_NAMES.get(base, base) + (f" (+{tag})" if tag else "")
        lines.append(f"| {name} | {len(a['seeds'])} | {cell(a.get('real'))} | {cell(a.get('simulated'))} | "
                     f"{cell(a.get('calibrated'))} | {f'{paper[0]} ± {paper[1]}' if paper else '-'} |")
    return "\n".join(lines) + "\n"


#: EvalConfig fields that change what is written beside the numbers (the GIFs), not the numbers.
PRESENTATION_FIELDS = ("videos", "video_scale")


def evaluation_differences(a: dict, b: dict) -> list[str]:
    """What two evaluations' ``settings`` differ in that changes their numbers, one ``key: a -> b`` item each (eval
    fields as ``eval.FIELD``): the detector, its weights, threshold, calibration, episodes, scenes and eye, whatever
    number of videos each wrote (PRESENTATION_FIELDS). An EvalConfig field that a record predates reads as its default
    (an evaluation written before ``camera`` existed is one of the policy's own eye). Empty: the same evaluation."""
    defaults = asdict(EvalConfig())

    def numbers(s: dict) -> dict:
        given = s.get("eval", {})
        flat = {k: v for k, v in s.items() if k != "eval"}
        flat.update({f"eval.{k}": given[k] if k in given else defaults[k] for k in {*defaults, *given}
                     if k not in PRESENTATION_FIELDS})
        return flat

    na, nb = numbers(a), numbers(b)
    return [f"{k}: {na.get(k)} -> {nb.get(k)}" for k in sorted({*na, *nb}) if na.get(k) != nb.get(k)]


def same_evaluation(a: dict, b: dict) -> bool:
    """Do two evaluations' ``settings`` give the same numbers (`evaluation_differences` finds nothing)."""
    return not evaluation_differences(a, b)


#: Episodes per policy of an evaluation on the test scenes unless asked otherwise (`--scenes test`), by preset: Table
#: 1's count, three times the paper's 100, which are too thin a sample of distractor scenes to rank policies (smoke:
#: its own handful).
TEST_EPISODES = {"smoke": EVAL_PRESETS["smoke"].episodes, "cpu": 300, "paper": 300}


def scene_set(cfg: EvalConfig) -> str:
    """The evaluation set (control.scenes.EVAL_SETS) whose scenes ``cfg`` plays: 'validation' or 'test'."""
    return next(name for name, r in EVAL_SETS.items() if cfg.eval_seed in r)


def default_eval_root(root: Path, cfg: EvalConfig) -> Path:
    """Where a preset's evaluations go by default: <root>/eval on the validation scenes, <root>/eval-test on the test
    scenes, each with -<camera>-camera for another eye (<root>/eval-random-camera, <root>/eval-test-random-camera), so
    that an evaluation on one set of scenes never replaces one on the other."""
    return Path(root) / eval_folder(scene_set(cfg), cfg.camera)


def evaluate_runs(preset: str, root: Path, variants: list[str], seeds: list[int], cfg: EvalConfig, *,
                  detector_path: Path | None = None, out_root: Path | None = None, tag: str = "",
                  log: Callable[[str], None] = print, progress: Callable | None = None, device: str = "auto") -> dict:
    """Evaluate every (variant, seed) of ``root`` (a preset's artifacts folder, artifacts/<preset>) with a
    finished last stage (of the runs tagged ``tag``, as `make rl ARGS=--tag`); aggregate all evaluations
    found under ``out_root`` (default <root>/eval) into table1.json and table1.md. A tagged run is its own
    row, ``<variant>+<tag>``. ``detector_path`` defaults to <root>/detector/last.pt. ``device``: where the
    real detector and the policies compute ('auto': CUDA when torch sees a GPU). Returns the rows."""
    from control.agents.train import load_checkpoint

    out_root = Path(out_root) if out_root is not None else default_eval_root(root, cfg)
    detector_path = Path(detector_path) if detector_path is not None else Path(root) / "detector" / "last.pt"
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    device = resolve_device(device)
    detectors, det_info = detectors_for(preset, detector_path, cfg.score_threshold, device)
    settings = {"eval": asdict(cfg), **det_info}
    for v in variants:
        for seed in seeds:
            ck = last_stage_checkpoint(root, v, seed, tag)
            if not ck.exists():
                log(f"skip {v} seed {seed}: no checkpoint at {ck} (run `make rl PRESET={preset} VARIANT={v} SEED={seed}"
                    + (f" ARGS='--tag {tag}'" if tag else "") + "`)")
                continue
            name = run_name(v, tag)
            out = out_root / name / f"seed{seed}"
            done = out / "eval.json"
            epoch = load_checkpoint(ck)["epoch"]
            if done.exists():
                prev = json.loads(done.read_text())
                changed = evaluation_differences(prev["settings"], settings)
                if prev["policy"]["epoch"] != epoch:
                    changed.append(f"policy epoch: {prev['policy']['epoch']} -> {epoch}")
                if not changed:
                    log(f"{v} seed {seed}: already evaluated ({done})")
                    continue
                # e.g. a detector retrained on another machine: other weights, so every policy is evaluated again
                log(f"{v} seed {seed}: evaluated before with other settings ({'; '.join(changed)}); evaluating again")
            log(f"{v} seed {seed}: {ck} (epoch {epoch}), {cfg.episodes} episodes per detector")
            result = evaluate_policy(ck, detectors, cfg, out, log, progress, device)
            result["policy"]["run"] = name
            write_json(done, {**result, "settings": settings, **run_info(machine=machine())}, indent=1)
    found = _eval_records(out_root)
    other = [p for p, e in found.items() if not same_evaluation(e["settings"], settings)]
    if other:
        log(f"{len(other)} evaluation(s) made with other settings (detector weights, threshold, calibration or "
            f"episodes) left out of the table: " + ", ".join(str(p.parent.relative_to(out_root)) for p in other)
            + "; to count them, evaluate them with this detector: "
            + "; ".join(f"`{c}`" for c in _reevaluation_commands(preset, [found[p] for p in other])))
    evals = [e for p, e in found.items() if p not in other]
    agg = aggregate(evals)
    write_json(out_root / "table1.json", {"settings": settings, "rows": agg}, indent=1)
    write_text(out_root / "table1.md", table_markdown(agg, cfg.episodes, cfg.camera))
    write_eye_table(evals, out_root, settings)
    return agg


def write_eye_table(evals: list[dict], out_dir: Path, settings: dict | None = None) -> dict:
    """eye.json and eye.md beside Table 1: `control.experiments.eye.eye_rows` of ``evals`` (the evaluations the
    table counts), real detector."""
    rows = eye_rows(evals, "real")
    write_json(Path(out_dir) / "eye.json", {"settings": settings, "mode": "real", "rows": rows}, indent=1)
    write_text(Path(out_dir) / "eye.md", eye_markdown(rows, "real"))
    return rows


def _rate(x: float | None) -> str:
    """A rate of the log line; '-' where nothing was counted (no frame with the cube at v >= 0.3)."""
    return "-" if x is None else f"{x:.3f}"


def _step(median: float | None) -> str:
    return "never" if median is None else f"{median:.0f}"


def _reevaluation_commands(preset: str, records: list[dict]) -> list[str]:
    """The `make eval-real-detector` commands that evaluate the policies of ``records`` (eval.json contents)
    again: one per tag (a tagged run's folder is ``<variant>+<tag>``, which VARIANTS= does not take)."""
    by_tag: dict[str, tuple[set, set]] = {}
    for r in records:
        variant, tag = split_run_name(r["policy"].get("run", r["policy"]["variant"]))
        variants, seeds = by_tag.setdefault(tag, (set(), set()))
        variants.add(variant)
        seeds.add(int(r["policy"]["seed"]))
    return [f"make eval-real-detector PRESET={preset} VARIANTS=\"{' '.join(sorted(v))}\" "
            f"SEEDS=\"{' '.join(str(k) for k in sorted(s))}\"" + (f" ARGS='--tag {tag}'" if tag else "")
            for tag, (v, s) in sorted(by_tag.items())]


def _eval_records(out_root: Path) -> dict[Path, dict]:
    return {p: json.loads(p.read_text()) for p in sorted(Path(out_root).glob("*/seed*/eval.json"))}


def tabled_evaluations(out_root: Path) -> dict[Path, dict]:
    """The eval.json records under ``out_root`` (<root>/eval) that its table1.json counts: those made with the
    table's settings (detector weights, threshold, calibration, episodes), so that the claims and the eye figure
    read the same evaluations as Table 1; all of them where no table was written yet."""
    found = _eval_records(out_root)
    table = Path(out_root) / "table1.json"
    if not table.exists():
        return found
    settings = json.loads(table.read_text())["settings"]
    return {p: e for p, e in found.items() if same_evaluation(e["settings"], settings)}


def report(out_root: Path) -> str:
    """What `make eval-real-detector` prints at the end: where the tables and the videos are, Table 1 and the eye."""
    out_root = Path(out_root)
    eye = out_root / "eye.md"
    return (f"table: {out_root / 'table1.md'}\n" + (out_root / "table1.md").read_text()
            + (f"\nthe eye: {eye}\n" + eye.read_text() if eye.exists() else "")
            + f"\nvideos: {out_root}/<variant>/seed<k>/episode000_real.gif")
