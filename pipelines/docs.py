"""`make docs`: write docs/results.md, docs/benchmarks.md and the README's result tables from the files
under results/ (`control.experiments.docs`); `--check` writes nothing and exits 1 naming the pages that
differ from what the results make."""

from __future__ import annotations

import argparse
import sys

from control.experiments.docs import DocsError, stale_pages, write_pages
from data.io import REPO


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a generated page is stale")
    args = ap.parse_args(argv)
    try:
        if args.check:
            stale = stale_pages(REPO)
            for p in stale:
                print(f"stale: {p.relative_to(REPO)} (run `make docs` and commit it)")
            return 1 if stale else 0
        written = write_pages(REPO)
    except DocsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in written:
        print(f"wrote {p.relative_to(REPO)}")
    if not written:
        print("docs are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
