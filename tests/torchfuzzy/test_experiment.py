import re
import sys
from dataclasses import dataclass, field

import pytest
import torch

from experiment_tools.experiment import RunArgs, finish_run, option, parse, start_run


@dataclass
class _Args:
    device: str = field(default="cpu", metadata={"help": "torch device"})
    quick: bool = field(default=False, metadata={"help": "off unless asked"})
    check: bool = field(default=True, metadata={"help": "on unless turned off"})
    count: int = field(default=3, metadata={"help": "a number"})


def test_parse_keeps_boolean_defaults_and_can_turn_them_off(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["x"])
    args = parse(_Args, "test")
    assert args.quick is False and args.check is True and args.count == 3
    monkeypatch.setattr(sys, "argv", ["x", "--quick", "--no-check", "--count", "5"])
    args = parse(_Args, "test")
    assert args.quick is True and args.check is False and args.count == 5


@dataclass
class _RunArgs(RunArgs):
    critic: str = option("exact", "a critic")
    rate: float = option(0.1, "a rate")


def test_runs_of_other_settings_get_their_own_cleanrl_style_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    folders = []
    for rate in (0.1, 0.2, 0.2):  # the last: the same settings again, in the same second
        writer, logdir = start_run("exp", _RunArgs(critic="td-rbf", rate=rate))
        writer.close()
        folders.append(logdir)
    assert len(set(folders)) == 3
    assert all(
        re.fullmatch(r"td-rbf__seed0__\d{8}-\d{6}__[0-9a-f]{6}(-\d)?", f.name) for f in folders
    )
    assert folders[0].name.split("__")[-1] != folders[1].name.split("__")[-1]  # the digest
    assert (tmp_path / folders[0]).parent == tmp_path / "runs" / "exp"


def test_finish_run_logs_the_settings_with_the_final_figures(tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    monkeypatch.chdir(tmp_path)
    writer, logdir = start_run("exp", _RunArgs(rate=0.3))
    finish_run(writer, logdir, {"success_rate": 0.75, "label": "x", "bad": float("nan")}, None)
    events = EventAccumulator(str(logdir))
    events.Reload()
    assert "_hparams_/experiment" in events.summary_metadata
    assert events.Scalars("final/success_rate")[0].value == 0.75
    assert "final/bad" not in events.Tags()["scalars"]  # NaN is no metric
    plugin = events.summary_metadata["_hparams_/session_start_info"].plugin_data.content
    assert b"rate" in plugin and b"critic" in plugin


def test_scripts_make_openmp_wait_without_spinning_before_torch_loads():
    import ast
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for script in sorted([*root.glob("train/*.py"), *root.glob("benchmarks/*.py")]):
        body = ast.parse(script.read_text()).body
        imports = [n for n in body if isinstance(n, ast.Import)
                   or isinstance(n, ast.ImportFrom) and n.module != "__future__"]  # fmt: skip
        first = imports[0]
        first_name = first.names[0].name if isinstance(first, ast.Import) else None
        assert first_name == "experiment_tools.threads", (
            f"{script.name} must import experiment_tools.threads before anything else"
        )
    code = (
        "import experiment_tools.threads as t, os; "
        "print(os.environ['OMP_WAIT_POLICY'], t.TORCH_FIRST)"
    )
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}

    def run(env):
        done = subprocess.run([sys.executable, "-c", code], env=env, cwd=root,
                              capture_output=True, text=True, check=True)  # fmt: skip
        return done.stdout.split()

    assert run(env) == ["PASSIVE", "False"]
    assert run({**env, "OMP_WAIT_POLICY": "ACTIVE"}) == ["ACTIVE", "False"]  # a user's choice stays


def test_set_threads_sets_torchs_threads_and_refuses_nonsense():
    from experiment_tools.threads import set_threads

    before = torch.get_num_threads()
    try:
        set_threads(1)
        assert torch.get_num_threads() == 1
        from torchfuzzy._numba import threads

        assert threads() == 1  # the numba kernels follow torch
    finally:
        torch.set_num_threads(before)
    for bad in (0, -2, 1.5):
        with pytest.raises(ValueError, match="threads"):
            set_threads(bad)


_ROW = """
import atexit, json, os, sys
import torch
summary, mark = sys.argv[1:]
atexit.register(lambda: open(mark, "w").write("exit handlers ran"))
print("a line to stdout")
with open(summary, "w") as file:
    json.dump({"name": __name__, "argv": sys.argv, "path0": sys.path[0], "cwd": os.getcwd(),
               "threads": torch.get_num_threads(), "omp": os.environ.get("OMP_NUM_THREADS"),
               "rank": os.environ.get("RANK"), "pid": os.getpid()}, file)
"""


def test_a_row_runs_as_python_would_run_its_script(tmp_path, monkeypatch):
    """run_script forks a table's row from a server that imported torch: the script still
    sees its own command line, folder, environment and thread count, and its exit
    handlers run."""
    import os

    from experiment_tools.experiment import run_script

    script = tmp_path / "scripts" / "row.py"
    script.parent.mkdir()
    script.write_text(_ROW)
    monkeypatch.setenv("RANK", "3")  # torchrun's variables are not a row's
    monkeypatch.chdir(tmp_path)
    args = [str(script), str(tmp_path / "summary.json"), str(tmp_path / "mark")]
    summary = run_script([sys.executable, *args], tmp_path / "summary.json", "row", threads=1)
    assert summary["name"] == "__main__" and summary["argv"] == args
    assert summary["path0"] == str(script.parent.resolve()) and summary["cwd"] == str(tmp_path)
    assert summary["threads"] == 1 and summary["omp"] == "1" and summary["rank"] is None
    assert summary["pid"] != os.getpid()
    assert (tmp_path / "mark").read_text() == "exit handlers ran"


def test_a_failed_row_fails_with_its_message_or_traceback(tmp_path):
    from experiment_tools.experiment import run_script

    refused, crashed = tmp_path / "refused.py", tmp_path / "crashed.py"
    refused.write_text("raise SystemExit('error: no map named moon')")
    crashed.write_text("import sys\nprint('on the way', file=sys.stderr)\n1 / 0")
    with pytest.raises(SystemExit, match=r"moon failed \(status 1\):\nerror: no map named moon"):
        run_script([sys.executable, str(refused)], tmp_path / "none.json", "moon")
    with pytest.raises(SystemExit, match=r"(?s)status 1.*on the way.*ZeroDivisionError"):
        run_script([sys.executable, str(crashed)], tmp_path / "none.json", "crash")


def test_a_scripts_critic_options_are_the_configs_own(monkeypatch, tmp_path):
    """evaluator_control's command line is built from ArmCriticConfig (options_of): the same
    defaults and checks; the config refuses what the command line refuses; a tuple option
    survives args.json and --resume."""
    import dataclasses
    import json

    from arm_env.control.critics import ArmCriticConfig
    from experiment_tools.experiment import options_of, resume_into

    options = options_of(ArmCriticConfig)
    config_fields = {f.name: f for f in dataclasses.fields(ArmCriticConfig)}
    assert {f.name: f.default for f in dataclasses.fields(options)} == {
        name: f.default for name, f in config_fields.items()
    }

    @dataclass
    class Args(RunArgs, options):
        resume: str = option("", "a run folder")

    monkeypatch.setattr(sys, "argv", ["x", "--hidden", "32,16", "--gamma", "0.9"])
    args = parse(Args, "test")
    assert args.hidden == (32, 16) and args.gamma == 0.9
    monkeypatch.setattr(sys, "argv", ["x", "--gamma", "1.5"])
    with pytest.raises(SystemExit):
        parse(Args, "test")
    for bad, message in (
        ({"gamma": 1.5}, r"gamma must lie in \(0, 1\]"),
        ({"critic": "nnx"}, "unknown critic 'nnx'"),
        ({"hidden": (64, 0)}, "hidden"),
        ({"dream": 2.5}, "dream must be int"),
        ({"check": 1}, "check must be bool"),
    ):
        with pytest.raises((TypeError, ValueError), match=message):
            ArmCriticConfig(**bad)
    run = tmp_path / "run"
    (run / "blocks").mkdir(parents=True)
    (run / "blocks" / "manifest.pt").write_bytes(b"")
    (run / "args.json").write_text(json.dumps(dataclasses.asdict(Args(hidden=(32, 16)))))
    resumed = Args(resume=str(run), hidden=(32, 16))
    resume_into(resumed, "blocks", "test")  # the stored list is the same tuple: no conflict
    assert resumed.hidden == (32, 16)


@dataclass
class _ResumableArgs(RunArgs):
    backend: str = option("auto", "a choice", choices=("auto", "eager"))
    count: int = option(4, "a count", interval="[1, inf)")
    resume: str = option("", "a run folder")


def _finished_run(tmp_path, monkeypatch):
    import json

    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    writer, logdir = start_run("exp", _ResumableArgs(logdir=str(run)))
    writer.close()
    (run / "blocks").mkdir()
    (run / "blocks" / "manifest.pt").write_bytes(b"")
    return run, json.loads((run / "args.json").read_text())


def test_resume_checks_the_stored_settings_and_names_a_torn_file(tmp_path, monkeypatch):
    import json

    from experiment_tools.experiment import resume_into

    run, saved = _finished_run(tmp_path, monkeypatch)
    for bad, message in (
        ({"backend": "bogus"}, "unknown backend 'bogus'"),
        ({"count": -3}, r"count must lie in \[1, inf\)"),
        ({"device": "cuda:7"}, "cuda"),
        ({"count": "four"}, "count must be int"),
    ):
        (run / "args.json").write_text(json.dumps({**saved, **bad}))
        with pytest.raises(SystemExit, match=message):
            resume_into(_ResumableArgs(resume=str(run)), "blocks", "test")
    (run / "args.json").write_text(json.dumps(saved)[:40])  # a write cut short
    with pytest.raises(SystemExit, match=r"args.json is not a readable settings file"):
        resume_into(_ResumableArgs(resume=str(run)), "blocks", "test")


def test_a_refused_run_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    run, _ = _finished_run(tmp_path, monkeypatch)
    before = (run / "args.json").read_text()
    events = sorted(p.name for p in run.iterdir())
    with pytest.raises(SystemExit, match=r"holds a run with other settings \(seed: 0 there, 1 now"):
        start_run("exp", _ResumableArgs(logdir=str(run), seed=1))
    assert (run / "args.json").read_text() == before
    assert sorted(p.name for p in run.iterdir()) == events  # no new event file either
    writer, _ = start_run("exp", _ResumableArgs(logdir=str(run)))  # the same run again: fine
    writer.close()


def test_a_second_run_in_a_held_folder_is_refused_naming_the_owner(tmp_path, monkeypatch):
    import os
    import socket
    import subprocess

    from experiment_tools.experiment import claim_folder

    monkeypatch.chdir(tmp_path)
    held = tmp_path / "held"
    held.mkdir()
    owner = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; "
         "from experiment_tools.experiment import claim_folder; "
         f"claim_folder(Path({str(held)!r})); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True, cwd=os.getcwd(),
        env={**os.environ, "PYTHONPATH": str(__import__("pathlib").Path(__file__).parents[2])},
    )  # fmt: skip
    try:
        assert owner.stdout.readline().strip() == "held"
        with pytest.raises(SystemExit, match=rf"in use by process {owner.pid} "):
            start_run("exp", _ResumableArgs(logdir=str(held)))
    finally:
        owner.kill()
        owner.wait()
    # its owner gone, the lock is stale: taken over
    assert (held / ".lock").read_text().startswith(str(owner.pid))
    writer, _ = start_run("exp", _ResumableArgs(logdir=str(held)))
    writer.close()
    assert (held / ".lock").read_text() == f"{os.getpid()} {socket.gethostname()}"
    claim_folder(held)  # this process's own claim again: no refusal


def test_outputs_are_checked_before_any_work_and_writes_are_atomic(tmp_path, monkeypatch):
    import os

    from torchfuzzy.distributed import atomic_write

    monkeypatch.chdir(tmp_path)
    (tmp_path / "folder").mkdir()
    (tmp_path / "a_file").write_text("x")
    for bad, message in (
        (str(tmp_path / "folder"), "is a folder"),
        (str(tmp_path / "a_file" / "s.json"), "cannot write into"),
    ):
        with pytest.raises(SystemExit, match=message):
            start_run("exp", _ResumableArgs(logdir=str(tmp_path / "r"), summary_json=bad))
        assert not (tmp_path / "r").exists()  # refused before the folder was made
    # a write interrupted before its rename leaves the old file whole, and no temporary
    target = tmp_path / "args.json"
    target.write_text('{"seed": 0}')

    def killed(*args):
        raise KeyboardInterrupt  # as a kill between the write and the rename

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, '{"seed": 1, "half')
    assert target.read_text() == '{"seed": 0}'
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_every_training_script_ends_refused_input_with_a_message():
    """Each train/ script runs its main through run_main, which turns a refused input (a
    dataset that breaks the simulator's rules, a tampered file) into its message, status 1."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for script in sorted(root.glob("train/*.py")):
        tree = ast.parse(script.read_text())
        guards = [
            n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)
        ]
        assert guards, f"{script.name} has no __main__ guard"
        assert ast.unparse(guards[-1].body[0]).strip() == "run_main(main)", script.name
