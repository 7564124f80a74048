"""What every training script shares (SPEC §10–11): argument parsing from a dataclass, seeding,
device selection, the TensorBoard writer with the hyper-parameters logged first, and the
final summary (printed, saved in the run folder, optionally written as JSON)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.tensorboard import SummaryWriter


def parse(args_type: type, description: str):
    """Build an ``argparse`` parser from a dataclass whose fields carry ``metadata["help"]``."""
    parser = argparse.ArgumentParser(description=description)
    for f in dataclasses.fields(args_type):
        flag = "--" + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "")
        if f.type in (bool, "bool"):
            # --flag / --no-flag, so that a field whose default is True can be turned off
            # (and is not silently False when the flag is left out)
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_
            )
        else:
            kind = {"int": int, "float": float, "str": str}.get(f.type, f.type)
            parser.add_argument(
                flag, type=kind, default=f.default, help=f"{help_} (default: {f.default})"
            )
    args = args_type(**vars(parser.parse_args()))
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("--device cuda asked for, but torch.cuda.is_available() is False")
    return args


def start_run(experiment: str, args) -> tuple[SummaryWriter, Path]:
    torch.manual_seed(args.seed)
    run_name = f"seed{args.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    logdir = Path(args.logdir or f"runs/{experiment}/{run_name}")
    logdir.mkdir(parents=True, exist_ok=True)
    writer = SummaryWriter(str(logdir))
    table = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(args).items())
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
    return writer, logdir


def finish_run(
    writer: SummaryWriter, logdir: Path, summary: dict[str, Any], summary_json: str | None
) -> None:
    writer.flush()
    writer.close()
    width = max(len(k) for k in summary)
    lines = [
        f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
        for k, v in summary.items()
    ]
    text = "\n".join(lines)
    print(text)
    (logdir / "summary.txt").write_text(text + "\n")
    (logdir / "summary.json").write_text(json.dumps(summary, indent=2))
    if summary_json:
        Path(summary_json).parent.mkdir(parents=True, exist_ok=True)
        Path(summary_json).write_text(json.dumps(summary, indent=2))
    print(f"TensorBoard logs in {logdir}  (view with: tensorboard --logdir runs)")
