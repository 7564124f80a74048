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
    fn: Callable[[], object], repeats: int, device: str = "cpu", warmup: int = 1
) -> float:
    for _ in range(warmup):
        fn()
    sync(device)
    times = []
    for _ in range(repeats):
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
