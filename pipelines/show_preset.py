"""`make show-preset`: every number a preset gives each stage, one ``section.field = value`` per line, grouped by
stage (dataset, detector, rl, eval), with the overrides of ``--set`` applied.

    python -m pipelines.show_preset --preset cpu [--set detector.epochs=2 ...] [--weights FILE]

Each line is what ``--set section.field=value`` takes on the stage's command line (`make dataset`, `make detector`,
`make rl`, `make eval-real-detector`; `make pipeline` takes them all). The registry is
`control.experiments.registry`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.registry import SettingError, preset, preset_lines
from pipelines.common import PRESETS, add_settings_argument


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    add_settings_argument(p, "every section")
    p.add_argument("--weights", type=Path, default=None,
                   help="show the detector as `make detector ARGS=\"--weights FILE\"` trains it (a pretrained init)")
    args = p.parse_args(argv)
    try:
        cfg = preset(args.preset, args.settings, weights=args.weights,
                     warn=lambda line: print(f"warning: {line}", file=sys.stderr))
    except SettingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\n".join(preset_lines(cfg)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
