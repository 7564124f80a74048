"""Bad input is refused with a message naming what is wrong: NaN never reaches learning,
wrong shapes never broadcast, starts are real starts, files say which file is broken."""

import math

import numpy as np
import pytest
import torch

from arm_env import ArmEpisodes, ArmSim, evaluate
from arm_env.exploration.dataset import DatasetError, load_exploration
from torchfuzzy import MLP, NNC, from_rules_text
from torchfuzzy.control import ADHDP, Paths, StateSearch, TDCritic, Transitions, lambda_returns
from torchfuzzy.control.values import path_values
from torchfuzzy.rules import RuleSyntaxError


def _chain(n=6, nan_at=None):
    state = torch.linspace(0, 1, n + 1, dtype=torch.float64)[:, None]
    s, nxt = state[:-1].clone(), state[1:].clone()
    if nan_at is not None:
        s[nan_at, 0] = math.nan
    terminated = torch.zeros(n, dtype=torch.bool)
    terminated[-1] = True
    steps = Transitions(
        state=s, action=nxt - state[:-1], reward=torch.zeros(n, dtype=torch.float64),
        next_state=nxt, terminated=terminated, truncated=torch.zeros(n, dtype=torch.bool),
        alive=torch.ones(n, dtype=torch.bool),
    )  # fmt: skip
    return Paths(steps, torch.zeros(n, dtype=torch.long))


def test_a_nan_state_never_reaches_a_td_critics_parameters():
    critic = TDCritic(MLP(1, (4,), 1, dtype=torch.float64))
    before = [p.clone() for p in critic.parameters()]
    with pytest.raises(ValueError, match=r"states contains NaN or Inf .* first at index \(3, 0\)"):
        critic.fit(_chain(nan_at=3))
    assert all(torch.equal(a, b) for a, b in zip(before, critic.parameters()))


def _adhdp():
    return ADHDP(MLP(2, (8,), 1, dtype=torch.float64), MLP(3, (8,), 1, dtype=torch.float64),
                 bound=1.0, form="paper")  # fmt: skip


def test_adhdp_refuses_a_nan_reward_and_a_reward_that_would_broadcast():
    adhdp = _adhdp()
    s, a = torch.zeros(5, 2, dtype=torch.float64), torch.zeros(5, 1, dtype=torch.float64)
    done = torch.zeros(5, dtype=torch.bool)
    reward = torch.zeros(5, dtype=torch.float64)
    reward[2] = math.nan
    with pytest.raises(ValueError, match=r"reward contains NaN or Inf .* index \(2,\)"):
        adhdp.learn(s, a, reward, s, done)
    with pytest.raises(ValueError, match=r"reward must have shape \(5,\) .* got \(5, 1\)"):
        adhdp.learn(s, a, torch.zeros(5, 1, dtype=torch.float64), s, done)
    assert all(bool(torch.isfinite(p).all()) for p in adhdp.parameters())


def test_the_adaptive_model_refuses_a_nan_transition():
    from torchfuzzy.control import AdaptiveModel

    model = AdaptiveModel(MLP(3, (4,), 2, dtype=torch.float64), 2, 1)
    s = torch.zeros(4, 2, dtype=torch.float64)
    nxt = s.clone()
    nxt[3, 1] = math.inf
    with pytest.raises(ValueError, match=r"next_state contains NaN or Inf .* \(3, 1\)"):
        model.learn(s, torch.zeros(4, 1, dtype=torch.float64), nxt)


def test_value_assignment_refuses_nan_short_end_values_and_gaps_in_path_ids():
    paths = _chain()
    t = paths.transitions
    with pytest.raises(ValueError, match="end_value contains NaN"):
        path_values(t, paths.path, torch.tensor([math.nan], dtype=torch.float64))
    two = Paths.cat([paths, paths])
    with pytest.raises(ValueError, match=r"one value per path, \(2,\)"):
        path_values(two.transitions, two.path, torch.zeros(1, dtype=torch.float64))
    gap = two.path.clone()
    gap[6:] = 2  # ids 0 and 2: a path missing
    with pytest.raises(ValueError, match="without gaps"):
        path_values(two.transitions, gap, torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="next_value contains NaN"):
        nan = torch.full((6,), math.nan, dtype=torch.float64)
        lambda_returns(nan, t.terminated, paths.path, 0.9, 0.5)


def test_a_nan_state_collides_and_no_start_may_be_nan_colliding_or_in_the_goal():
    sim = ArmSim("wall")
    assert bool(sim.collides(torch.tensor([[math.nan, 0.0, 0.0]])).all())
    free = sim.sample_free(3, torch.Generator().manual_seed(0), outside_goal=True)
    nan = free.clone()
    nan[1, 0] = math.nan
    with pytest.raises(ValueError, match="starts 1 are not finite"):
        evaluate(sim, lambda s: torch.zeros(s.shape[0], 3), trials=3, starts=nan)
    from arm_env.control.value import collision_states

    hit = free.clone()
    hit[2] = collision_states(sim, 1, torch.Generator().manual_seed(0))[0]
    with pytest.raises(ValueError, match="starts 2 collide"):
        ArmEpisodes(sim, 10).reset(3, q=hit)
    goal_cell = sim.goal
    # a start with the tip in the goal: search one
    g = torch.Generator().manual_seed(1)
    for _ in range(100):
        q = sim.sample_free(512, g)
        inside = sim.reached(q)
        if bool(inside.any()):
            break
    start = q[inside][:1]
    with pytest.raises(ValueError, match="in the goal cell"):
        evaluate(sim, lambda s: torch.zeros(s.shape[0], 3), trials=1, starts=start)
    assert goal_cell is not None


def test_the_gymnasium_env_refuses_nan_starts_and_steps_after_the_end():
    from arm_env.adapters.gym_env import ArmEnv

    env = ArmEnv("wall", max_episode_steps=2)
    with pytest.raises(ValueError, match="not finite"):
        env.reset(options={"q": np.array([math.nan, 0.0, 0.0])})
    env.reset(seed=0)
    for _ in range(2):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
    assert truncated or terminated
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(3, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(3, dtype=np.float32))  # a new episode steps again


def test_a_goal_off_the_map_and_a_state_of_the_wrong_width_are_refused():
    sim = ArmSim("wall")
    q = sim.sample_free(2, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="off the"):
        sim.distance(q, torch.tensor([[0, sim.width], [0, 0]]))
    search = StateSearch(width=0.1, bound=0.1, action_size=3)
    with pytest.raises(ValueError, match="action_size = 3"):
        search(torch.zeros(4, 2), None, lambda s: s[:, 0])


def test_nnc_and_rules_text_refuse_non_finite_numbers():
    nnc = NNC(2, 1, 0.5, 0.5).fit(torch.rand(20, 2), torch.rand(20, 1))
    x = torch.rand(4, 2)
    x[1, 1] = math.nan
    with pytest.raises(ValueError, match="x contains NaN"):
        nnc(x)
    text = nnc.rules_text()
    centre = text.split("about ")[1].split(" ")[0]
    with pytest.raises(RuleSyntaxError, match="finite number"):
        from_rules_text(text.replace(f"about {centre} ", "about inf ", 1))


def test_a_dataset_with_a_nan_row_or_cut_short_names_the_file(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    run = tmp_path / "explore"
    done = subprocess.run(
        [sys.executable, "train/explore.py", "--quick", "--starts", "6", "--pictures", "0",
         "--consistency-starts", "0", "--logdir", str(run)],
        cwd=root, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    data = torch.load(run / "exploration.pt", weights_only=True)
    data["fractured"]["transitions"]["state"][4, 1] = math.nan
    torch.save(data, tmp_path / "nan.pt")
    with pytest.raises(DatasetError, match=r"nan.pt: fractured.transitions.state row 4"):
        load_exploration(tmp_path / "nan.pt", ArmSim("wall"))
    (tmp_path / "cut.pt").write_bytes((run / "exploration.pt").read_bytes()[:300])
    with pytest.raises(DatasetError, match="cut.pt is not a readable"):
        load_exploration(tmp_path / "cut.pt", ArmSim("wall"))
    # the headline script refuses it before any training, naming the row
    logdir = tmp_path / "control"
    done = subprocess.run(
        [sys.executable, "train/evaluator_control.py", "--quick", "--dataset",
         str(tmp_path / "nan.pt"), "--logdir", str(logdir), "--summary-json",
         str(tmp_path / "s.json")],
        cwd=root, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 1
    assert "fractured.transitions.state row 4 is not finite" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "s.json").exists() and not (logdir / "critic.pt").exists()

    # a fabricated dataset — every path's last step jumps into the goal — is refused with the
    # step named, by the loader and by the script that learns from it
    sim = ArmSim("wall")
    fake = torch.load(run / "exploration.pt", weights_only=True)
    t, path = fake["fractured"]["transitions"], fake["fractured"]["path"]
    last = torch.cat([path[1:] != path[:-1], torch.tensor([True])])
    inside = sim.sample_free(4000, torch.Generator().manual_seed(0))
    inside = inside[sim.reached(inside)][:1]
    t["next_state"][last] = inside.to(t["next_state"])
    t["terminated"][last], t["truncated"][last] = True, False
    torch.save(fake, tmp_path / "fake.pt")
    first_end = int(last.nonzero()[0])
    with pytest.raises(DatasetError, match=rf"fake.pt: fractured step {first_end} is not what"):
        load_exploration(tmp_path / "fake.pt", sim)
    done = subprocess.run(
        [sys.executable, "train/global_control.py", "--quick", "--dataset",
         str(tmp_path / "fake.pt"), "--logdir", str(tmp_path / "global")],
        cwd=root, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "is not what the simulator does" in done.stderr
    # a step cut off its path (the chain broken) is refused too
    cut = torch.load(run / "exploration.pt", weights_only=True)
    cut["fractured"]["transitions"]["state"][3] += 0.05
    torch.save(cut, tmp_path / "cut_chain.pt")
    with pytest.raises(DatasetError, match=r"step 3 does not start where step 2 ends"):
        load_exploration(tmp_path / "cut_chain.pt", sim)


def test_a_binary_map_file_and_a_map_too_large_for_float32_say_so(tmp_path):
    from arm_env import MapFormatError, load_map, random_map

    (tmp_path / "binary.txt").write_bytes(b"..G\n\x00\xff\xfe")
    with pytest.raises(MapFormatError, match=r"binary.txt, line 2.*not a text map file"):
        load_map(tmp_path / "binary.txt")
    wide = random_map(20, 140)
    with pytest.raises(ValueError, match="20×140 map .* use dtype=torch.float64"):
        ArmSim(wide)
    assert ArmSim(wide, dtype=torch.float64).width == 140


def test_a_cached_plan_whose_content_was_changed_is_solved_again(tmp_path):
    from arm_env.planning.planner import cached_plan
    from arm_env.world.maps import from_text

    sim = ArmSim(from_text("#.....\n......\n......\n......\n.....G\n......\n"),
                 lengths=(1.0, 1.0, 0.8), max_step=math.pi / 8)  # fmt: skip
    first = cached_plan(sim, directory=tmp_path)
    (path,) = (tmp_path / "plans").glob("*.pt")
    data = torch.load(path, weights_only=True)
    data["steps"][data["steps"] > 0] += 1  # well-formed, loads, and wrong
    torch.save(data, path)
    again = cached_plan(sim, directory=tmp_path)
    assert torch.equal(again.steps, first.steps)  # solved again, not trusted
    assert torch.equal(torch.load(path, weights_only=True)["steps"], first.steps.cpu())
    # an edit with its digest recomputed (the digest is an unkeyed hash): the counts
    # doubled no longer obey the search, and the plan is solved again
    from arm_env.planning.planner import _plan_digest

    data = torch.load(path, weights_only=True)
    data["steps"][data["steps"] > 0] *= 2
    data["digest"] = _plan_digest(data)
    torch.save(data, path)
    again = cached_plan(sim, directory=tmp_path)
    assert torch.equal(again.steps, first.steps)


def test_small_inputs_that_would_allocate_or_recurse_are_refused_by_name():
    from arm_env.world.maps import GridMap, random_map
    from torchfuzzy import FIS, NNC, RuleSyntaxError
    from torchfuzzy.fis import JOINT_CONTROL_RULES

    bad_maps = (
        (lambda: GridMap(torch.zeros(5, dtype=torch.bool)), "2-D bool tensor"),
        (lambda: GridMap(torch.zeros(0, 0, dtype=torch.bool)), "at least 2×2 cells, got 0×0"),
        (lambda: GridMap(torch.zeros(1, 1000, dtype=torch.bool)), "at least 2×2 cells"),
        (lambda: GridMap(torch.zeros(4000, 4000, dtype=torch.bool)), "larger than 1024 cells"),
        (lambda: GridMap(torch.ones(4, 4, dtype=torch.bool), (1, 1)), "is an obstacle cell"),
        (lambda: random_map(wall_length=(8, 3)), r"wall_length must be \(low, high\)"),
    )
    for make, message in bad_maps:
        with pytest.raises(ValueError, match=message):
            make()
    rules = JOINT_CONTROL_RULES.splitlines()
    deep = "(" * 400 + "tip_angle IS negative" + ")" * 400
    with pytest.raises(RuleSyntaxError, match="nested deeper than 32"):
        FIS.from_text("\n".join([*rules, f"R9: IF {deep} THEN command IS plus"]))
    with pytest.raises(ValueError, match="RANGE, which must be finite"):
        FIS.from_text(JOINT_CONTROL_RULES.replace("RANGE command: -2 2", "RANGE command: 0 inf"))
    with pytest.raises(ValueError, match="at most 100000 points"):
        FIS.from_text(JOINT_CONTROL_RULES.replace("outputs=command", "outputs=command "
                                                  "resolution=1000000000"))  # fmt: skip
    midpoint = JOINT_CONTROL_RULES.replace(
        "outputs=command", "outputs=command integration=midpoint"
    )
    fll = FIS.from_text(midpoint).to_fll()
    with pytest.raises(ValueError, match="at most 100000 points"):
        FIS.from_fll(fll.replace("Centroid 1001", "Centroid 1000000000").replace(
            "Centroid 1000", "Centroid 1000000000"))  # fmt: skip
    term = next(line for line in fll.splitlines() if line.strip().startswith("term:"))
    with pytest.raises(ValueError, match="defined twice"):
        FIS.from_fll(fll.replace(term, f"{term}\n{term}", 1))
    # a tampered NNC state dict: refused by load_state_dict, naming the problem
    nnc = NNC(2, 1, radius=0.3, sigma=0.2).fit(torch.rand(50, 2), torch.rand(50, 1))
    for name, edit, message in (
        ("sigmas", lambda t: -t, "sigmas must be positive"),
        ("values", lambda t: t[:-1], "does not fit"),
        ("centers", lambda t: t * math.nan, "finite"),
    ):
        state = nnc.state_dict()
        state[name] = edit(state[name])
        with pytest.raises(RuntimeError, match=message):
            NNC(2, 1, radius=0.3, sigma=0.2).load_state_dict(state)


def test_the_gymnasium_adapter_takes_tensors_that_carry_a_graph():
    from arm_env.adapters.gym_env import ArmEnv

    env = ArmEnv("wall")
    start = torch.full((3,), 0.3, requires_grad=True) * 1.0
    observation, _ = env.reset(seed=0, options={"q": start})
    assert observation.shape == env.observation_space.shape
    action = torch.full((3,), 0.01, requires_grad=True) * 1.0
    _, reward, *_ = env.step(action)
    assert math.isfinite(reward)
