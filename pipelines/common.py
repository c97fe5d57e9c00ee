"""What every stage shares: where artifacts go, the presets, progress bars. File I/O and run
descriptions live in `data.io`."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

from data.io import REPO

PRESETS = ("smoke", "cpu", "paper")


def artifacts_dir(preset: str) -> Path:
    """Default home of a preset's artifacts: artifacts/<preset>/{dataset,detector,...}."""
    return REPO / "artifacts" / preset


def progress(total: int, desc: str, initial: int = 0, unit: str = "img"):
    """A tqdm bar on a terminal; in a log (stderr not a terminal) one line per 10 % instead of
    thousands of carriage-return updates."""
    from tqdm import tqdm

    if sys.stderr.isatty():
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True, mininterval=1.0)
    return _LogProgress(total, desc, initial, unit)


class _LogProgress:
    """tqdm's update/close/set_postfix surface, printing a plain line at every 10 % of ``total``."""

    def __init__(self, total: int, desc: str, initial: int, unit: str):
        import time

        self.total, self.desc, self.n, self.unit = max(int(total), 1), desc, int(initial), unit
        self._t0, self._clock, self._postfix = time.monotonic(), time.monotonic, ""
        self._next = (self.n * 10 // self.total + 1) * self.total / 10

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.n >= self._next or self.n >= self.total:
            self._print()
            self._next = (self.n * 10 // self.total + 1) * self.total / 10

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs) -> None:
        items = dict(ordered_dict or {}, **kwargs)
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def _print(self) -> None:
        dt = self._clock() - self._t0
        tail = f" [{self._postfix}]" if self._postfix else ""
        print(f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * self.n / self.total:.0f} %, {dt:.0f} s){tail}",
              file=sys.stderr, flush=True)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def add_settings_argument(parser, stages: str) -> None:
    """``--set SECTION.FIELD=VALUE`` (repeatable) on a stage's command line; ``stages`` says in words which
    sections it takes (`control.experiments.registry`: `make show-preset` prints them all)."""
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help=f"override one number of the preset ({stages}), e.g. --set detector.epochs=2; applied "
                             "after the dedicated flags; repeatable; `make show-preset` lists every field")


def add_scenes_argument(parser, default: str) -> None:
    """``--scenes validation|test`` (control.scenes.EVAL_SETS): which scenes the real-detector evaluation plays."""
    from control.scenes import EVAL_SETS

    parser.add_argument("--scenes", choices=tuple(EVAL_SETS), default=default,
                        help="validation: scene seeds 20,000 + i, where studies compare settings; test: 50,000 + i, "
                             "which nothing is tuned on, 300 episodes per policy (smoke: 3) unless the episodes are "
                             f"set; evaluations into artifacts/<preset>/eval or eval-test (default: {default})")


def scene_flags(preset: str, scenes: str, episodes: int | None = None) -> list:
    """The `control.experiments.registry.Flag`s of ``--scenes`` (and ``--episodes``): the test scenes' first seed
    and their episode count (TEST_EPISODES) unless ``episodes`` says otherwise; nothing for the validation scenes,
    the preset's default."""
    from control.experiments.evaluation import TEST_EPISODES
    from control.experiments.registry import Flag
    from control.scenes import EVAL_SETS

    if scenes == "validation":
        return [Flag("--episodes", "eval.episodes", episodes)] if episodes is not None else []
    return [Flag("--scenes", "eval.eval_seed", EVAL_SETS[scenes].start),
            Flag("--episodes" if episodes is not None else "--scenes", "eval.episodes",
                 episodes if episodes is not None else TEST_EPISODES[preset])]


def detector_stage(preset: str, *, settings: Sequence[str] = (), flags: Sequence = (),
                   dataset_root: Path | None = None, out: Path | None = None, threads: int = 2,
                   weights: Path | None = None, torchvision_coco: bool = False, eval_only: bool = False,
                   device: str = "auto") -> int:
    """The detector stage as `make detector` and `make pipeline` run it: the preset with its init weights, the
    dedicated flags (``flags``: `control.experiments.registry.Flag`, e.g. ``--epochs``) and ``settings``
    (``--set detector.FIELD=VALUE``) applied (`control.experiments.registry.preset`), open the dataset,
    `perception.detector_stage.train_and_calibrate`, print the headline metrics. Returns 0, 2 (a mistake the
    user can fix, said in one line) or 3 (training diverged)."""
    import json

    import torch

    from control.agents import AgentConfigError
    from control.experiments.registry import preset as resolve_preset
    from data.generate import DatasetError, open_dataset
    from perception.detector_stage import DetectorStageError, headline_metrics, train_and_calibrate
    from perception.detector_train import NonFiniteLossError
    from perception.devices import DeviceError
    from perception.frcnn import WeightsError

    warn = lambda line: print(f"warning: {line}", file=sys.stderr)  # noqa: E731
    try:
        cfg = resolve_preset(preset, settings, flags=flags, stages=("detector",), weights=weights,
                             torchvision_coco=torchvision_coco, warn=warn).detector
        torch.set_num_threads(threads)
        dataset_root = dataset_root or artifacts_dir(cfg.dataset_preset) / "dataset"
        out = out or artifacts_dir(preset) / "detector"
        manifest = open_dataset(dataset_root, image_size_px=cfg.model.image_size_px)
        result = train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, dataset_root, manifest, out,
                                     cfg.train.seed,
                                     preset_name=preset, weights=weights, torchvision_coco=torchvision_coco,
                                     eval_only=eval_only, log=print, warn=warn, progress=progress, device=device)
    except (AgentConfigError, DetectorStageError, DatasetError, WeightsError, DeviceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except NonFiniteLossError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    print(json.dumps(headline_metrics(result), indent=1))
    print(f"done: {out}/metrics.json, calibration.json, detection_rate_vs_v.png, predictions.png")
    return 0
