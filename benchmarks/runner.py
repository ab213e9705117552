"""The one benchmark runner every issue adds rows to.

A benchmark is a function registered with :func:`benchmark`; it receives a :class:`Bench`
and returns (or ``bench.add``s) :class:`Row`s. Timing: warm-up launches first (compilation
never counts), then ``repeat`` timed runs; GPU work is timed with CUDA events, CPU work with
a synchronize + perf_counter; the row reports the median and the spread (IQR / median).
Comparisons are measured in the same run: a row carries its baseline's time and the ratio.

    @benchmark("particles")
    def bench_step(b: Bench):
        t = b.time(lambda: solver.step(s0, s1, dt))
        b.add("fused step", n=n, seconds=t, unit="particles/s", work=n)
"""

from __future__ import annotations

import fnmatch
import json
import math
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import warp as wp


@dataclass
class Timing:
    median: float  # [s]
    spread: float  # IQR / median
    runs: int


@dataclass
class Row:
    group: str
    name: str
    device: str
    n: int | str
    seconds: float  # median time of one run [s]
    spread: float
    rate: float | None = None  # work / seconds
    unit: str = ""
    baseline: str | None = None  # what the ratio compares against
    baseline_seconds: float | None = None
    ratio: float | None = None  # baseline_seconds / seconds (>1: we are faster)
    extra: dict = field(default_factory=dict)  # GB/s, % of peak, ...

    def finite_positive(self) -> bool:
        vals = [self.seconds] + ([self.rate] if self.rate is not None else [])
        vals += [self.ratio] if self.ratio is not None else []
        return all(v is not None and math.isfinite(v) and v > 0 for v in vals)


class Bench:
    """Context handed to each benchmark: device, sizes, timers and the row sink."""

    def __init__(self, group: str, device, *, smoke: bool, repeat: int = 7, warmup: int = 2,
                 peaks: dict | None = None, quick: bool = False):
        self.group = group
        self.device = wp.get_device(device)
        self.smoke = smoke
        self.quick = quick and not smoke
        self.repeat = 2 if smoke else (3 if self.quick else repeat)
        self.warmup = 1 if smoke or self.quick else warmup
        self.rows: list[Row] = []
        self.peaks = peaks if peaks is not None else {}

    def sizes(self, full: list[int], smoke: list[int] | None = None,
              quick: list[int] | None = None) -> list[int]:
        """``smoke`` sizes (default: the smallest) in smoke mode; in quick mode (a short GPU
        lease) ``quick`` or the largest size of ``full``; else ``full``."""
        if self.smoke:
            return smoke if smoke is not None else full[:1]
        if self.quick:
            return quick if quick is not None else full[-1:]
        return full

    def time(self, fn: Callable[[], object], *, device=None, repeat: int | None = None,
             warmup: int | None = None, inner: int = 1) -> Timing:
        """Median time of one call of ``fn`` (``inner`` calls per timed run)."""
        dev = wp.get_device(device) if device is not None else self.device
        for _ in range(self.warmup if warmup is None else warmup):
            fn()
        wp.synchronize_device(dev)
        samples = []
        for _ in range(self.repeat if repeat is None else repeat):
            if dev.is_cuda:
                start = wp.Event(dev, enable_timing=True)
                end = wp.Event(dev, enable_timing=True)
                wp.record_event(start)
                for _ in range(inner):
                    fn()
                wp.record_event(end)
                wp.synchronize_event(end)
                samples.append(wp.get_event_elapsed_time(start, end) / 1000.0 / inner)
            else:
                t0 = time.perf_counter()
                for _ in range(inner):
                    fn()
                wp.synchronize_device(dev)
                samples.append((time.perf_counter() - t0) / inner)
        return _timing(samples)

    def time_host(self, fn: Callable[[], object], *, repeat: int | None = None,
                  warmup: int | None = None, inner: int = 1) -> Timing:
        """Wall-clock timing of host code (NumPy references, USD export, ...)."""
        for _ in range(self.warmup if warmup is None else warmup):
            fn()
        samples = []
        for _ in range(self.repeat if repeat is None else repeat):
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            samples.append((time.perf_counter() - t0) / inner)
        return _timing(samples)

    def add(self, name: str, *, n, timing: Timing, work: float | None = None, unit: str = "",
            baseline: str | None = None, baseline_timing: Timing | None = None,
            device: str | None = None, **extra) -> Row:
        rate = work / timing.median if work is not None and timing.median > 0 else None
        ratio = None
        if baseline_timing is not None and timing.median > 0:
            ratio = baseline_timing.median / timing.median
        row = Row(self.group, name, device or str(self.device), n, timing.median, timing.spread,
                  rate, unit, baseline, baseline_timing.median if baseline_timing else None,
                  ratio, extra)
        self.rows.append(row)
        return row


def _timing(samples: list[float]) -> Timing:
    med = statistics.median(samples)
    if len(samples) >= 4:
        q = statistics.quantiles(samples, n=4)
        spread = (q[2] - q[0]) / med if med > 0 else 0.0
    else:
        spread = (max(samples) - min(samples)) / med if med > 0 else 0.0
    return Timing(med, spread, len(samples))


_REGISTRY: list[tuple[str, Callable[[Bench], object]]] = []


def benchmark(group: str):
    """Register ``fn(bench)`` under ``group`` (rows are added with ``bench.add``)."""

    def deco(fn):
        _REGISTRY.append((group, fn))
        return fn

    return deco


def registered() -> list[tuple[str, Callable]]:
    return list(_REGISTRY)


def run(*, device, smoke: bool = False, only: str | None = None, log=print,
        quick: bool = False, on_group=None) -> list[Row]:
    """Run every registered benchmark (``only``: fnmatch pattern on group names)."""
    rows: list[Row] = []
    peaks: dict = {}
    for group, fn in _REGISTRY:
        if only and group != "peaks" and not any(fnmatch.fnmatch(group, o)
                                                 for o in only.split(",")):
            continue
        b = Bench(group, device, smoke=smoke, peaks=peaks, quick=quick)
        t0 = time.perf_counter()
        try:
            fn(b)
        except Exception as exc:  # one failing benchmark must not hide the others
            log(f"[{group}] FAILED: {type(exc).__name__}: {exc}")
            b.rows.append(Row(group, f"{fn.__name__} failed: {exc}", str(b.device), "-",
                              float("nan"), float("nan")))
        log(f"[{group}] {len(b.rows)} rows in {time.perf_counter() - t0:.1f} s")
        rows.extend(b.rows)
        if on_group is not None:  # e.g. save the rows so far: a run cut short keeps them
            on_group(rows)
    return rows


def _fmt(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def table(rows: list[Row]) -> str:
    head = ("group", "benchmark", "device", "n", "time", "±", "rate", "unit", "vs", "ratio", "extra")
    lines = []
    for r in rows:
        extra = ", ".join(f"{k}={_fmt(v) if isinstance(v, float) else v}" for k, v in r.extra.items())
        t = r.seconds
        ts = "-" if not math.isfinite(t) else (f"{t * 1e3:.3f} ms" if t < 1 else f"{t:.2f} s")
        lines.append((r.group, r.name, r.device, str(r.n), ts, f"{r.spread * 100:.0f}%"
                      if math.isfinite(r.spread) else "-", _fmt(r.rate), r.unit, r.baseline or "-",
                      _fmt(r.ratio, ".2f") + ("x" if r.ratio else ""), extra))
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
              for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*line) for line in lines]
    return "\n".join(out)


def to_json(rows: list[Row], *, device) -> dict:
    dev = wp.get_device(device)
    return {
        "date": time.strftime("%Y-%m-%d"),
        "device": str(dev),
        "device_name": dev.name,
        "host": platform.node(),
        "python": platform.python_version(),
        "warp": wp.config.version,
        "rows": [asdict(r) for r in rows],
    }


def dump(rows: list[Row], path, *, device) -> None:
    with open(path, "w") as fh:
        json.dump(to_json(rows, device=device), fh, indent=2, default=float)
