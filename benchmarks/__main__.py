"""python -m benchmarks [--smoke] [--device D] [--only GROUP] [--json FILE]"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys


def load_all(only: str | None = None) -> list[str]:
    """Import the benchmark modules; returns the ones that failed to import (reported, not
    fatal, so one broken frontend does not hide every other row)."""
    import fnmatch

    import benchmarks

    failed = []
    for info in sorted(pkgutil.iter_modules(benchmarks.__path__), key=lambda i: i.name):
        if not (info.name.startswith("bench_") or info.name == "peaks"):
            continue
        group = info.name.removeprefix("bench_")
        if only and info.name != "peaks" and not any(
                fnmatch.fnmatch(group, o) for o in only.split(",")):
            continue
        try:
            importlib.import_module(f"benchmarks.{info.name}")
        except Exception as exc:
            print(f"[{info.name}] import FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
            failed.append(info.name)
    return failed


def main(argv: list[str] | None = None) -> int:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from .runner import dump, run, table

    ap = argparse.ArgumentParser(prog="kinema bench", description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes; check rows, not speed")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--only", help="fnmatch patterns of benchmark groups, comma-separated")
    ap.add_argument("--quick", action="store_true",
                    help="one size per row (the largest) and 3 runs: for short GPU leases")
    ap.add_argument("--json", help="write the rows to this JSON file")
    args = ap.parse_args(argv)
    wp.init()
    device = args.device
    if device == "auto":
        device = "cuda:0" if wp.is_cuda_available() else "cpu"
    failed = load_all(args.only)
    save = (lambda rows_so_far: dump(rows_so_far, args.json, device=device)) if args.json else None
    rows = run(device=device, smoke=args.smoke, only=args.only, quick=args.quick,
               log=lambda m: print(m, file=sys.stderr, flush=True), on_group=save)
    print(table(rows))
    if args.json:
        dump(rows, args.json, device=device)
    bad = [r for r in rows if not r.finite_positive()]
    if failed:
        print(f"benchmark modules that failed to import: {', '.join(failed)}", file=sys.stderr)
        return 1
    if bad:
        print(f"{len(bad)} rows without a finite positive figure:", file=sys.stderr)
        for r in bad:
            print(f"  [{r.group}] {r.name}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
