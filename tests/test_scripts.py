"""Smoke tests: the demo and the benchmarks run in their --quick form (cleanrl style)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from tests.in_process import run_script

ROOT = Path(__file__).resolve().parents[1]


def _run(*argv):
    done = subprocess.run(
        [sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_demo_writes_curves_rules_and_summary(tmp_path):
    out = _run(
        "train/demo.py",
        "--quick",
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert "# torchfuzzy GaussianFFN inputs=x1,x2 outputs=y" in out
    assert "R1: IF x1 is" in out and "# torchfuzzy NNC" in out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["ffn_rmse_test"] < 0.3 and summary["nnc_nodes"] > 10
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    tags = events.Tags()["scalars"]
    for tag in ("ffn/rmse_train", "ffn/rmse_test", "nnc/rmse_train", "nnc/rmse_test"):
        assert tag in tags
    assert len(events.Scalars("ffn/rmse_test")) == 40
    assert (tmp_path / "run" / "ffn.pt").exists() and (tmp_path / "run" / "summary.txt").exists()


def test_benchmarks_print_the_json_convention():
    from concurrent.futures import ThreadPoolExecutor

    # the longest (two torchrun launches) first, so that the others run beside it
    names = ("ranks", "nnc", "ffn", "anfis", "sim", "explore", "evaluate")
    # two at a time: each spends seconds starting up (what is checked is the output, not
    # the times, which two side by side stretch)
    with ThreadPoolExecutor(2) as pool:
        outputs = pool.map(lambda name: _run(f"benchmarks/{name}.py", "--quick", "--repeats", "1"),
                           names)  # fmt: skip
    for name, out in zip(names, outputs):
        result = json.loads(out.strip().splitlines()[-1])
        assert result["benchmark"] == name and result["ratio"] > 0 and result["device"] == "cpu"
        if name == "sim":  # both backends, measured side by side, on the same motions
            assert set(result["compiled_vs_eager"]) == {"64", "512"}
            assert set(result["arm_steps_per_second"]) == {"eager", "compiled"}
            assert result["blocked_agreement"] == 1.0 and result["reference_agreement"] == 1.0


def test_the_tabular_benchmark_prints_every_model_on_every_table():
    last = _run("benchmarks/tabular.py", "--quick").strip().splitlines()[-1]
    result = json.loads(last)
    assert result["benchmark"] == "tabular" and set(result["results"]) == {"diabetes", "wine"}
    for cells in result["results"].values():
        for model in ("tsk", "anfis", "gradient_boosting", "mlp"):
            assert cells[model]["fit_seconds"] > 0 and cells[model]["mean"] > 0
    # the fuzzy models on one seed, against the linear models of the same split
    assert (
        result["results"]["diabetes"]["tsk"]["mean"]
        < 1.1 * result["results"]["diabetes"]["ridge"]["mean"]
    )
    assert result["results"]["wine"]["tsk"]["mean"] >= 0.9


def test_anfis_mackey_glass_reaches_jangs_checking_error(tmp_path):
    """The full 500-epoch run (a few seconds): Jang's initial terms, his data files."""
    out = _run(
        "train/anfis_benchmarks.py",
        "--example",
        "mackey-glass",
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["epochs"] == 500
    assert summary["check_rmse"] <= 0.0017
    assert {"train_rmse", "check_rmse", "ndei", "seconds"} <= set(summary)
    assert "mackey-glass" in out and "paper" in out
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert len(events.Scalars("mackey-glass/rmse_check")) == 501
    assert (
        (tmp_path / "run" / "mackey-glass.rules.txt").read_text().startswith("# torchfuzzy ANFIS")
    )


def test_anfis_three_input_and_sinc(tmp_path):
    for example in ("three-input", "sinc"):
        _run(
            "train/anfis_benchmarks.py",
            "--example",
            example,
            "--logdir",
            str(tmp_path / example),
            "--summary-json",
            str(tmp_path / f"{example}.json"),
        )
    three = json.loads((tmp_path / "three-input.json").read_text())
    assert three["check_ape"] <= 1.5 and three["epochs"] == 200
    sinc = json.loads((tmp_path / "sinc.json").read_text())
    assert sinc["train_rmse"] < 0.05


def test_plan_script_reports_the_wall_map_and_draws_a_path(tmp_path):
    # the thesis's grid of one control step: the same script, a solve 30x faster than the
    # fine grid's (which the planner's own tests solve)
    _run(
        "train/plan.py",
        "--map",
        "wall",
        "--reach",
        "1",
        "--logdir",
        str(tmp_path / "run"),
        "--png",
        str(tmp_path / "path.png"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["reach"] == 1 and summary["points_per_joint"] == 40
    assert summary["all_free_reach_goal"] is True
    assert summary["free_states"] == summary["free_states_reaching_goal"] > 10_000
    assert 5 <= summary["median_steps"] <= 30
    assert (tmp_path / "path.png").read_bytes()[:4] == b"\x89PNG"
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert "plan/optimal_path" in events.Tags()["images"]


def test_explore_quick_run_writes_summary_dataset_and_pictures(tmp_path):
    _run(
        "train/explore.py",
        "--quick",
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    for key in ("starts", "reached_fraction", "mean_final_distance", "seconds"):
        assert key in summary
    assert summary["starts"] == 24 and summary["reached_fraction"] >= 0.75
    assert summary["solutions_per_second"] > 0 and summary["solution_consistency_std"] >= 0
    # the fractured control steps end exactly where the solutions end
    assert summary["fractured_reached_fraction"] == summary["reached_fraction"]
    assert summary["fractured_end_max_abs_difference"] == 0.0
    assert (tmp_path / "run" / "exploration.pt").exists()
    assert (tmp_path / "run" / "solutions.png").read_bytes()[:4] == b"\x89PNG"
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert {"ga/best_fitness", "ga/mean_fitness"} <= set(events.Tags()["scalars"])
    assert "explore/final_distance" in events.Tags()["histograms"]
    assert "explore/solutions" in events.Tags()["images"]


def test_local_explore_quick_run(tmp_path):
    _run(
        "train/explore.py",
        "--quick",
        "--local",
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["kind"] == "local" and summary["map"] == "open"
    assert summary["reached_fraction"] >= 0.75


@pytest.mark.parametrize("model", ["nnc", "mlp"])
def test_global_control_quick_run_reports_the_harness_and_its_trajectories_replay(tmp_path, model):
    from arm_env.harness.evaluate import replay_trajectories

    _run(
        "train/global_control.py",
        "--quick",
        "--model",
        model,
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
        "--save-trajectories",
        str(tmp_path / "t.pt"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    keys = (
        "success_rate", "mean_final_distance", "median_final_distance", "reachable_fraction",
        "reachable_success_rate", "path_ratio", "trials", "horizon", "train_seconds", "seconds",
    )  # fmt: skip
    assert set(keys) <= set(summary) and summary["trials"] == 16 and summary["horizon"] == 50
    assert summary["reachable_fraction"] == 1.0  # every free start on wall can reach the goal
    assert summary.get("thesis_success_rate") == (0.28 if model == "nnc" else None)
    # what the harness reports is what the saved trajectories show under the rules
    replayed = replay_trajectories(tmp_path / "t.pt")
    assert replayed["trials"] == 16 and replayed["success_rate"] == summary["success_rate"]
    assert summary["adaptive_model_rmse"] > 0  # the adaptive model learnt beside the policy
    for picture in ("final_distance_histogram.png", "trials.png"):
        assert (tmp_path / "run" / picture).read_bytes()[:4] == b"\x89PNG"
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    tags = set(events.Tags()["scalars"])
    assert {f"{model}/rmse_train", f"{model}/rmse_test"} <= tags
    if model == "nnc":
        assert "sigma_sweep/rmse_test" in tags
        assert (tmp_path / "run" / "sigma_sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "evaluation/success_rate" in events.Tags()["scalars"]
    assert "evaluation/final_distance_histogram" in events.Tags()["images"]


@pytest.mark.parametrize("model", ["flc", "ffn"])
def test_local_control_quick_run_reports_the_success_curve(tmp_path, model):
    from arm_env.harness.evaluate import replay_trajectories

    _run(
        "train/local_control.py",
        "--quick",
        "--model",
        model,
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
        "--save-trajectories",
        str(tmp_path / "t.pt"),
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    curve = summary["success_by_start_distance"]
    assert sum(point["trials"] for point in curve) == summary["trials"] == 16
    hits = sum(point["trials"] * point["success_rate"] for point in curve)
    assert hits == pytest.approx(16 * summary["success_rate"])
    assert replay_trajectories(tmp_path / "t.pt")["success_rate"] == summary["success_rate"]
    assert "rules.txt" in {p.name for p in (tmp_path / "run").iterdir()}
    if model == "ffn":
        tags = set(EventAccumulator(str(tmp_path / "run")).Reload().Tags()["scalars"])
        assert {
            "curves/small_5/rmse_test",
            "curves/large_50/rmse_train",
            "ffn/all/rmse_test",
        } <= tags


@pytest.mark.parametrize("critic", ["nnc-antq-walls", "td-mlp"])
def test_evaluator_control_quick_run_reports_the_critic_and_its_trajectories_replay(
    tmp_path, critic
):
    from arm_env.harness.evaluate import replay_trajectories

    quiet = critic.startswith("td")  # one run of each: with the phase lines and without
    out = _run(
        "train/evaluator_control.py",
        "--quick",
        "--critic",
        critic,
        *(["--dream", "1"] if critic.startswith("nnc") else []),
        *(["--quiet"] if quiet else []),
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
        "--save-trajectories",
        str(tmp_path / "t.pt"),
    )
    # output to a pipe: no bars, one line per phase as it ends, before the summary (none with
    # --quiet); the phases' heads in order
    lines = out.splitlines()
    summary_at = next(i for i, line in enumerate(lines) if line.startswith("success_rate"))
    heads = [line.split(":")[0] for line in lines[:summary_at] if ":" in line]
    if quiet:
        assert heads == []
    else:
        expected = ["exploration", "plan", "dreaming round 1/1", "critic", "control"]
        assert heads == expected, lines[:summary_at]
        assert lines[0].startswith("exploration: ") and "paths from 12 starts" in lines[0]
    summary = json.loads((tmp_path / "s.json").read_text())
    keys = (
        "success_rate", "mean_final_distance", "median_final_distance", "reachable_fraction",
        "reachable_success_rate", "path_ratio", "trials", "horizon", "train_seconds", "seconds",
        "value_rmse", "value_rmse_near_obstacles", "critic_seconds",
    )  # fmt: skip
    assert set(keys) <= set(summary) and summary["trials"] == 16
    assert 0 < summary["value_rmse"] < 100
    replayed = replay_trajectories(tmp_path / "t.pt", summary=summary)  # the run's own file
    assert replayed["trials"] == 16 and replayed["success_rate"] == summary["success_rate"]
    assert (tmp_path / "run" / "value_slice.png").read_bytes()[:4] == b"\x89PNG"
    import torch

    saved = torch.load(tmp_path / "run" / "critic.pt", weights_only=True)
    assert saved["critic"] == critic and saved["state_dict"]  # the learnt critic's tensors
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert "critic/value_slice" in events.Tags()["images"]
    if critic == "td-mlp":
        assert {"td/td_error_train", "td/td_error_test", "td/value_rmse"} <= set(
            events.Tags()["scalars"]
        )
    else:
        assert summary["wall_nodes"] == 100 and summary["antq_sweeps"] >= 1
        assert "dream_reached_0" in summary and summary["trap_nodes"] >= 0


def test_evaluator_control_with_random_goals_judges_each_trial_against_its_own_goal(tmp_path):
    """--goals random: the exploration for every goal, one critic, each trial its own goal
    drawn by the harness, the reference solved per goal; the file replays against its
    summary, and the goals or starts chosen instead of drawn are refused."""
    import torch

    from arm_env.harness.replay import TrajectoryError, replay_trajectories, trajectory_digest

    out = _run(
        "train/evaluator_control.py", "--quick", "--goals", "random", "--dream", "1", "--trials",
        "10",
        "--logdir", str(tmp_path / "run"), "--summary-json", str(tmp_path / "s.json"),
        "--save-trajectories", str(tmp_path / "t.pt"),
    )  # fmt: skip
    assert "dreaming round 1/1" in out and "reached their goals" in out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["goals"] == "random" and summary["trials"] == 10
    assert summary["reachable_fraction"] > 0.5 and summary["success_rate"] > 0
    data = torch.load(tmp_path / "t.pt", weights_only=True)
    assert len({tuple(g) for g in data["goal"].tolist()}) > 5  # each trial its own goal
    replayed = replay_trajectories(tmp_path / "t.pt", summary=summary)
    assert replayed["success_rate"] == summary["success_rate"]
    # goals switched to cells the arms pass through, file and summary edited together
    data["goal"] = data["goal"].roll(1, 0)
    torch.save(data, tmp_path / "forged.pt")
    forged = {**summary, "trajectory_digest": trajectory_digest(data)}
    with pytest.raises(TrajectoryError, match="goals were chosen, not drawn"):
        replay_trajectories(tmp_path / "forged.pt", summary=forged)


def test_evaluator_control_refuses_random_goals_for_a_critic_of_one_goal():
    done = run_script("train/evaluator_control.py", "--goals", "random", "--critic", "td-mlp")
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "goals='random'" in done.stderr and "'td-mlp'" in done.stderr


@pytest.mark.parametrize(
    ("option", "value"), [("--critic", "nnc-fitness"), ("--end-rule", "fitness")]
)
def test_evaluator_control_refuses_an_unknown_choice_by_name(option, value):
    done = run_script("train/evaluator_control.py", option, value)
    assert done.returncode == 2
    assert f"argument {option}: invalid choice: {value!r}" in done.stderr


#: one bad value per script, each refused by the parser before any work starts
BAD_OPTIONS = [
    ("evaluator_control.py", "--trials", "0", "[1, inf)"),
    ("evaluator_control.py", "--segments", "9", "[1, 8]"),
    ("evaluator_control.py", "--gamma", "1.5", "(0, 1]"),
    ("evaluator_control.py", "--dream", "-1", "[0, inf)"),
    ("evaluator_control.py", "--epsilon", "nan", "[0, 1]"),
    ("compare.py", "--jobs", "-1", "[0, inf)"),
    ("sweep.py", "--critic", "nnc-fitness", "invalid choice"),
    ("adhdp.py", "--gamma", "0", "(0, 1]"),
    ("global_control.py", "--test-fraction", "1", "[0, 1)"),
    ("local_control.py", "--model", "rbf", "invalid choice"),
    ("ppo.py", "--arms", "0", "[1, inf)"),
    ("explore.py", "--block-size", "0", "[1, inf)"),
    ("plan.py", "--sim-backend", "fast", "invalid choice"),
    ("ompl_control.py", "--time-limit", "0", "(0, inf)"),
    ("demo.py", "--rules", "0", "[1, inf)"),
    ("anfis_benchmarks.py", "--example", "xor", "invalid choice"),
    ("pendulum.py", "--episodes", "0", "[1, inf)"),
]


@pytest.mark.parametrize(("script", "option", "value", "said"), BAD_OPTIONS)
def test_scripts_refuse_a_bad_option_before_any_work(tmp_path, script, option, value, said):
    run = tmp_path / "run"
    done = run_script(f"train/{script}", option, value, "--logdir", str(run))
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"argument {option}:" in done.stderr and said in done.stderr
    assert not run.exists()  # refused before the run folder was made


def test_every_script_has_a_bad_option_test():
    scripts = {p.name for p in (ROOT / "train").glob("*.py")}
    assert scripts == {script for script, *_ in BAD_OPTIONS}


def test_compare_quick_run_writes_one_named_row_per_controller(tmp_path):
    # a row of each kind: its own local data, the shared exploration, the exact upper
    # bound, and a script that makes its own data (the other rows' scripts have their own
    # quick tests)
    names = ["local-flc", "global-mlp", "evaluator-exact", "ompl"]
    _run(
        "train/compare.py",
        "--quick",
        "--controllers",
        ",".join(names),
        "--logdir",
        str(tmp_path / "run"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    document = json.loads((tmp_path / "s.json").read_text())
    rows = document["rows"]
    assert [row["controller"] for row in rows] == names
    for row in rows:
        assert {"success_rate", "reachable_success_rate", "path_ratio", "trials"} <= set(row)
        assert row["trials"] == 16
    by_name = {row["controller"]: row for row in rows}
    # the exact value is the upper bound: it reaches every reachable start of the trials
    assert by_name["evaluator-exact"]["reachable_success_rate"] == 1.0
    # the planner's row reports what it costs: planning, per trial
    assert by_name["ompl"]["planning_seconds_per_trial"] > 0
    table = (tmp_path / "run" / "compare.md").read_text()
    assert all(f"| {name} |" in table for name in names)


@pytest.mark.parametrize("actor", ["ffn", "anfis"])
def test_adhdp_quick_run_reports_the_harness_and_its_rules_reload(tmp_path, actor):
    import torch

    from arm_env.harness.evaluate import replay_trajectories
    from torchfuzzy import from_rules_text

    _run(
        "train/adhdp.py", "--quick", "--actor", actor, "--critic", "mlp", "--form", "stable",
        "--logdir", str(tmp_path / "run"), "--summary-json", str(tmp_path / "s.json"),
        "--save-trajectories", str(tmp_path / "t.pt"),
    )  # fmt: skip
    summary = json.loads((tmp_path / "s.json").read_text())
    keys = (
        "success_rate", "mean_final_distance", "reachable_success_rate", "path_ratio", "trials",
        "horizon", "train_steps", "train_seconds", "seconds",
    )  # fmt: skip
    assert set(keys) <= set(summary) and summary["trials"] == 16
    assert summary["train_steps"] >= 2000
    replayed = replay_trajectories(tmp_path / "t.pt")
    assert replayed["success_rate"] == summary["success_rate"]
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert {"train/td_error", "train/actor_objective", "test/success_rate"} <= set(
        events.Tags()["scalars"]
    )
    # the fuzzy actor's rules load back into an actor that acts the same
    saved = torch.load(tmp_path / "run" / "adhdp.pt", weights_only=True)["actor"]
    rebuilt = from_rules_text((tmp_path / "run" / "actor_rules.txt").read_text())
    x = torch.rand(64, 6, dtype=torch.float64) * 2 - 1
    original = {k.removeprefix("function."): v for k, v in saved.items() if k != "bound"}
    twin = from_rules_text((tmp_path / "run" / "actor_rules.txt").read_text())
    twin.load_state_dict(original)
    torch.testing.assert_close(
        rebuilt.to(torch.float64)(x), twin.to(torch.float64)(x), atol=1e-5, rtol=0
    )


def test_ppo_quick_run_reports_the_harness(tmp_path):
    _run(
        "train/ppo.py", "--quick", "--logdir", str(tmp_path / "run"),
        "--summary-json", str(tmp_path / "s.json"),
    )  # fmt: skip
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["trials"] == 16 and summary["train_steps"] >= 2048
    assert 0 <= summary["success_rate"] <= 1 and summary["n_steps"] == 64


def test_pendulum_quick_run_writes_one_row_per_controller(tmp_path):
    _run(
        "train/pendulum.py", "--quick", "--logdir", str(tmp_path / "run"),
        "--summary-json", str(tmp_path / "s.json"),
    )  # fmt: skip
    rows = json.loads((tmp_path / "s.json").read_text())["rows"]
    assert [row["controller"] for row in rows] == ["adhdp", "td-evaluator", "ppo", "sac"]
    for row in rows:
        assert {"mean_return", "std_return", "train_seconds"} <= set(row)
        # Gymnasium's returns over 200 steps: between about −16.3 · 200 and 0
        assert -3300 < row["mean_return"] <= 0 and row["std_return"] >= 0
    events = EventAccumulator(str(tmp_path / "run")).Reload()
    assert {"adhdp/train_return", "td/return_rmse"} <= set(events.Tags()["scalars"])
    assert "| td-evaluator |" in (tmp_path / "run" / "pendulum.md").read_text()


def test_a_script_built_for_three_segments_refuses_others_by_name():
    from experiment_tools.arm_runs import ControlArgs, three_segments_only

    three_segments_only(ControlArgs(), "x.py")  # the thesis's arm passes
    with pytest.raises(SystemExit, match="--segments 5: x.py is built for the thesis's arm"):
        three_segments_only(ControlArgs(segments=5), "x.py")
    done = run_script("train/global_control.py", "--segments", "5")
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "train/global_control.py is built for the thesis's arm of 3 segments" in done.stderr
