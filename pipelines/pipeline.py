"""The whole chain at one preset: dataset -> detector -> rl -> eval-real-detector (+ Fig. 2, Table 1).

    python -m pipelines.pipeline --preset cpu [--variant cam-active-abstr] [--seed 0]   # `make pipeline`
    python -m pipelines.pipeline --preset smoke --check                                  # `make smoke`
    python -m pipelines.pipeline --preset cpu --sim-detector paper        # train with the paper's p(v)
    python -m pipelines.pipeline --preset smoke --set dataset.n_train=96 --set detector.epochs=1 --set eval.episodes=5

The cpu and smoke presets train with the occlusion-calibrated simulated detector the detector stage fits.

Every stage resumes or skips what is done, so rerunning after an interruption continues. ``--check``
then verifies that each stage's products exist and are well-formed (CI runs it on the smoke preset).
``--set SECTION.FIELD=VALUE`` (every section: dataset., detector., the learner's, eval.; `make show-preset` lists
them) goes to the stage it belongs to, as that stage's own ``--set``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import sys
import time
from pathlib import Path

from control.experiments.grid import GridError
from control.experiments.paper import run_paper
from control.experiments.registry import preset, split_settings
from control.experiments.runs import user_errors
from data.generate import build_dataset
from perception.devices import DEVICE_CHOICES
from pipelines.common import PRESETS, add_settings_argument, artifacts_dir, detector_stage, progress


class ProductError(RuntimeError):
    """A stage's product is missing or malformed."""


def check_products(preset: str, variant: str, seed: int) -> list[str]:
    """What each stage must have left, loaded the way the next stage loads it: the dataset with
    pycocotools, the detector through the evaluation's own loader (checkpoint, the score threshold of
    metrics.json, calibration.json) and one forward pass on a dataset image, each RL stage's
    checkpoint through load_policy into its env and one action, the evaluation, table and figure.
    A failure raises ProductError naming the product (DatasetError for the dataset). Returns the
    checked paths."""
    import gymnasium as gym
    import numpy as np
    from PIL import Image
    from pycocotools.coco import COCO

    from control.agents.train import load_checkpoint as load_rl_checkpoint
    from data.generate import open_dataset
    from perception.detector import Detection, Frame, SimulatedDetectorParams
    from perception.detector_stage import DETECTOR_PRESETS
    from control.experiments.curriculum import load_policy
    from control.experiments.evaluation import detectors_for
    from control.experiments.runs import stage_dir
    from control.experiments.variants import VARIANTS

    root = artifacts_dir(preset)
    checked = []

    def need(path: Path) -> Path:
        if not path.exists() or path.stat().st_size == 0:
            raise ProductError(f"missing or empty: {path}")
        checked.append(str(path))
        return path

    @contextlib.contextmanager
    def loading(path: Path, how: str):
        """Any failure to load ``path`` the way the next stage does names the product."""
        try:
            yield
        except ProductError:
            raise
        except Exception as e:
            raise ProductError(f"{path}: {how} failed: {type(e).__name__}: {e}") from e

    ds = artifacts_dir(DETECTOR_PRESETS[preset].dataset_preset) / "dataset"
    manifest = open_dataset(ds)
    for split in ("train", "val"):
        ann_path = need(ds / "annotations" / f"instances_{split}.json")
        with loading(ann_path, "loading with pycocotools"), contextlib.redirect_stdout(io.StringIO()):
            coco = COCO(str(ann_path))
        n = manifest["splits"][split]["images"]
        if len(coco.imgs) != n or n == 0:
            raise ProductError(f"{ann_path} lists {len(coco.imgs)} images, the manifest {n}")
        first = coco.imgs[min(coco.imgs)]
        image_path = need(ds / "images" / first["file_name"])
        with loading(image_path, "reading"):
            size = Image.open(image_path).size
        if size != (first["width"], first["height"]):
            raise ProductError(f"{image_path}: size {size} differs from its COCO record")
    det = root / "detector"
    metrics_path = need(det / "metrics.json")
    with loading(metrics_path, "reading"):
        metrics = json.loads(metrics_path.read_text())
        ap = metrics["coco"]["overall"]["AP"]
    if not 0 <= ap <= 1:
        raise ProductError(f"{metrics_path}: detector AP out of range: {metrics['coco']['overall']}")
    # the score threshold as `make eval-real-detector` reads it
    with loading(metrics_path, "reading score_threshold"):
        threshold = float(metrics["score_threshold"])
    if not 0 <= threshold <= 1:
        raise ProductError(f"{metrics_path}: score_threshold {threshold!r} is not in [0, 1]")
    calib_path = need(det / "calibration.json")
    with loading(calib_path, "loading the calibrated simulated detector"):
        SimulatedDetectorParams.from_json(calib_path)
    # the detectors exactly as the evaluation builds them, then one forward pass on a dataset image
    ckpt_path = need(det / "last.pt")
    with loading(ckpt_path, "loading the detector as the evaluation does"):
        detectors, det_info = detectors_for(preset, ckpt_path, None)
    if det_info["score_threshold"] != threshold or "calibrated" not in detectors:
        raise ProductError(f"{det}: the evaluation's detectors are not those of metrics.json and calibration.json")
    with loading(ckpt_path, f"a detector forward pass on {image_path}"):
        hit = detectors["real"].detect(Frame(np.array(Image.open(image_path).convert("RGB"))))
    if not isinstance(hit, Detection) or not np.isfinite(hit.score) or not 0 <= hit.score <= 1 or (
            hit.detected and (hit.box_xyxy is None or np.shape(hit.box_xyxy) != (4,) or not np.all(np.isfinite(hit.box_xyxy)))):
        raise ProductError(f"{ckpt_path}: the forward pass gave a malformed detection {hit}")
    for stage in VARIANTS[variant][1]:
        d = stage_dir(root, variant, seed, stage.name)
        ck_path = need(d / "checkpoint.pt")
        with loading(ck_path, "reading the RL checkpoint"):
            ck = load_rl_checkpoint(ck_path)
        # the policy as evaluation loads it (load_policy into the stage's env), and one action
        with loading(ck_path, f"load_policy into {stage.env_id} and one action"):
            env = gym.make(stage.env_id, **stage.env_kwargs)
            try:
                agent, _ = load_policy(ck_path, env)
                obs, _ = env.reset(seed=0)
                image = obs.get("image")
                a = agent.act(obs["observation"][None], obs["desired_goal"][None],
                              None if image is None else image[None], explore=False)[0]
            finally:
                env.close()
        if np.shape(a) != env.action_space.shape or not np.all(np.isfinite(a)):
            raise ProductError(f"{ck_path}: the loaded policy acts {a!r}, not a finite action of shape {env.action_space.shape}")
        progress_path = need(d / "progress.csv")
        with loading(progress_path, "reading"):
            rows = list(csv.DictReader(progress_path.open()))
            ok = len(rows) == ck["epoch"] and rows and 0 <= float(rows[-1]["eval_success_rate"]) <= 1
        if not ok:
            raise ProductError(f"{progress_path} has {len(rows)} rows for {ck['epoch']} checkpointed epochs")
        config_path = need(d / "config.json")
        with loading(config_path, "reading"):
            json.loads(config_path.read_text())
    ev = root / "eval" / variant / f"seed{seed}"
    eval_path = need(ev / "eval.json")
    with loading(eval_path, "reading"):
        result = json.loads(eval_path.read_text())
        for mode in ("real", "simulated"):
            r = result["results"][mode]
            if len(r["episodes"]) != r["summary"]["episodes"] or not 0 <= r["summary"]["success_rate"] <= 1:
                raise ProductError(f"{eval_path}: malformed {mode} results")
        fired = result["results"]["real"]["summary"]["detection_rate"]
    # a real-detector evaluation whose detector never fires exercises none of the detector-to-policy path
    if not fired > 0:
        raise ProductError(f"{eval_path}: the real detector fired on no step of the evaluation (detection rate "
                           f"{fired}): {det} detects nothing at score threshold {threshold}; train it longer "
                           f"(--set detector.epochs=N) or lower the threshold (--score-threshold)")
    gif_path = need(ev / "episode000_real.gif")
    with loading(gif_path, "reading"):
        n_frames = getattr(Image.open(gif_path), "n_frames", 1)
    if n_frames < 2:
        raise ProductError(f"{gif_path} has one frame")
    table_path = need(root / "paper" / "table1.md")
    if table_path.read_text(errors="replace").count("\n|") < 3:
        raise ProductError(f"{table_path} has no rows")
    fig_path = need(root / "paper" / "fig2.png")
    with loading(fig_path, "reading"):
        width = Image.open(fig_path).size[0]
    if width < 100:
        raise ProductError(f"{fig_path} is not a figure")
    need(root / "paper" / "fig2_curves.csv")
    return checked


def _detector_stage(preset: str, out: Path, device: str = "auto", settings: list[str] | None = None) -> int:
    """`make detector` at ``preset`` with its defaults (seed 0, 2 threads) and the detector's ``settings``."""
    return detector_stage(preset, out=out, device=device, settings=settings or [])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--variant", default="cam-active-abstr")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--check", action="store_true", help="verify every stage's products at the end")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="where the detector, the updates and the evaluation compute (auto: CUDA when torch sees a GPU)")
    p.add_argument("--sim-detector", default=None, metavar="paper|calibrated|auto|FILE",
                   help="the simulated detector in training (default: the preset's; see `make rl`): 'auto' or "
                        "'calibrated' train with the one fitted to this pipeline's detector")
    add_settings_argument(p, "every section, each to its stage")
    args = p.parse_args(argv)
    try:  # every setting checked before the first stage starts
        cfg, by_stage = preset(args.preset, args.settings), split_settings(args.settings)
        ds_preset = cfg.detector.dataset_preset
        ds_cfg = cfg.dataset if ds_preset == args.preset else preset(ds_preset, by_stage["dataset"]).dataset
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    t0 = time.time()
    stamp = lambda name: print(f"\n########## {name} ({args.preset} preset, {(time.time() - t0) / 60:.1f} min)", flush=True)
    stamp("1/4 dataset")
    try:
        build_dataset(ds_cfg, artifacts_dir(ds_preset) / "dataset", preset=ds_preset,
                      progress=lambda total, done: progress(total, "rendering", initial=done))
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stamp("2/4 detector")
    det = artifacts_dir(args.preset) / "detector"
    if (det / "metrics.json").exists() and (det / "metrics.json").stat().st_mtime >= (det / "last.pt").stat().st_mtime:
        print(f"detector already trained and evaluated ({det}); skipping")
    else:
        rc = _detector_stage(args.preset, det, device=args.device, settings=by_stage["detector"])
        if rc:
            return rc
    stamp("3/4 rl + 4/4 eval-real-detector")
    import torch

    torch.set_num_threads(2)  # the evaluation's (eval-real-detector --threads); training sets its own
    try:
        run_paper(args.preset, artifacts_dir(args.preset), [args.variant], [args.seed], progress=progress,
                  device=args.device, sim_detector=args.sim_detector, engine="local", eval_cfg=cfg.eval,
                  settings=by_stage["rl"])
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except GridError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    stamp("done")
    if args.check:
        try:
            checked = check_products(args.preset, args.variant, args.seed)
        except Exception as e:  # any failure to load a product is a failed check
            print(f"error: product check failed: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        print(f"checked {len(checked)} products of the {args.preset} pipeline: all present and well-formed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
