"""Turn benchmark JSON files into one Markdown table (for the README and closing notes).

    python -m benchmarks.report benchmarks/results/*.json
"""

from __future__ import annotations

import json
import math
import sys


def _f(v, spec=".3g"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def markdown(paths: list[str]) -> str:
    lines = ["| group | benchmark | n | time | rate | vs | ratio | notes |",
             "|---|---|---|---|---|---|---|---|"]
    seen = set()
    for path in paths:
        with open(path) as fh:
            data = json.load(fh)
        for r in data["rows"]:
            key = (r["group"], r["name"], str(r["n"]), r["device"])
            if key in seen:
                continue
            seen.add(key)
            t = r["seconds"]
            ts = "-" if not math.isfinite(t) else (f"{t * 1e3:.3f} ms" if t < 1 else f"{t:.2f} s")
            rate = f"{_f(r['rate'])} {r['unit']}".strip() if r["rate"] is not None else "-"
            ratio = f"{r['ratio']:.2f}x" if r.get("ratio") else "-"
            extra = ", ".join(f"{k} {_f(v) if isinstance(v, float) else v}"
                              for k, v in r.get("extra", {}).items())
            lines.append(f"| {r['group']} | {r['name']} | {r['n']} | {ts} | {rate} | "
                         f"{r['baseline'] or '-'} | {ratio} | {extra} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown(sys.argv[1:]))
