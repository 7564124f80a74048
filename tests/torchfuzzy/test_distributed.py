"""Data-parallel training with DistributedDataParallel over 2 gloo processes spawned here:
the TD critic and ADHDP take the steps a single process takes on the ranks' data together,
and the ranks' copies stay equal."""

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from torchfuzzy import MLP
from torchfuzzy.control import ADHDP, Paths, Transitions
from torchfuzzy.control.td import TDCritic
from torchfuzzy.distributed import (
    Progress,
    World,
    atomic_save,
    blocks,
    shard_rows,
    single_process_env,
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _chain(n_paths=8, length=6):
    """Paths of a 1-d chain walking right to a goal at x = 1."""
    g = torch.Generator().manual_seed(3)
    start = torch.rand(n_paths, 1, generator=g, dtype=torch.float64) * 0.3
    xs = start + torch.arange(length + 1, dtype=torch.float64) * 0.12
    state, nxt = xs[:, :-1].reshape(-1, 1), xs[:, 1:].reshape(-1, 1)
    terminated = torch.zeros(n_paths, length, dtype=torch.bool)
    terminated[:, -1] = True
    t = Transitions(
        state=state, action=nxt - state, reward=torch.zeros(n_paths * length,
        dtype=torch.float64), next_state=nxt, terminated=terminated.reshape(-1),
        truncated=torch.zeros(n_paths * length, dtype=torch.bool),
        alive=torch.ones(n_paths * length, dtype=torch.bool),
    )  # fmt: skip
    return t, torch.arange(n_paths).repeat_interleave(length)


def _td_critic(world):
    torch.manual_seed(world.rank)  # different initial weights: DDP must broadcast rank 0's
    return TDCritic(MLP(1, (8,), 1, dtype=torch.float64), batch_size=16, world=world)


def _adhdp(world, generator=None):
    torch.manual_seed(world.rank)
    actor = MLP(1, (8,), 1, dtype=torch.float64)
    critic = MLP(2, (8,), 1, dtype=torch.float64)
    return ADHDP(actor, critic, 0.1, form="paper", world=world, generator=generator)


def _steps(n=3):
    g = torch.Generator().manual_seed(7)
    out = []
    for _ in range(n):  # (state, action, reward, next_state, terminated) of 8 plants
        s = torch.rand(8, 1, generator=g, dtype=torch.float64)
        a = (torch.rand(8, 1, generator=g, dtype=torch.float64) - 0.5) * 0.2
        out.append((s, a, torch.rand(8, generator=g, dtype=torch.float64), s + a,
                    torch.rand(8, generator=g) < 0.2))  # fmt: skip
    return out


def _worker(rank, size, port, folder):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(size), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))  # fmt: skip
    torch.set_num_threads(1)
    world = World.from_env()
    critic = _td_critic(world)
    critic.fit(Paths(*_chain()), epochs=3, generator=torch.Generator().manual_seed(0))
    adhdp = _adhdp(world)
    for s, a, r, s2, t in _steps():  # each rank learns from its own half of the plants
        half = slice(4 * rank, 4 * rank + 4)
        adhdp.learn(s[half], a[half], r[half], s2[half], t[half])
    # the stable form: rank 1's plants "finish" after one step and it pads the other two
    stable = ADHDP(MLP(1, (8,), 1, dtype=torch.float64), MLP(2, (8,), 1, dtype=torch.float64),
                   0.1, batch_size=4, policy_delay=1, world=world,
                   generator=torch.Generator().manual_seed(rank))  # fmt: skip
    steps = _steps()
    for s, a, r, s2, t in steps[: 3 if rank == 0 else 1]:
        stable.learn(s, a, r, s2, t)
    stable.pad(0 if rank == 0 else 2)
    state = {"td": critic.state_dict(), "adhdp": adhdp.state_dict(), "stable": stable.state_dict()}
    bar = Progress(10, world, "test", initial=1, disable=True)
    bar.advance(3 + rank)  # 1 + 3 + 4 of 10 over both ranks
    world.barrier()
    bar.close()
    state["progress"] = torch.tensor(bar.done)
    atomic_save(state, f"{folder}/rank{rank}.pt")
    world.close()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ddp")
    mp.spawn(_worker, args=(2, _free_port(), str(folder)), nprocs=2, join=True)
    return [torch.load(folder / f"rank{r}.pt", weights_only=True) for r in range(2)]


def _close(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], msg=k)


def test_the_progress_counts_every_ranks_work_on_rank_0(two_ranks):
    assert int(two_ranks[0]["progress"]) == 8


def test_the_paper_form_pads_with_its_last_transitions_only():
    with pytest.raises(ValueError, match="learn first"):
        _adhdp(World()).pad(1)
    with pytest.raises(ValueError, match="non-negative"):
        _adhdp(World()).pad(-1)


def test_ranks_keep_equal_copies(two_ranks):
    for part in ("td", "adhdp", "stable"):  # ("stable": one rank padded its steps)
        for k, v in two_ranks[0][part].items():
            assert torch.equal(v, two_ranks[1][part][k]), (part, k)


def test_data_parallel_td_critic_takes_the_single_process_steps(two_ranks):
    critic = _td_critic(World())
    critic.fit(Paths(*_chain()), epochs=3, generator=torch.Generator().manual_seed(0))
    # the same minibatches, each split between the ranks: the averaged gradient is the
    # whole minibatch's (equal halves), so the parameters match one process
    _close(two_ranks[0]["td"], critic.state_dict())


def test_data_parallel_adhdp_learns_from_every_ranks_plants(two_ranks):
    adhdp = _adhdp(World())
    for s, a, r, s2, t in _steps():  # one process with all 8 plants
        adhdp.learn(s, a, r, s2, t)
    _close(two_ranks[0]["adhdp"], adhdp.state_dict())


def test_shards_and_blocks():
    rows = torch.arange(10)
    assert shard_rows(rows, World(1, 2)).tolist() == [1, 3, 5, 7, 9]
    assert shard_rows(rows[:1], World(1, 2)).tolist() == [0]  # never an empty share
    assert shard_rows(rows, World()).tolist() == rows.tolist()
    assert [len(b) for b in blocks(10, 4)] == [4, 4, 2]
    assert World(1, 3).share(range(7)) == [1, 4]
    with pytest.raises(ValueError, match="block_size"):
        blocks(3, 0)


def test_a_world_without_torchrun_is_one_process_and_a_half_set_one_is_refused(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert World.from_env() == World()
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("RANK", raising=False)
    with pytest.raises(RuntimeError, match="start the script with torchrun"):
        World.from_env()


def test_single_process_env_drops_torchruns_variables_only():
    env = single_process_env(
        {"RANK": "1", "WORLD_SIZE": "2", "MASTER_PORT": "1", "OMP_NUM_THREADS": "1"}
    )
    assert env == {"OMP_NUM_THREADS": "1"}


STALLED = """
import os, signal
from torchfuzzy.distributed import World
world = World.from_env()
world.barrier()
if world.rank == 1:
    os.kill(os.getpid(), signal.SIGSTOP)  # stopped: alive, silent
world.barrier()  # rank 0 would wait here for the process group's timeout
"""


def test_a_stalled_rank_ends_the_job_with_a_message(tmp_path):
    import subprocess
    import sys
    import time
    from pathlib import Path

    script = tmp_path / "stalled.py"
    script.write_text(STALLED)
    root = Path(__file__).resolve().parents[2]
    env = {**single_process_env(), "TORCHFUZZY_STALL_SECONDS": "4", "PYTHONPATH": str(root)}
    begin = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
         "--master-port", str(_free_port()), str(script)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert done.returncode != 0
    assert "rank 0: rank 1 has not been heard from" in done.stderr
    assert time.monotonic() - begin < 60  # the stall's 4 s and the teardown, not 120 minutes
