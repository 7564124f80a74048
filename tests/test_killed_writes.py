"""A run killed inside a write: every file a script writes goes through
``torchfuzzy.distributed``'s atomic write (a temporary beside it, then a rename), so a kill
leaves the old file or none — never a torn one — and running the command again (or
``--resume``) finishes the run with the uninterrupted run's results.

The kill comes at the worst moment, with the new file's bytes written under the temporary
name and not yet renamed; the exploration's blocks are killed mid-run in
``tests/arm_env/test_sharded_explore.py``."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
# the script run with the first atomic write of a file named NAME ended by SIGKILL, its
# temporary written and not yet renamed; the test reads the written paths from stderr
KILLED_AT_WRITE = """
import os, runpy, signal, sys
from pathlib import Path
import torchfuzzy.distributed as distributed

name, script = sys.argv[1], sys.argv[2]
atomic = distributed._atomic

def killed(path, write):
    path = Path(path)
    print(f"WRITE {path}", file=sys.stderr, flush=True)
    if path.name == name:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(distributed._temporary(path))
        os.kill(os.getpid(), signal.SIGKILL)
    return atomic(path, write)

distributed._atomic = killed
sys.argv = sys.argv[2:]
runpy.run_path(script, run_name="__main__")
"""
EXPLORE = ["train/explore.py", "--starts", "6", "--block-size", "3", "--trials", "1",
           "--max-generations", "10", "--consistency-starts", "0", "--pictures", "0"]  # fmt: skip


def _run(argv: list[str], kill_at: str = "") -> subprocess.CompletedProcess:
    launcher = [sys.executable, "-c", KILLED_AT_WRITE, kill_at] if kill_at else [sys.executable]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [*launcher, *argv], cwd=ROOT, capture_output=True, text=True, timeout=300, env=env
    )


def _written(done: subprocess.CompletedProcess) -> list[str]:
    return [Path(line[6:]).name for line in done.stderr.splitlines() if line.startswith("WRITE ")]


def _not_written_atomically(folder: Path, written: set[str]) -> list[str]:
    """The files of a run folder its run did not write through the atomic write, but for
    TensorBoard's event files — a stream of records, each with its own checksum: a kill
    leaves the last one short, which TensorBoard skips — and the lock naming its owner."""
    files = {p.name for p in folder.rglob("*") if p.is_file()}
    streamed = {n for n in files if n.startswith("events.out.tfevents") or n == ".lock"}
    return sorted(files - streamed - written)


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> tuple[Path, list[str]]:
    """The uninterrupted run, and the names of the files it wrote, in order."""
    folder = tmp_path_factory.mktemp("whole")
    done = _run([*EXPLORE, "--logdir", str(folder)], kill_at="(none)")
    assert done.returncode == 0, done.stderr[-3000:]
    return folder, _written(done)


def test_the_run_writes_every_file_atomically(whole):
    folder, written = whole
    # every kind of file is written through the atomic write, the ones the test kills at too
    assert {"args.json", "manifest.pt", "exploration.pt", "summary.json"} <= set(written)
    assert not _not_written_atomically(folder, set(written))


def test_the_main_jobs_script_writes_every_file_atomically(tmp_path):
    folder = tmp_path / "run"
    done = _run(["train/evaluator_control.py", "--quick", "--logdir", str(folder),
                 "--save-trajectories", str(tmp_path / "t.pt")], kill_at="(none)")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    written = set(_written(done))
    assert {"critic.pt", "t.pt", "value_slice.png", "summary.json"} <= written
    assert not _not_written_atomically(folder, written)


@pytest.mark.parametrize("name", ["args.json", "manifest.pt", "exploration.pt", "summary.json"])
def test_a_kill_inside_a_write_leaves_no_torn_file_and_the_rerun_finishes(whole, name, tmp_path):
    folder = tmp_path / "run"
    argv = [*EXPLORE, "--logdir", str(folder)]
    done = _run(argv, kill_at=name)
    assert done.returncode == -signal.SIGKILL, done.stderr[-3000:]
    # the old file, none: nothing under the name before its rename
    assert not list(folder.rglob(name)), f"{name} was under its name before its rename"
    assert list(folder.rglob(f".{name}.*.tmp"))  # the killed write's bytes, set aside
    for path in folder.rglob("*.json"):  # every file there is whole
        json.loads(path.read_text())
    for path in folder.rglob("*.pt"):
        torch.load(path, weights_only=True)
    # what a user types next: --resume where the run's settings were saved, else the command
    again = (
        ["train/explore.py", "--resume", str(folder)] if (folder / "args.json").exists() else argv
    )
    done = _run(again)
    assert done.returncode == 0, done.stderr[-3000:]
    reference = torch.load(whole[0] / "exploration.pt", weights_only=True)
    resumed = torch.load(folder / "exploration.pt", weights_only=True)
    for key in ("starts", "actions", "fitness", "states", "reached"):
        assert torch.equal(reference[key], resumed[key]), key
    a = json.loads((whole[0] / "summary.json").read_text())
    b = json.loads((folder / "summary.json").read_text())
    assert b["reached_fraction"] == a["reached_fraction"] and b["starts"] == a["starts"]
