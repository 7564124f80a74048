"""Exploration in blocks, shared among processes and resumable (torchfuzzy.distributed):
the dataset does not depend on the number of ranks, a killed run resumes to the same
dataset, and checkpoints of another run are refused."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from arm_env import ArmSim
from arm_env.exploration.explore import default_ga, explore_block, explore_sharded, load_exploration
from arm_env.exploration.records import Solutions
from torchfuzzy.distributed import BlockCheckpoints, CheckpointError, World, block_generator

ROOT = Path(__file__).resolve().parents[2]
# a small run: 8 blocks of 3 starts, a short GA (one trial, 20 generations)
RUN = ["--map", "wall", "--starts", "24", "--block-size", "3", "--trials", "1",
       "--max-generations", "20", "--consistency-starts", "0", "--pictures", "0"]  # fmt: skip
STARTS, BLOCK, BLOCKS = 24, 3, 8


def _explore(folder: Path, *extra: str, torchrun: int = 0, check: bool = True):
    launcher = [sys.executable]
    if torchrun:
        launcher += ["-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={torchrun}"]
    argv = [*launcher, "train/explore.py", *RUN, *extra]
    if "--resume" not in extra:
        argv += ["--logdir", str(folder)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    if check:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def _solutions(folder: Path) -> dict:
    load_exploration(folder / "exploration.pt", ArmSim("wall"))  # a dataset of this map
    data = torch.load(folder / "exploration.pt", weights_only=True)
    return {k: v for k, v in data.items() if isinstance(v, torch.Tensor)} | {
        "fractured": data["fractured"],
        "provenance": data["provenance"],
    }


def _assert_same(a: dict, b: dict) -> None:
    for key in ("starts", "actions", "fitness", "states", "distance", "reached", "generations"):
        assert torch.equal(a[key], b[key]), key
    for key, value in a["fractured"]["transitions"].items():
        assert torch.equal(value, b["fractured"]["transitions"][key]), key


@pytest.fixture(scope="module")
def single_run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("single")
    _explore(folder)
    return folder


@pytest.fixture(scope="module")
def single(single_run) -> dict:
    return _solutions(single_run)


def test_block_streams_depend_on_seed_and_block_only():
    a = torch.rand(5, generator=block_generator(3, 7))
    assert torch.equal(a, torch.rand(5, generator=block_generator(3, 7)))
    assert not torch.equal(a, torch.rand(5, generator=block_generator(3, 8)))
    assert not torch.equal(a, torch.rand(5, generator=block_generator(4, 7)))
    with pytest.raises(ValueError, match="non-negative"):
        block_generator(-1, 0)


def test_sharded_run_is_its_blocks_in_order():
    sim = ArmSim("wall")
    ga = default_ga(sim, trials=1, max_generations=5)
    whole = explore_sharded(sim, 7, seed=2, ga=ga, block_size=3, progress=False)
    parts = Solutions.cat([explore_block(sim, 2, b, n, ga) for b, n in enumerate((3, 3, 1))])
    assert whole.batch_size == 7
    for name, value in whole.as_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, getattr(parts, name)), name


def test_two_gloo_processes_give_the_single_process_dataset(single, tmp_path):
    _explore(tmp_path / "two", torchrun=2)
    two = _solutions(tmp_path / "two")
    _assert_same(single, two)
    assert two["provenance"]["world_size"] == 2 and single["provenance"]["world_size"] == 1
    assert two["provenance"]["block_size"] == BLOCK


def test_killed_run_resumes_to_the_uninterrupted_dataset(single, tmp_path):
    folder = tmp_path / "killed"
    argv = [sys.executable, "train/explore.py", *RUN, "--logdir", str(folder)]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoints = folder / "checkpoints"
    deadline = time.monotonic() + 300
    while len(list(checkpoints.glob("block-*.pt"))) < 3:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = len(list(checkpoints.glob("block-*.pt")))
    assert 3 <= finished < BLOCKS and not (folder / "exploration.pt").exists()
    # the killed run's claim on its folder stays behind; the resumed run takes it over
    assert (folder / ".lock").read_text().split()[0] == str(proc.pid)
    _explore(folder, "--resume", str(folder), "--summary-json", str(tmp_path / "s.json"))
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["explored_starts"] == STARTS - BLOCK * finished  # finished blocks not redone
    resumed = _solutions(folder)
    _assert_same(single, resumed)
    assert resumed["starts"].shape[0] == STARTS  # none lost
    assert torch.unique(resumed["starts"], dim=0).shape[0] == STARTS  # none duplicated
    assert len(list(checkpoints.glob("block-*.pt"))) == BLOCKS
    assert not list(checkpoints.glob(".*tmp"))


def test_resume_with_other_settings_or_a_corrupt_block_is_refused(tmp_path):
    folder = tmp_path / "run"
    sim = ArmSim("wall")
    ga = default_ga(sim, trials=1, max_generations=5)
    explore_sharded(sim, 6, seed=0, ga=ga, block_size=3, checkpoints=folder, progress=False)
    with pytest.raises(CheckpointError, match="seed: checkpoint 0, this run 1"):
        explore_sharded(sim, 6, seed=1, ga=ga, block_size=3, checkpoints=folder, progress=False)
    with pytest.raises(CheckpointError, match="map_text"):
        explore_sharded(ArmSim("open"), 6, 0, default_ga(ArmSim("open"), trials=1,
                        max_generations=5), block_size=3, checkpoints=folder)  # fmt: skip
    (folder / "block-000001.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="block-000001.pt is corrupt"):
        explore_sharded(sim, 6, seed=0, ga=ga, block_size=3, checkpoints=folder, progress=False)
    # a block file of another run under this run's name
    other = BlockCheckpoints(tmp_path / "other", {"seed": 5}, World())
    other.save(0, {})
    (tmp_path / "other" / "block-000000.pt").replace(folder / "block-000000.pt")
    (folder / "block-000001.pt").unlink()
    with pytest.raises(CheckpointError, match="other settings"):
        explore_sharded(sim, 6, seed=0, ga=ga, block_size=3, checkpoints=folder, progress=False)


def test_script_refuses_a_mismatched_resume(single_run, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(single_run, folder)
    done = _explore(folder, "--resume", str(folder), "--seed", "1", check=False)
    assert done.returncode != 0 and "--seed 1 (the run used 0)" in done.stderr
    (folder / "args.json").unlink()  # a run folder without its settings: the manifest decides
    done = _explore(folder, "--resume", str(folder), "--seed", "1", check=False)
    assert done.returncode != 0 and "seed: checkpoint 0, this run 1" in done.stderr
    done = _explore(tmp_path, "--resume", str(tmp_path / "nothing"), check=False)
    assert done.returncode != 0 and "no exploration run there" in done.stderr
