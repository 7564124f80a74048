"""The convention every benchmark follows : baseline and ours in the same run, several
repetitions, medians, and one JSON object as the last printed line."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import torch


def parse_args(description: str, **extra) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="small sizes, for smoke tests")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--repeats", type=int, default=3, help="timed repetitions (median)")
    for name, (kind, default, help_) in extra.items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=kind, default=default, help=help_)
    args = parser.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("--device cuda asked for, but torch.cuda.is_available() is False")
    return args


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def median_seconds(
    fn: Callable[[], object],
    repeats: int,
    device: str = "cpu",
    warmup: int = 1,
    min_seconds: float = 0.0,
) -> float:
    """The median time of ``fn()`` over ``repeats`` runs after ``warmup`` untimed ones;
    with ``min_seconds``, over more runs (at most 100) until the timed ones add up to that
    long, as ``timeit``'s autorange does: for a call of milliseconds, whose median of three
    swings with one thread woken late."""
    for _ in range(warmup):
        fn()
    sync(device)
    times: list[float] = []
    while len(times) < repeats or (sum(times) < min_seconds and len(times) < 100):
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def report(
    name: str, baseline_seconds: float, ours_seconds: float, baseline: str, device: str, **more
) -> None:
    result = {
        "benchmark": name,
        "ratio": baseline_seconds / ours_seconds,
        "baseline": baseline,
        "device": device,
        "baseline_seconds": baseline_seconds,
        "ours_seconds": ours_seconds,
        **more,
    }
    print(json.dumps(result))
