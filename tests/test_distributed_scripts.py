"""The training scripts under torchrun (2 gloo processes on this machine) and resumed:
the same trials as one process, every rank's work in one table, a killed table finished
without redoing its rows."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2"]


def _run(*argv, torchrun=False, check=True, timeout=200):
    """The script, in a session of its own; past ``timeout`` (under pytest-timeout's 240 s)
    every process of it is made to print where it hangs (faulthandler on SIGABRT), and the
    test fails with those tracebacks."""
    launcher = TORCHRUN if torchrun else [sys.executable]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}
    process = subprocess.Popen(
        [*launcher, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGABRT)
        try:
            stdout, stderr = process.communicate(timeout=20)
        finally:
            os.killpg(process.pid, signal.SIGKILL)
        pytest.fail(f"{argv[0]} hung for {timeout} s; its processes' stacks:\n{stderr[-6000:]}")
    done = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
    if check:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def _summary(path: Path) -> dict:
    return json.loads(path.read_text())


def test_evaluator_control_under_torchrun_judges_the_single_process_trials(tmp_path):
    common = ["train/evaluator_control.py", "--quick", "--critic", "td-rbf"]
    for name, torchrun in (("one", False), ("two", True)):
        _run(*common, "--logdir", str(tmp_path / name), "--summary-json",
             str(tmp_path / f"{name}.json"), "--save-trajectories",
             str(tmp_path / f"{name}.pt"), torchrun=torchrun)  # fmt: skip
    one, two = _summary(tmp_path / "one.json"), _summary(tmp_path / "two.json")
    assert one["world_size"] == 1 and two["world_size"] == 2
    assert two["trials"] == one["trials"] and two["td_epochs"] == one["td_epochs"]
    a = torch.load(tmp_path / "one.pt", weights_only=True)
    b = torch.load(tmp_path / "two.pt", weights_only=True)
    assert torch.equal(a["q"][:, 0], b["q"][:, 0])  # the same starts, in trial order
    # one process explores its starts as one block, two ranks share blocks of 100
    da = torch.load(tmp_path / "one" / "exploration.pt", weights_only=True)
    db = torch.load(tmp_path / "two" / "exploration.pt", weights_only=True)
    assert da["provenance"]["block_size"] == da["starts"].shape[0] == db["starts"].shape[0]
    assert db["provenance"]["block_size"] == 100 and db["provenance"]["world_size"] == 2


def test_adhdp_under_torchrun_learns_on_both_ranks(tmp_path):
    _run("train/adhdp.py", "--quick", "--logdir", str(tmp_path / "run"), "--summary-json",
         str(tmp_path / "s.json"), torchrun=True)  # fmt: skip
    summary = _summary(tmp_path / "s.json")
    assert summary["world_size"] == 2 and summary["train_steps"] >= 2000
    assert (tmp_path / "run" / "adhdp.pt").exists()


def test_compare_resumes_only_the_missing_rows_and_refuses_other_settings(tmp_path):
    run = tmp_path / "run"
    argv = ["train/compare.py", "--quick", "--controllers", "global-rbf,evaluator-exact"]
    _run(*argv, "--logdir", str(run), torchrun=True)
    rows = run / "rows"
    kept = (rows / "block-000000.pt").read_bytes()
    (rows / "block-000001.pt").unlink()  # as if killed while the second row ran
    _run(*argv, "--resume", str(run), "--summary-json", str(tmp_path / "s.json"))
    document = _summary(tmp_path / "s.json")
    assert [r["controller"] for r in document["rows"]] == ["global-rbf", "evaluator-exact"]
    assert (rows / "block-000000.pt").read_bytes() == kept  # not run again
    assert document["rows"][1]["success_rate"] > 0.5  # the exact evaluator reaches the goal
    done = _run(*argv, "--resume", str(run), "--seed", "1", check=False)
    assert done.returncode != 0 and "--seed 1 (the run used 0)" in done.stderr


def test_explore_resumes_from_its_run_folder_alone_with_the_runs_settings(tmp_path):
    run = tmp_path / "run"
    argv = ["train/explore.py", "--starts", "8", "--block-size", "4", "--trials", "1",
            "--max-generations", "10", "--consistency-starts", "0", "--pictures", "0"]  # fmt: skip
    _run(*argv, "--logdir", str(run), "--summary-json", str(tmp_path / "a.json"))
    (run / "checkpoints" / "block-000001.pt").unlink()  # as if killed in the second block
    # what a user types after a crash: the folder alone, its settings from the run
    _run("train/explore.py", "--resume", str(run), "--summary-json", str(tmp_path / "b.json"))
    a, b = _summary(tmp_path / "a.json"), _summary(tmp_path / "b.json")
    assert b["starts"] == 8 and b["explored_starts"] == 4  # the missing block only
    assert b["reached_fraction"] == a["reached_fraction"]  # the same dataset
    done = _run("train/explore.py", "--resume", str(run), "--starts", "12", check=False)
    assert done.returncode != 0 and "--starts 12 (the run used 8)" in done.stderr


def test_map_sweep_gives_one_row_per_map(tmp_path):
    walled = tmp_path / "pocket.txt"
    walled.write_text(
        "\n".join(
            "".join("#" if (c == 5 and 12 <= r <= 16) or (r == 16 and 5 <= c <= 9) else
                    "G" if (r, c) == (14, 7) else "." for c in range(20))
            for r in range(20)
        ) + "\n"
    )  # fmt: skip
    _run("train/sweep.py", "--quick", "--critic", "exact", "--maps", f"wall,{walled}",
         "--logdir", str(tmp_path / "run"), "--summary-json", str(tmp_path / "s.json"),
         torchrun=True)  # fmt: skip
    document = _summary(tmp_path / "s.json")
    assert [r["map"] for r in document["rows"]] == ["wall", str(walled)]
    assert document["world_size"] == 2 and document["maps"] == 2
    assert all(r["success_rate"] > 0.5 for r in document["rows"])
    assert "| wall |" in (tmp_path / "run" / "sweep.md").read_text()
    bad = tmp_path / "bad.txt"
    bad.write_text("..x\n")
    done = _run("train/sweep.py", "--maps", str(bad), check=False)
    assert done.returncode != 0 and "bad.txt" in done.stderr


def test_adhdp_killed_after_a_checkpoint_resumes_to_the_uninterrupted_result(tmp_path):
    argv = ["train/adhdp.py", "--quick", "--checkpoint-every", "1", "--trials", "8"]
    _run(*argv, "--logdir", str(tmp_path / "whole"))
    killed = tmp_path / "killed"
    # the same thread count as the other runs: a float sum's order, hence its last bit,
    # depends on it
    proc = subprocess.Popen(
        [sys.executable, *argv, "--logdir", str(killed)], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    checkpoint = killed / "checkpoints" / "rank-000000.pt"
    while not checkpoint.exists():
        assert proc.poll() is None, "the run ended before its first checkpoint"
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "summary.json").exists()
    done = _run(*argv, "--resume", str(killed), "--form", "paper", check=False)
    assert done.returncode != 0 and "--form paper (the run used stable)" in done.stderr
    _run(*argv, "--resume", str(killed))
    a = torch.load(tmp_path / "whole" / "adhdp.pt", weights_only=False)
    b = torch.load(killed / "adhdp.pt", weights_only=False)
    for part in ("actor", "critic"):  # the same networks, bit for bit
        for key, value in a[part].items():
            assert torch.equal(value, b[part][key]), (part, key)
    whole, resumed = (
        _summary(tmp_path / "whole" / "summary.json"),
        _summary(killed / "summary.json"),
    )
    assert resumed["train_steps"] == whole["train_steps"]
    assert resumed["success_rate"] == whole["success_rate"]
