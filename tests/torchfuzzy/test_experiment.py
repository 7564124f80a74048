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
