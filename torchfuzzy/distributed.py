"""Scale-out over processes and machines with ``torch.distributed``.

The work this project scales is embarrassingly parallel (exploration over start states,
evaluation over trials and maps) or data-parallel (critic training), so the machinery is
small and uses what PyTorch ships rather than a scheduler of our own:

- :class:`World`: this process's rank and the number of processes.  ``World.from_env()``
  joins the process group that ``torchrun`` describes in the environment (gloo on CPU, nccl
  on CUDA); run without ``torchrun`` it is a world of one and nothing is initialised, so every
  script runs as before.
- :func:`block_generator`: the random stream of one *block* of work, derived from
  ``(seed, block)`` only, so that a result built block by block does not depend on how many
  ranks built it or in which order.
- :class:`BlockCheckpoints`: finished blocks saved atomically (write, then rename) under a
  run folder, with a manifest of the settings they were made with; a resumed run reloads
  them, refuses a folder made with other settings and names a corrupt file instead of
  silently redoing or dropping it.
- :class:`WorkQueue`: items of uneven cost taken one at a time by whichever rank is free.
- :class:`Progress`: one progress bar of done/total across all ranks (the ranks add to a
  counter in the process group's key-value store; rank 0 draws it).
- :func:`atomic_save`: ``torch.save`` that never leaves a half-written file under the name.
"""

from __future__ import annotations

import datetime
import math
import os
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

#: the environment variables torchrun sets for its workers: a subprocess started by a
#: worker without them runs as a process of its own (see :func:`single_process_env`)
TORCHRUN_VARIABLES = (
    "RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "GROUP_RANK", "GROUP_WORLD_SIZE",
    "ROLE_RANK", "ROLE_WORLD_SIZE", "ROLE_NAME", "MASTER_ADDR", "MASTER_PORT",
    "TORCHELASTIC_RUN_ID", "TORCHELASTIC_RESTART_COUNT", "TORCHELASTIC_MAX_RESTARTS",
    "TORCHELASTIC_USE_AGENT_STORE", "TORCHELASTIC_ERROR_FILE",
)  # fmt: skip


def single_process_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """``environ`` (default ``os.environ``) without torchrun's variables, for a subprocess
    that is a job of its own (its thread count, ``OMP_NUM_THREADS``, is kept)."""
    environ = dict(os.environ if environ is None else environ)
    return {k: v for k, v in environ.items() if k not in TORCHRUN_VARIABLES}


@dataclass(frozen=True)
class World:
    """This process's place among the processes of one job.

    Attributes:
        rank: 0 … ``size - 1``; rank 0 writes the results.
        size: the number of processes (1 without ``torchrun``).
        local_rank: the rank on this machine (picks the GPU with ``device="cuda"``).
    """

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    def rank_stream(self, seed: int, stream: torch.Generator) -> torch.Generator:
        """The random stream of what each rank draws on its own (its share of dreams, arms,
        searches): ``stream`` itself in a world of one, so that one process runs as it
        always has; rank ``r``'s own :func:`block_generator` ``(seed, r + 1)`` in a job of
        several (block 0 is left to what all ranks draw together)."""
        return block_generator(seed, self.rank + 1) if self.distributed else stream

    @classmethod
    def from_env(cls, device: str = "cpu", timeout_minutes: float = 120.0) -> World:
        """Join the job ``torchrun`` started (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
        ``MASTER_ADDR``/``MASTER_PORT`` in the environment): gloo for a CPU ``device``,
        nccl for CUDA.  Without those variables, a world of one.

        ``timeout_minutes`` bounds how long a rank waits for the others at a collective
        (a rank that finished its share waits for the slowest one there).  A rank that
        stops answering altogether (stopped, hung) is found sooner: every rank beats a
        heartbeat, and one silent for :data:`STALL_SECONDS` ends the job with a message
        naming it.
        """
        size = int(os.environ.get("WORLD_SIZE", "1"))
        if size <= 1:
            return cls()
        if "RANK" not in os.environ:
            raise RuntimeError(
                f"WORLD_SIZE is {size} but RANK is not set: start the script with torchrun "
                "(or unset WORLD_SIZE to run it as one process)"
            )
        rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        if not dist.is_initialized():
            cuda = str(device).startswith("cuda")
            if cuda:
                torch.cuda.set_device(local_rank)
            dist.init_process_group(
                "nccl" if cuda else "gloo",
                timeout=datetime.timedelta(minutes=timeout_minutes),
            )
            _Heartbeat(rank, size).start()
        return cls(rank=rank, size=size, local_rank=local_rank)

    def device(self, device: str) -> str:
        """``device`` with this rank's GPU index for a bare ``"cuda"``."""
        return f"cuda:{self.local_rank}" if device == "cuda" and self.distributed else device

    def share(self, items: Iterable) -> list:
        """This rank's share of ``items``: every ``size``-th one from ``rank``."""
        return list(items)[self.rank :: self.size]

    def gather(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` on rank 0 (in rank order); ``None`` elsewhere."""
        if not self.distributed:
            return [obj]
        out = [None] * self.size if self.is_main else None
        dist.gather_object(obj, out, dst=0)
        return out

    def all_gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj`` on every rank (in rank order)."""
        if not self.distributed:
            return [obj]
        out = [None] * self.size
        dist.all_gather_object(out, obj)
        return out

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank."""
        if not self.distributed:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def main_first(self, fn):
        """``fn()`` on rank 0, then on the others (for work that fills a cache on disk, such
        as :func:`arm_env.planning.planner.cached_plan`, done once instead of by every rank)."""
        if self.is_main:
            out = fn()
        self.barrier()
        if not self.is_main:
            out = fn()
        return out

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def close(self) -> None:
        """Tear the process group down, on every rank (collective: the ranks first wait for
        one another, so that none destroys the group while another still talks to it — a
        rank that left early, its share done, could otherwise hang the teardown)."""
        if self.distributed and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()


#: a rank not heard from for this long (seconds) is stalled — stopped (SIGSTOP), swapped
#: out, hung in a system call — and ends the job; ``TORCHFUZZY_STALL_SECONDS`` sets it
STALL_SECONDS = 120.0


class _Heartbeat(threading.Thread):
    """Each rank counts up a key of the process group's store every few seconds and watches
    the others' counts: where one has not moved for :data:`STALL_SECONDS` (measured here, so
    no clocks need agree), this rank says which and ends the job, instead of every rank
    waiting silently at the next collective for the process group's timeout.  A busy rank
    still beats (the thread needs the GIL only for microseconds); one that has left (its
    work done, or the store gone with rank 0) stops the watch."""

    def __init__(self, rank: int, size: int) -> None:
        super().__init__(daemon=True, name="torchfuzzy-heartbeat")
        self.rank, self.size = rank, size
        self.stall = float(os.environ.get("TORCHFUZZY_STALL_SECONDS", STALL_SECONDS))
        self.every = min(5.0, self.stall / 4)

    def run(self) -> None:
        import atexit
        import signal
        import socket
        import sys
        import time

        store = dist.distributed_c10d._get_default_store()
        keys = [f"torchfuzzy/heartbeat/{r}" for r in range(self.size)]
        done = [f"torchfuzzy/done/{r}" for r in range(self.size)]
        atexit.register(_mark_done, store, done[self.rank])  # a rank that ends is not stalled
        host = socket.gethostname()
        store.set(f"torchfuzzy/pid/{self.rank}", f"{os.getpid()} {host}")
        seen = {r: (None, time.monotonic()) for r in range(self.size) if r != self.rank}
        try:
            while True:
                store.add(keys[self.rank], 1)
                now = time.monotonic()
                for r, (count, since) in list(seen.items()):
                    current = int(store.add(keys[r], 0))
                    if current != count:
                        seen[r] = (current, now)
                    elif store.check([done[r]]):
                        del seen[r]
                    elif now - since > self.stall:
                        print(f"rank {self.rank}: rank {r} has not been heard from for "
                              f"{now - since:.0f} s (stopped or hung): ending the job",
                              file=sys.stderr, flush=True)  # fmt: skip
                        pid, _, where = store.get(f"torchfuzzy/pid/{r}").decode().partition(" ")
                        if where == host:  # a stopped process ignores the launcher's SIGTERM
                            os.kill(int(pid), signal.SIGKILL)
                        os._exit(1)
                time.sleep(self.every)
        except Exception:  # the store is gone: the job is ending
            return


def _mark_done(store, key: str) -> None:
    try:
        store.set(key, "1")
    except Exception:  # the store is gone already
        pass


def block_generator(seed: int, block: int, device: str | torch.device = "cpu") -> torch.Generator:
    """The random stream of block ``block`` of a run seeded ``seed``: seeded from numpy's
    ``SeedSequence([seed, block])``, so streams of different blocks (and of neighbouring
    seeds) are independent, and a block's stream is the same whichever rank draws it."""
    if seed < 0 or block < 0:
        raise ValueError(f"seed and block must be non-negative, got {seed}, {block}")
    state = np.random.SeedSequence([int(seed), int(block)]).generate_state(2, np.uint32)
    return torch.Generator(device).manual_seed(int(state[0]) << 32 | int(state[1]))


def blocks(count: int, block_size: int) -> list[range]:
    """``count`` items in consecutive blocks of ``block_size`` (the last one shorter)."""
    if count < 0 or block_size < 1:
        raise ValueError(f"need count >= 0 and block_size >= 1, got {count}, {block_size}")
    return [range(i, min(i + block_size, count)) for i in range(0, count, block_size)]


def atomic_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj, path)`` through a temporary file in the same folder and an atomic
    rename: a reader (or a resumed run after a kill) sees the old file or the whole new
    one, never a part."""
    return _atomic(path, lambda tmp: torch.save(obj, tmp))


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write text or bytes to ``path`` as :func:`atomic_save` writes (the old file or the
    whole new one, never a part)."""
    if isinstance(data, str):
        return _atomic(path, lambda tmp: tmp.write_text(data))
    return _atomic(path, lambda tmp: tmp.write_bytes(data))


def _temporary(path: Path) -> Path:
    """Where :func:`_atomic` writes ``path``'s new bytes before its rename: hidden beside
    it, named by this process."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _atomic(path: str | Path, write: Callable[[Path], Any]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class WorkQueue:
    """The indices ``0 … length - 1`` handed out one at a time over all ranks together,
    each to the first rank that asks for it: for items of very different cost, which a fixed
    :meth:`World.share` would spread unevenly.  Iterate it on every rank (collective to
    create: rank 0 names the queue in the process group's key-value store)."""

    def __init__(self, world: World, length: int) -> None:
        import uuid

        self.world, self.length, self._next = world, int(length), 0
        self._key = "torchfuzzy/queue/" + world.broadcast(uuid.uuid4().hex)
        self._lock = threading.Lock()  # threads of one rank may take from it too

    def take(self) -> int | None:
        """The next index, or ``None`` when all are taken."""
        with self._lock:
            if self.world.distributed:
                store = dist.distributed_c10d._get_default_store()
                index = int(store.add(self._key, 1)) - 1
            else:
                index, self._next = self._next, self._next + 1
        return index if index < self.length else None

    def __iter__(self):
        while (index := self.take()) is not None:
            yield index


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: corrupt, or made with other settings."""


def finished_parts(folder: str | Path, prefix: str = "block") -> list[int]:
    """The indices of the ``<prefix>-NNNNNN.pt`` files in ``folder`` (none if it does not
    exist): the parts of a run that :class:`BlockCheckpoints` has saved there."""
    found = []
    for p in Path(folder).glob(f"{prefix}-*.pt"):
        try:
            found.append(int(p.stem.split("-", 1)[1]))
        except ValueError:
            continue
    return sorted(found)


class BlockCheckpoints:
    """Finished blocks of one run, one file each (``block-000012.pt``; ``prefix`` names
    other kinds of parts, such as ``rank`` for each rank's training state) under ``folder``,
    beside ``manifest.pt`` (the settings that determine the blocks' contents).

    Opening a folder that already has a manifest checks it against ``manifest`` and raises
    :class:`CheckpointError` naming the settings that differ (another map, another seed…);
    :meth:`load` raises it naming a corrupt or foreign block file.  Only rank 0 writes the
    manifest; every rank writes its own blocks.
    """

    def __init__(
        self, folder: str | Path, manifest: dict[str, Any], world: World, prefix: str = "block"
    ) -> None:
        self.folder = Path(folder)
        self.manifest = dict(manifest)
        self.prefix = prefix
        path = self.folder / "manifest.pt"
        if path.exists():
            self._check(self._read(path), f"{path}")
        elif world.is_main:
            atomic_save(self.manifest, path)
        world.barrier()

    @staticmethod
    def _read(path: Path) -> Any:
        try:
            return torch.load(path, weights_only=True)
        except Exception as error:  # a truncated or overwritten file: say which
            raise CheckpointError(
                f"checkpoint {path} is corrupt ({type(error).__name__}: {error}); delete it "
                "to redo that part of the run"
            ) from error

    def _check(self, saved: Any, where: str) -> None:
        if not isinstance(saved, dict):
            raise CheckpointError(f"{where} is not a checkpoint manifest of this run")
        differ = _differences(saved, self.manifest)
        if differ:
            more = f"; … {len(differ) - 8} more" if len(differ) > 8 else ""
            shown = "; ".join(differ[:8]) + more
            raise CheckpointError(
                f"{where} was made with other settings ({shown}); resume with the settings it "
                "was made with, or start a new run folder"
            )

    def path(self, block: int) -> Path:
        return self.folder / f"{self.prefix}-{block:06d}.pt"

    def finished(self) -> list[int]:
        """The blocks with a saved file (temporary files of a killed write are ignored)."""
        return finished_parts(self.folder, self.prefix)

    def save(self, block: int, payload: dict[str, Any]) -> Path:
        return atomic_save(
            {"manifest": self.manifest, "block": int(block), "payload": payload}, self.path(block)
        )

    def load(self, block: int) -> dict[str, Any]:
        path = self.path(block)
        saved = self._read(path)
        if not isinstance(saved, dict) or saved.get("block") != block or "payload" not in saved:
            raise CheckpointError(f"checkpoint {path} is not block {block} of this run")
        self._check(saved.get("manifest"), f"checkpoint {path}")
        return saved["payload"]


_MISSING = object()


def _same(a: Any, b: Any) -> bool:
    """Equal settings, NaN equal to NaN (a setting that is NaN is the same setting)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return bool(a == b)


def _differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """Each setting that differs, as ``key: checkpoint X, this run Y`` — nested dicts down to
    the keys that differ, a key on one side only as ``(none)`` on the other."""
    out = []
    for key in sorted(set(saved) | set(current), key=str):
        a, b = saved.get(key, _MISSING), current.get(key, _MISSING)
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{name}.")
        elif a is _MISSING or b is _MISSING or not _same(a, b):
            shown = [("(none)" if v is _MISSING else _short(v)) for v in (a, b)]
            out.append(f"{name}: checkpoint {shown[0]}, this run {shown[1]}")
    return out


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Progress:
    """A progress bar of units done out of ``total``, summed over every rank.

    Each rank calls :meth:`advance`; in a world of several ranks the counts go to the
    process group's key-value store and a thread on rank 0 redraws the bar from it twice a
    second, so rank 0's bar moves while other ranks finish work.  The bar is drawn on rank
    0 only, and only on a terminal (``disable=None``) unless ``disable`` says otherwise.
    """

    def __init__(
        self, total: int, world: World, desc: str, initial: int = 0, disable: bool | None = None
    ) -> None:
        from tqdm import tqdm

        self.world, self.total = world, total
        self.done = initial  # units done over all ranks, as last seen here
        self.bar = tqdm(
            total=total, initial=initial, desc=desc, disable=disable if world.is_main else True
        )
        self._key = f"torchfuzzy/progress/{desc}"
        self._store = None
        self._done = threading.Event()
        self._thread = None
        if world.distributed:
            # the default group's store (TCPStore under torchrun) counts across ranks
            self._store = dist.distributed_c10d._get_default_store()
            if world.is_main:
                self._store.set(self._key, str(initial))
            world.barrier()
            if world.is_main:
                self._thread = threading.Thread(target=self._poll, daemon=True)
                self._thread.start()

    def _poll(self) -> None:
        while not self._done.wait(0.5):
            self._draw(int(self._store.add(self._key, 0)))

    def _draw(self, done: int) -> None:
        self.done = done
        self.bar.n = min(done, self.total)
        self.bar.refresh()

    def advance(self, units: int) -> None:
        if self._store is None:
            self.done += units
            self.bar.update(units)
        else:
            done = int(self._store.add(self._key, int(units)))
            if self.world.is_main:
                self._draw(done)

    def close(self) -> None:
        """Stop drawing (rank 0 draws the count of all ranks once more: call it after the
        ranks have met, for example at a gather, to show the final count)."""
        self._done.set()
        if self._thread is not None:
            self._thread.join()
        if self._store is not None and self.world.is_main:
            self._draw(int(self._store.add(self._key, 0)))
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def data_parallel(module: torch.nn.Module, world: World) -> torch.nn.Module:
    """``module`` wrapped in :class:`~torch.nn.parallel.DistributedDataParallel` in a world
    of several ranks (rank 0's parameters are broadcast to all, and gradients are averaged
    over the ranks in every backward pass through the wrapper), ``module`` itself in a world
    of one.  Buffers are not re-broadcast at every forward pass (``broadcast_buffers=False``):
    the Functions here keep no state that changes in training outside their parameters, and
    a forward pass through the wrapper is then no collective, so ranks may evaluate as often
    as they like between steps."""
    if not world.distributed:
        return module
    from torch.nn.parallel import DistributedDataParallel

    device = next(module.parameters()).device
    ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(module, device_ids=ids, broadcast_buffers=False)


def shard_rows(rows: torch.Tensor, world: World) -> torch.Tensor:
    """This rank's share of a minibatch's row indices (every rank keeps all of a minibatch
    smaller than the world, so that none has an empty loss)."""
    if not world.distributed or rows.numel() < world.size:
        return rows
    return rows[world.rank :: world.size]
