"""What every training script shares: argument parsing from a dataclass, seeding,
device selection, the TensorBoard writer with the hyper-parameters logged first, and the
final summary (printed, saved in the run folder, optionally written as JSON).

Under ``torchrun`` (a :class:`~torchfuzzy.distributed.World` of several ranks) rank 0 makes
the run folder and writes the logs; :func:`start_run` gives every rank the same folder and
the other ranks a writer that discards what it is given, so a script logs without asking
which rank it is."""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import hashlib
import json
import math
import multiprocessing
import os
import re
import runpy
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import torch

try:
    from torch.utils.tensorboard import SummaryWriter
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "experiment_tools.experiment (the training scripts' runs) needs tensorboard: "
        "pip install 'torchfuzzy-control[train]'"
    ) from err

from experiment_tools.threads import set_threads
from torchfuzzy._validation import (  # option: shared with the libraries' configs
    _annotation,
    check_interval,
    check_options,
    option,
)
from torchfuzzy.distributed import (
    BlockCheckpoints,
    WorkQueue,
    World,
    atomic_write,
    single_process_env,
)


def options_of(config: type) -> type:
    """A script's options made from a library config dataclass: the same fields, defaults,
    help and checks (its :func:`option` metadata), as a mixin an ``Args`` dataclass extends,
    so that a script does not restate them.  (Not the config itself: configs are frozen,
    and a script's ``Args`` is not — ``--quick`` and ``--resume`` change it.)"""
    return dataclasses.make_dataclass(
        f"{config.__name__}Options",
        [
            (f.name, f.type, dataclasses.field(default=f.default, metadata=f.metadata))
            for f in dataclasses.fields(config)
        ],
    )


def _sizes(text: str) -> tuple[int, ...]:
    """An argparse ``type`` for ``tuple[int, ...]`` fields: ``"64,64"`` → ``(64, 64)``."""
    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes such as 64,64, got {text}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"sizes must be at least 1, got {text}")
    return sizes


_sizes.__name__ = "sizes"


def _bounded(kind: type, interval: str):
    """An argparse ``type`` that converts with ``kind`` and refuses values outside
    ``interval`` (argparse then names the option and exits with status 2)."""

    def convert(text: str):
        value = kind(text)
        try:
            return check_interval(value, interval, "value")
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must lie in {interval.strip()}, got {text}"
            ) from None

    convert.__name__ = kind.__name__  # argparse names the type in its messages
    return convert


@dataclasses.dataclass
class RunArgs:
    """The options every training script takes (its ``Args`` extends this)."""

    quick: bool = option(False, "a CI-sized run")
    device: str = option("cpu", "torch device")
    seed: int = option(0, "random seed")
    logdir: str = option("", "TensorBoard folder")
    summary_json: str = option("", "write the final figures here")
    threads: int = option(
        0, "threads for torch, the numba kernels and BLAS (0: torch's default, one per core)",
        interval="[0, inf)",
    )  # fmt: skip

    def cap(self, **limits: int | float) -> None:
        """What ``--quick`` does: each named option at most its limit (a smaller value the
        user gave stays)."""
        for name, limit in limits.items():
            if not hasattr(self, name):
                raise AttributeError(f"{type(self).__name__} has no option {name!r}")
            setattr(self, name, min(getattr(self, name), limit))


def report_phase(name: str, what: str, seconds: float, show: bool = True) -> None:
    """One line for a finished phase of a run (``exploration: 400 paths from 400 starts
    (12.3 s)``), flushed at once, so that a run whose output goes to a file or a pipe — where
    tqdm draws no bar — still says where it is."""
    if show:
        print(f"{name}: {what} ({seconds:.1f} s)", flush=True)


def parse(args_type: type, description: str, argv: list[str] | None = None):
    """Build an ``argparse`` parser from a dataclass whose fields carry ``metadata["help"]``
    (and ``choices`` or ``interval``, see :func:`option`), parse ``argv`` (default the
    command line) and return the dataclass.  A value outside its choices or interval ends
    the script at once, before any work, with argparse's message and status 2."""
    # the script's whole docstring, laid out as written (usage lines, paragraphs)
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(args_type):
        flag = "--" + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "")
        if _annotation(f.type) == "bool":
            # --flag / --no-flag, so that a field whose default is True can be turned off
            # (and is not silently False when the flag is left out)
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_
            )
            continue
        kind = {"int": int, "float": float, "str": str, "tuple[int, ...]": _sizes}.get(
            _annotation(f.type), f.type
        )
        extra: dict[str, Any] = {}
        if "choices" in f.metadata:
            extra["choices"] = f.metadata["choices"]
        if "interval" in f.metadata:
            kind = _bounded(kind, f.metadata["interval"])
            help_ = f"{help_}, in {f.metadata['interval']}"
        shown = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else f.default
        parser.add_argument(
            flag, type=kind, default=f.default, help=f"{help_} (default: {shown})", **extra
        )
    args = args_type(**vars(parser.parse_args(argv)))
    problem = _device_problem(args.device)
    if problem:
        parser.error(problem)
    return args


def _device_problem(device: str) -> str | None:
    """Why ``device`` cannot run here (``None``: it can)."""
    try:
        torch.device(device)
    except (RuntimeError, TypeError):
        return f"--device {device!r} is not a torch device"
    if str(device).startswith("cuda"):
        if not torch.cuda.is_available():
            return "--device cuda asked for, but torch.cuda.is_available() is False"
        index = torch.device(device).index
        if index is not None and index >= torch.cuda.device_count():
            return f"--device {device}: this machine has {torch.cuda.device_count()} GPUs"
    return None


#: options a resumed run takes from the command line, never from the run folder (a run may
#: go on on another machine, with its own count of threads)
_NOT_RESUMED = ("resume", "logdir", "summary_json", "threads")


def resume_into(args, checkpoints: str, what: str) -> None:
    """``--resume RUN_DIR``: check that ``RUN_DIR`` holds a run (its ``args.json`` or its
    ``<checkpoints>/manifest.pt``), make ``RUN_DIR`` the run folder (``args.logdir``) and
    continue with the run's own settings (``RUN_DIR/args.json``, written by
    :func:`start_run`): an option left at its default takes the run's value, an option given
    with another value than the run's is refused (naming both).  Nothing without ``--resume``."""
    if not args.resume:
        return
    folder = Path(args.resume)
    # a run stopped after start_run saved its settings and before its first checkpoint (a
    # kill while the manifest was written) resumes from nothing with the run's settings
    started = (folder / checkpoints / "manifest.pt").exists() or (folder / "args.json").exists()
    if not started:
        raise SystemExit(
            f"--resume {args.resume}: no {what} run there (no settings, no checkpoints)"
        )
    if args.logdir and Path(args.logdir) != folder:
        raise SystemExit("--resume continues in its own run folder; leave out --logdir")
    args.logdir = args.resume
    saved_path = folder / "args.json"
    if not saved_path.exists():  # a run folder from before args.json: the manifest decides
        return
    saved = _read_settings(saved_path)
    conflicts = []
    for f in dataclasses.fields(args):
        if f.name in _NOT_RESUMED or f.name not in saved:
            continue
        value, theirs = getattr(args, f.name), saved[f.name]
        if isinstance(f.default, tuple) and isinstance(theirs, list):
            theirs = tuple(theirs)  # JSON keeps a tuple as a list
        if value == f.default:
            setattr(args, f.name, theirs)
        elif value != theirs:
            conflicts.append(f"--{f.name.replace('_', '-')} {value} (the run used {theirs})")
    if conflicts:
        raise SystemExit(
            f"--resume {args.resume}: these options differ from the run's: "
            + "; ".join(conflicts)
            + ". Leave them out to continue the run, or start a new run folder."
        )
    # the stored settings pass the command line's checks before any work is done
    try:
        check_options(args)
    except (TypeError, ValueError) as error:
        raise SystemExit(
            f"--resume {args.resume}: {saved_path} holds a bad setting: {error}"
        ) from None
    problem = _device_problem(args.device)
    if problem:
        raise SystemExit(f"--resume {args.resume}: {saved_path}: {problem}")


def _read_settings(path: Path) -> dict[str, Any]:
    """A run folder's ``args.json``, or a message naming it when it is torn or foreign."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise SystemExit(
            f"{path} is not a readable settings file ({error}): it was cut short or is not "
            "a run's; restore it, or start a new run folder"
        ) from None
    if not isinstance(saved, dict):
        raise SystemExit(f"{path} does not hold a run's settings (a JSON object)")
    return saved


def write_table(
    writer, logdir: Path, kind: str, table: str, figures: dict, rows: list, summary_json: str
) -> None:
    """A table script's outputs: ``<kind>.md`` and the table in TensorBoard, printed, then
    ``<kind>.json`` (the figures and every row; also at ``summary_json``) and the summary."""
    atomic_write(logdir / f"{kind}.md", table)
    writer.add_text(f"{kind}/table", table)
    print(table)
    document = json.dumps({**figures, "rows": rows}, indent=2)
    atomic_write(logdir / f"{kind}.json", document)
    if summary_json:
        atomic_write(summary_json, document)
    finish_run(writer, logdir, figures, None)


class DiscardingWriter:
    """A stand-in for :class:`SummaryWriter` on ranks other than 0: every call does nothing."""

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None


#: options that name a run (cleanrl's ``<env>__<exp>__<seed>__<time>``): the first of these
#: an ``Args`` has, before the seed and the time
LABEL_OPTIONS = ("critic", "controller", "model", "map")


def run_name(args) -> str:
    """``<label>__seed<seed>__<time>__<settings digest>``: the label is the first of
    :data:`LABEL_OPTIONS` the script has (``nnc-antq-walls__seed0__20261218-130102__3fa9c1``);
    the digest of every setting keeps two runs with different settings apart even when they
    start in the same second."""
    settings = dataclasses.asdict(args)
    label = next((str(settings[k]) for k in LABEL_OPTIONS if settings.get(k)), "run")
    label = re.sub(r"[^\w.-]+", "-", Path(label).stem if "/" in label else label)
    digest = hashlib.sha1(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()
    return f"{label}__seed{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}__{digest[:6]}"


def _new_run_folder(experiment: str, args) -> Path:
    base = Path("runs") / experiment / run_name(args)
    folder, n = base, 1
    while folder.exists():  # the same settings twice in one second: a folder each
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


#: options that name a file a run writes at its end: checked before any work
OUTPUT_OPTIONS = ("summary_json", "save_trajectories")


def check_outputs(args) -> None:
    """Every output path the run was given (:data:`OUTPUT_OPTIONS`) can be written: not a
    folder, and in a folder that exists (or can be made) and is writable — checked before
    any work, so that a run never ends after all of it with nowhere to put its result."""
    for name in OUTPUT_OPTIONS:
        value = getattr(args, name, "")
        if not value:
            continue
        path, flag = Path(value), "--" + name.replace("_", "-")
        if path.is_dir():
            raise SystemExit(f"{flag} {value} is a folder; give a file name")
        if path.exists() and not os.access(path, os.W_OK):
            raise SystemExit(f"{flag} {value} cannot be written (permission denied)")
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise SystemExit(f"{flag} {value}: cannot write into {parent}")


#: the file that marks a run folder as one process's (its pid and host)
LOCK_NAME = ".lock"


def claim_folder(folder: Path) -> None:
    """Claim ``folder`` for this process (``folder/.lock`` holds its pid and host): a folder
    held by another live process on this host is refused, naming it; a lock whose owner is
    gone is taken over.  Released when the process exits."""
    import atexit
    import socket

    lock, me = folder / LOCK_NAME, f"{os.getpid()} {socket.gethostname()}"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = lock.read_text(errors="replace").strip() if lock.exists() else ""
            if owner == me:
                return  # this process's already (a second start in one process)
            if _alive(owner):
                raise SystemExit(
                    f"{folder} is in use by process {owner} (its {LOCK_NAME}); wait for that "
                    "run to end, or choose another --logdir"
                ) from None
            lock.unlink(missing_ok=True)  # its owner is gone: a killed run's
            continue
        with os.fdopen(fd, "w") as file:
            file.write(me)
        atexit.register(_release, lock, me)
        return
    raise SystemExit(f"{folder}: could not claim it ({lock} keeps reappearing)")


def _alive(owner: str) -> bool:
    """Is ``"<pid> <host>"`` a live process?  (Another host's: assumed alive.)"""
    import socket

    pid, _, host = owner.partition(" ")
    if not pid.isdigit():
        return False  # a torn or foreign lock file
    if host and host != socket.gethostname():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _release(lock: Path, me: str) -> None:
    try:
        if lock.read_text().strip() == me:
            lock.unlink()
    except OSError:
        pass


def _same_run(folder: Path, args) -> None:
    """A folder that already holds a run (its ``args.json``) takes only that run again — the
    same settings, or ``--resume``: another run's settings are refused before anything in
    the folder is touched."""
    path = folder / "args.json"
    if not path.exists() or getattr(args, "resume", ""):
        return
    saved = _read_settings(path)
    ours = json.loads(json.dumps(dataclasses.asdict(args)))  # as JSON keeps it
    ignored = {*_NOT_RESUMED, "resume"}
    differ = sorted(k for k in set(saved) | set(ours) if k not in ignored
                    and saved.get(k) != ours.get(k))  # fmt: skip
    if differ:
        shown = "; ".join(f"{k}: {saved.get(k)!r} there, {ours.get(k)!r} now" for k in differ)
        raise SystemExit(
            f"{folder} holds a run with other settings ({shown}); continue it with --resume "
            f"{folder} where the script has one, or choose another --logdir"
        )


def start_run(experiment: str, args, world: World | None = None) -> tuple[SummaryWriter, Path]:
    """Seed torch, make the run folder (``args.logdir`` or ``runs/<experiment>/<run>``) and
    its writer, hyper-parameters first.  In a world of several ranks, rank 0's folder on
    every rank and a :class:`DiscardingWriter` on the others."""
    torch.manual_seed(args.seed)
    if getattr(args, "threads", 0):
        set_threads(args.threads)
    world = world or World()
    if not world.is_main:
        return DiscardingWriter(), Path(world.broadcast(None))
    check_outputs(args)
    logdir = Path(args.logdir) if args.logdir else _new_run_folder(experiment, args)
    try:
        logdir.mkdir(parents=True, exist_ok=True)
        claim_folder(logdir)
        _same_run(logdir, args)
        # the settings, so that --resume RUN_DIR alone continues with them
        atomic_write(logdir / "args.json", json.dumps(dataclasses.asdict(args), indent=2))
    except OSError as error:
        raise SystemExit(f"cannot write the run folder {logdir}: {error.strerror}") from None
    world.broadcast(str(logdir))
    writer = SummaryWriter(str(logdir))
    table = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(args).items())
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
    return writer, logdir


def _hparams(logdir: Path) -> dict[str, Any]:
    """The run's settings (``args.json``) as TensorBoard hyper-parameters (numbers, strings
    and booleans; anything else as its text)."""
    path = logdir / "args.json"
    if not path.exists():
        return {}
    settings = json.loads(path.read_text())
    return {
        k: v if isinstance(v, (bool, int, float, str)) else str(v)
        for k, v in settings.items()
        if k not in ("logdir", "summary_json", "resume")
    }


def log_hparams(writer, logdir: Path, summary: dict[str, Any]) -> None:
    """The settings with the final figures as metrics (``final/<key>``), for TensorBoard's
    HParams dashboard; written into the run's own folder."""
    metrics = {
        f"final/{k}": float(v)
        for k, v in summary.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }
    hparams = _hparams(logdir)
    if hparams and metrics:
        writer.add_hparams(hparams, metrics, run_name=".")


def finish_run(
    writer: SummaryWriter, logdir: Path, summary: dict[str, Any], summary_json: str | None
) -> None:
    log_hparams(writer, logdir, summary)
    writer.flush()
    writer.close()
    width = max(len(k) for k in summary)
    lines = [
        f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
        for k, v in summary.items()
    ]
    text = "\n".join(lines)
    print(text)
    atomic_write(logdir / "summary.txt", text + "\n")
    atomic_write(logdir / "summary.json", json.dumps(summary, indent=2))
    if summary_json:
        atomic_write(summary_json, json.dumps(summary, indent=2))
    print(f"TensorBoard logs in {logdir}  (view with: tensorboard --logdir runs)")


@dataclasses.dataclass
class TableRun:
    """What a table script works with (:func:`start_table`)."""

    world: World
    writer: Any
    logdir: Path
    jobs: int  # rows at a time on this rank
    threads: int | None  # each row's process's threads (None: its default)
    begin: float  # time.perf_counter() at the start


def start_table(kind: str, args, what: str) -> TableRun:
    """The start of a table script (a comparison, a sweep): ``--resume`` turned into the run
    folder (:func:`resume_into`, rows under ``RUN_DIR/rows/``), the world of ``torchrun``,
    the run folder and its writer (:func:`start_run`), the rows at a time (:func:`row_jobs`)."""
    resume_into(args, "rows", what)
    begin = time.perf_counter()
    world = World.from_env(args.device)
    writer, logdir = start_run(kind, args, world)
    jobs, threads = row_jobs(args.jobs, world)
    return TableRun(world, writer, logdir, jobs, threads, begin)


def run_rows(
    world: World,
    folder: Path,
    settings: dict[str, Any],
    count: int,
    run_row: Callable[[int], dict[str, Any]],
    order: Callable[[int], float] = lambda i: 0.0,
    jobs: int = 1,
) -> list[dict[str, Any]] | None:
    """The rows ``0 … count - 1`` of a results table (a comparison, a map sweep), each made
    by ``run_row(i)`` on whichever rank of ``world`` is free (:class:`WorkQueue`, handed out
    by increasing ``order(i)``: give the longest rows the lowest; ``jobs`` rows at a time on
    each rank, for a ``run_row`` that runs a process of its own), each saved under
    ``folder`` as it finishes (:class:`BlockCheckpoints` with ``settings`` as the
    manifest), so that a resumed run makes only the missing rows.  Returns every row in
    order on rank 0 (rows of other machines are saved there too), ``None`` elsewhere."""
    if jobs < 1:
        raise ValueError(f"jobs must be positive, got {jobs}")
    finished = BlockCheckpoints(folder, settings, world)
    todo = [i for i in range(count) if not finished.path(i).exists()]
    todo = world.broadcast(sorted(todo, key=order))
    queue = WorkQueue(world, len(todo))
    mine = {}

    def work() -> None:
        for taken in queue:
            i = todo[taken]
            row = run_row(i)
            finished.save(i, row)
            mine[i] = row

    if jobs == 1:
        work()
    else:
        with ThreadPoolExecutor(jobs) as pool:
            for job in [pool.submit(work) for _ in range(jobs)]:
                job.result()  # a failed row fails the table (its message first)
    gathered = world.gather(mine)  # every rank's rows: no shared filesystem needed
    if gathered is None:
        return None
    made = {i: row for part in gathered for i, row in part.items()}
    for i, row in made.items():
        if not finished.path(i).exists():  # a row another machine made: kept here too
            finished.save(i, row)
    return [made[i] if i in made else finished.load(i) for i in range(count)]


def row_jobs(jobs: int, world: World) -> tuple[int, int | None]:
    """``--jobs`` resolved: rows run at a time on this rank (0: one per core, or one per
    rank under torchrun) and the threads each row's process gets (``None``: its default)."""
    if jobs < 0:
        raise SystemExit(f"--jobs must be >= 0, got {jobs}")
    if jobs == 0:
        jobs = 1 if world.distributed else max(1, os.cpu_count() or 1)
    if jobs == 1:
        return 1, None
    return jobs, max(1, (os.cpu_count() or 1) // jobs)


#: the modules the row server imports when it starts (what they load, and why:
#: :mod:`experiment_tools.row_server`)
ROW_IMPORTS = ["experiment_tools.row_server"]


def run_script(
    argv: list[str], summary_json: Path, name: str, threads: int | None = None
) -> dict[str, Any]:
    """Run a training script as a process of its own (without torchrun's variables: it is
    a job of its own; ``threads``: its ``OMP_NUM_THREADS``) and return the summary it wrote
    to ``summary_json``.  ``argv`` is its command line, ``[sys.executable, script, ...]``.

    Where the platform has it (POSIX), the process is forked from multiprocessing's fork
    server, which has imported :data:`ROW_IMPORTS` once; it runs the script as
    ``python script ...`` would (:func:`_script_process`).  Elsewhere, a new interpreter."""
    env = single_process_env()
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    if argv[0] == sys.executable and "forkserver" in multiprocessing.get_all_start_methods():
        status, stderr = _run_forked(argv[1:], env)
    else:
        done = subprocess.run(argv, capture_output=True, text=True, env=env)
        status, stderr = done.returncode, done.stderr
    if status != 0:
        raise SystemExit(f"{name} failed (status {status}):\n{stderr[-3000:]}")
    return json.loads(Path(summary_json).read_text())


def _run_forked(args: list[str], env: dict[str, str]) -> tuple[int, str]:
    """``python *args`` in a process forked from the row server: its exit status (negative:
    the signal that ended it, as :mod:`subprocess` has it) and its stderr."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(ROW_IMPORTS)  # read when the server starts (the first row)
    descriptor, stderr_path = tempfile.mkstemp(prefix="row-", suffix=".stderr")
    os.close(descriptor)
    try:
        process = context.Process(
            target=_script_process, args=(args, env, os.getcwd(), stderr_path), name=args[0]
        )
        process.start()
        process.join()
        return process.exitcode, Path(stderr_path).read_text(errors="replace")
    finally:
        os.unlink(stderr_path)


def _script_process(args: list[str], env: dict[str, str], cwd: str, stderr_path: str) -> None:
    """The body of a row's process: the script ``args[0]`` run as ``python *args`` runs it.

    The server imported torch with its own environment, so what a new interpreter would
    take from ``env`` at start is set here: the environment itself, ``OMP_NUM_THREADS``
    as the thread count (:func:`set_threads`: OpenMP read the variable when torch loaded),
    ``sys.argv`` and the script's folder first on ``sys.path``.  Stdout is discarded and
    stderr goes to ``stderr_path``; the exit handlers run at the end, as the interpreter's
    would (multiprocessing's children skip them: a run folder's lock is released by one).
    A ``SystemExit`` gives the status, any other exception status 1 and its traceback."""
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    with open(os.devnull, "w") as null, open(stderr_path, "w") as stderr:
        os.dup2(null.fileno(), sys.stdout.fileno())
        os.dup2(stderr.fileno(), sys.stderr.fileno())
    if "OMP_NUM_THREADS" in env:
        set_threads(int(env["OMP_NUM_THREADS"]))
    script = args[0]
    sys.argv = list(args)
    sys.path.insert(0, str(Path(script).resolve().parent))
    try:
        runpy.run_path(script, run_name="__main__")
    finally:
        atexit._run_exitfuncs()


def run_main(main: Callable[[], None]) -> None:
    """Run a script's ``main``; a refused checkpoint (another run's settings, a corrupt
    file) or refused input (:class:`~torchfuzzy._validation.InputError`: a dataset with a
    NaN row, a tampered file) ends it with its message and status 1 instead of a
    traceback."""
    from torchfuzzy._validation import InputError
    from torchfuzzy.distributed import CheckpointError

    try:
        main()
    except (CheckpointError, InputError) as error:
        raise SystemExit(f"error: {error}") from None


def log_rows(
    writer,
    kind: str,
    rows: list[dict[str, Any]],
    columns: tuple[str, ...],
    names: list[str] | None = None,
) -> None:
    """A table's finite numeric cells as TensorBoard scalars: ``<kind>/<column>/<name>`` at
    step ``i`` for row ``i`` (``<kind>/<column>`` without ``names``)."""
    for i, row in enumerate(rows):
        for key in columns:
            value = row.get(key)
            if isinstance(value, (int, float)) and math.isfinite(value):
                tag = f"{kind}/{key}" if names is None else f"{kind}/{key}/{names[i]}"
                writer.add_scalar(tag, value, i)


def finish_table(
    writer,
    logdir: Path,
    kind: str,
    rows: list[dict[str, Any]],
    name: str,
    columns: tuple[str, ...],
    figures: dict,
    summary_json: str,
    tag_rows: bool = True,
) -> str:
    """The end of a table script: the rows' numbers to TensorBoard (:func:`log_rows`, each
    tagged by its ``name`` key with ``tag_rows``), the markdown table (:func:`markdown_table`)
    and every output of :func:`write_table`.  Returns the table."""
    log_rows(writer, kind, rows, columns, [row[name] for row in rows] if tag_rows else None)
    table = markdown_table(rows, name, columns)
    write_table(writer, logdir, kind, table, figures, rows, summary_json)
    return table


def markdown_table(rows: list[dict[str, Any]], name: str, columns: tuple[str, ...]) -> str:
    """Rows as a markdown table: the ``name`` key first, then ``columns`` (``—`` for a
    missing or NaN value, three significant digits)."""

    def cell(value) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "—"
        if isinstance(value, float):
            return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
        return str(value)

    lines = ["| " + " | ".join((name, *columns)) + " |", "|---" * (len(columns) + 1) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(cell(row.get(k)) for k in (name, *columns)) + " |")
    return "\n".join(lines) + "\n"
