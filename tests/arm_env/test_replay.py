"""Replay cannot be fooled: tampered copies of a real run's trajectory file are refused,
each by its own check, while the untampered file replays with its success rate."""

import math

import pytest
import torch

from arm_env import ArmSim, evaluate, planner_controller
from arm_env.harness.replay import (
    REPLAY_ATOL,
    TrajectoryError,
    harness_generator,
    replay_trajectories,
    trajectory_digest,
    trajectory_fingerprint,
)
from arm_env.planning.planner import cached_plan

SEED = 2  # the run's seed: its harness draws the starts from harness_generator(SEED)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A real run on ``wall`` (float32, the scripts' simulator): the planner's controller
    on 12 trials, a shortened horizon so that some trials end short of the goal."""
    sim = ArmSim("wall")
    plan = cached_plan(sim)
    evaluation = evaluate(sim, planner_controller(plan), 12, 12, harness_generator(SEED),
                          plan=plan)  # fmt: skip
    folder = tmp_path_factory.mktemp("replay")
    path = evaluation.save_trajectories(folder / "t.pt", sim)
    data = torch.load(path, weights_only=True)
    summary = {
        "map": "wall",
        "seed": SEED,
        "goals": "map",
        "trials": 12,
        "horizon": 12,
        "success_rate": evaluation.summary()["success_rate"],
        "trajectory_fingerprint": trajectory_fingerprint(data["settings"]),
        "trajectory_digest": trajectory_digest(data),
    }
    return sim, path, data, summary, evaluation


def _tampered(run, tmp_path, edit):
    _, path, data, _, _ = run
    copy = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in data.items()}
    copy["settings"] = dict(data["settings"])
    edit(copy)
    torch.save(copy, tmp_path / "tampered.pt")
    return tmp_path / "tampered.pt"


def _a_failing_trial(data) -> int:
    return int((~data["reached"]).nonzero()[0])


def _a_reaching_trial(data) -> int:
    return int(data["reached"].nonzero()[0])


def test_the_untampered_file_replays_with_its_success_rate(run):
    sim, path, data, summary, evaluation = run
    assert 0 < summary["success_rate"] < 1  # both kinds of trial are in the file
    replayed = replay_trajectories(path, summary=summary)
    assert replayed["success_rate"] == summary["success_rate"]
    assert replayed["max_replay_error"] < 1e-6


def _nan_then_jump(data):
    i = _a_failing_trial(data)
    last = int(data["steps"][i])
    data["q"][i, 1] = math.nan  # a NaN state mid-trial, then straight into the goal
    j = _a_reaching_trial(data)
    data["q"][i, 2:] = data["q"][j, int(data["steps"][j])]
    data["steps"][i] = 2
    data["reached"][i] = True
    assert last >= 2


def _goal_moved_to_the_end(data):
    """A failing trial's goal moved to the cell its tip ended in, and called a success."""
    sim = ArmSim("wall")
    i = _a_failing_trial(data)
    x, y = (float(v) for v in sim.forward_kinematics(data["q"][i, -1])[-1])
    data["goal"][i] = torch.tensor([math.floor(sim.height / 2 - y), math.floor(x + sim.width / 2)])
    data["reached"][i] = True


def _zero_step_success(data):
    i, j = _a_failing_trial(data), _a_reaching_trial(data)
    data["q"][i] = data["q"][j, int(data["steps"][j])]  # starts inside the goal
    data["steps"][i] = 0
    data["reached"][i] = True


def _one_step_from_inside(data):
    i, j = _a_failing_trial(data), _a_reaching_trial(data)
    data["q"][i] = data["q"][j, int(data["steps"][j])]
    data["steps"][i] = 1
    data["reached"][i] = True


def _drift(data):
    """1e-4 rad more than max_step on every joint of a full step: caught by the step bound,
    whose tolerance is rounding only."""
    q, steps = data["q"], data["steps"]
    full = (q[:, 1:] - q[:, :-1]).abs().amax(-1) > 0.999 * math.pi / 20  # (trials, T)
    full &= torch.arange(full.shape[1]) < steps[:, None]
    i, t = (int(v) for v in full.nonzero()[0])
    dq = q[i, t + 1] - q[i, t]
    q[i, t + 1 :] += torch.where(dq.abs() > 0.999 * math.pi / 20, dq.sign() * 1e-4, 0.0)


def _blocked_step(seed: int = 0):
    """A free state, a step of at most max_step from it that stops at a contact, and where
    the simulator stops it (float32, the run's simulator)."""
    sim = ArmSim("wall")
    g = torch.Generator().manual_seed(seed)
    for _ in range(200):
        q = sim.sample_free(256, g)
        dq = (torch.rand(256, 3, generator=g) * 2 - 1) * sim.max_step
        result = sim.step(q, dq)
        ok = result.blocked & ~sim.collides(q + dq) & ~sim.reached(q) & ~result.reached
        if bool(ok.any()):
            k = int(ok.nonzero()[0])
            return q[k], q[k] + dq[k], result.q[k]
    raise RuntimeError("no blocked step found")


def _through_a_contact(data):
    """A trial replaced by one step that ends beyond the contact where the arm stops."""
    start, beyond, _ = _blocked_step()
    i = _a_failing_trial(data)
    data["q"][i, 0], data["q"][i, 1:] = start, beyond
    data["steps"][i] = 1


def _through_the_goal(data):
    """A trial that entered the goal, stepped back out and went on."""
    horizon = data["q"].shape[1] - 1
    i = int((data["reached"] & (data["steps"] < horizon)).nonzero()[0])
    k = int(data["steps"][i])
    data["q"][i, k + 1 :] = data["q"][i, k - 1]  # the last step undone
    data["steps"][i] = k + 1
    data["reached"][i] = False


def _per_trial_goal_on_an_obstacle(data):
    data["goals"] = "per-trial"
    sim_map = ArmSim("wall").map.occupancy
    row, col = (int(v) for v in sim_map.nonzero()[0])
    data["goal"][0] = torch.tensor([row, col])


def _lie_about_reached(data):
    data["reached"][_a_reaching_trial(data)] = False


def _collide(data):
    from arm_env.control.value import collision_states

    i = _a_failing_trial(data)
    data["q"][i, 1] = collision_states(ArmSim("wall"), 1, torch.Generator().manual_seed(0))[0]


def _not_repeating(data):
    horizon = data["q"].shape[1] - 1
    i = int((data["reached"] & (data["steps"] < horizon)).nonzero()[0])
    data["q"][i, -1] = data["q"][i, -1] + 0.01


CASES = {
    "a NaN state and a jump into the goal": (_nan_then_jump, "non-finite state"),
    "a goal moved to where a trial ended": (_goal_moved_to_the_end, "not the map's goal"),
    "a 0-step success inside the goal": (_zero_step_success, "takes 0 steps"),
    "a 1-step success starting in the goal": (_one_step_from_inside, "starts in its goal"),
    "steps beyond the horizon": (lambda d: d["steps"].__setitem__(0, 99), "takes 99 steps"),
    "negative steps": (lambda d: d["steps"].__setitem__(0, -1), "takes -1 steps"),
    "a step 1e-4 rad beyond max_step": (_drift, "larger than max_step"),
    "a step through a contact": (_through_a_contact, "does not replay"),
    "2-D q": (lambda d: d.__setitem__("q", d["q"][:, 0]), "q must be"),
    "integer q": (lambda d: d.__setitem__("q", d["q"].long()), "q must be"),
    "a goal off the map": (
        lambda d: d["goal"].__setitem__(0, torch.tensor([99, 0])),
        "off the map",
    ),
    "per-trial goal on an obstacle": (_per_trial_goal_on_an_obstacle, "is an obstacle"),
    "reached that lies": (_lie_about_reached, "reached disagrees"),
    "a trial through the goal and out": (_through_the_goal, "in its goal before"),
    "a colliding state": (_collide, "colliding state"),
    "states after the end that move": (_not_repeating, "do not repeat"),
    "an unknown goal kind": (lambda d: d.__setitem__("goals", "any"), "goals must be"),
    "an old format": (lambda d: d.__setitem__("format", "arm_env.trajectories/1"), "format"),
    # the allowance is the run's declared dtype's, never the file's own
    "states in bfloat16": (lambda d: d.__setitem__("q", d["q"].bfloat16()), "q is bfloat16"),
    "states in float16": (lambda d: d.__setitem__("q", d["q"].half()), "q is float16"),
    "states in float64": (lambda d: d.__setitem__("q", d["q"].double()), "q is float64"),
    "a declared bfloat16": (lambda d: d["settings"].__setitem__("dtype", "bfloat16"), "declare"),
    "no trials": (
        lambda d: [d.__setitem__(k, d[k][:0]) for k in ("q", "steps", "reached", "goal")],
        "no trials",
    ),
    "a stride-0 q of 10⁹ angles": (
        lambda d: d.__setitem__("q", d["q"][:1].expand(30_000_000, -1, -1)),
        "more than replay",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_tampered_file_is_refused_by_its_check(run, tmp_path, case):
    edit, message = CASES[case]
    with pytest.raises(TrajectoryError, match=message):
        replay_trajectories(_tampered(run, tmp_path, edit))


@pytest.mark.parametrize(
    "edit",
    [
        lambda d: d["settings"].__setitem__("max_step", d["settings"]["max_step"] * 2),
        lambda d: d["settings"].__setitem__(
            "map_text", d["settings"]["map_text"].replace("#", ".", 1)
        ),
        lambda d: d["settings"].__setitem__("contact_tolerance", 2e-3),
    ],
    ids=["max_step", "map_text", "contact_tolerance"],
)
def test_edited_settings_are_refused_against_the_runs_fingerprint(run, tmp_path, edit):
    summary = run[3]
    path = _tampered(run, tmp_path, edit)
    with pytest.raises(TrajectoryError, match="fingerprint differs"):
        replay_trajectories(path, summary=summary)


def test_any_edit_of_the_trials_is_refused_against_the_runs_digest(run, tmp_path):
    summary = run[3]

    def swap(data):  # two trials exchanged: every check on its own still passes
        data["q"][[0, 1]] = data["q"][[1, 0]]
        for name in ("steps", "reached", "goal"):
            data[name][[0, 1]] = data[name][[1, 0]]

    path = _tampered(run, tmp_path, swap)
    replay_trajectories(path)  # a valid file in itself …
    with pytest.raises(TrajectoryError, match="digest differs"):
        replay_trajectories(path, summary=summary)  # … but not the run's


def test_a_truncated_or_foreign_file_is_refused_with_its_name(run, tmp_path):
    _, path, _, _, _ = run
    cut = tmp_path / "cut.pt"
    cut.write_bytes(path.read_bytes()[:200])
    with pytest.raises(TrajectoryError, match="cut.pt is not a readable"):
        replay_trajectories(cut)
    other = tmp_path / "other.pt"
    torch.save({"q": torch.zeros(1)}, other)
    with pytest.raises(TrajectoryError, match="lacks"):
        replay_trajectories(other)
    with pytest.raises(ValueError, match="atol"):
        replay_trajectories(path, atol=0.5)


def test_a_blocked_step_recorded_where_it_stops_replays(run, tmp_path):
    start, _, stop = _blocked_step()

    def honest(data):
        i = _a_failing_trial(data)
        data["q"][i, 0], data["q"][i, 1:] = start, stop
        data["steps"][i] = 1

    replayed = replay_trajectories(_tampered(run, tmp_path, honest))
    assert replayed["max_replay_error"] < REPLAY_ATOL / 10  # the tolerance is not slack


def _forged(run, tmp_path, edit, summary_edit=lambda s: None):
    """The file edited, and its summary edited to agree: the fingerprint and digest
    recomputed, as anyone can (they are unkeyed hashes)."""
    path = _tampered(run, tmp_path, edit)
    data = torch.load(path, weights_only=True)
    summary = dict(run[3])
    summary_edit(summary)
    summary["trajectory_fingerprint"] = trajectory_fingerprint(data["settings"])
    summary["trajectory_digest"] = trajectory_digest(data)
    summary["success_rate"] = float(data["reached"].double().mean())
    return path, summary


def _one_easy_start(data):
    """Every trial replaced by copies of one successful trial."""
    j = _a_reaching_trial(data)
    for name in ("q", "steps", "reached", "goal"):
        data[name][:] = data[name][j]


def _foreign_starts(data):
    """Trials from another draw of starts (another seed), the planner's paths from them."""
    sim = ArmSim("wall")
    plan = cached_plan(sim)
    other = evaluate(sim, planner_controller(plan), 12, 12, harness_generator(SEED + 7),
                     plan=plan).trajectory_data(sim)  # fmt: skip
    for name in ("q", "steps", "reached", "goal"):
        data[name] = other[name]


def _no_obstacles(data):
    data["settings"]["map_text"] = data["settings"]["map_text"].replace("#", ".")


def _longer_horizon(data):
    extra = data["q"][:, -1:].expand(-1, 8, -1)
    data["q"] = torch.cat([data["q"], extra], 1)


FORGERIES = {
    "copies of one easy start": (_one_easy_start, lambda s: None, "does not start where"),
    "the trials of other starts": (_foreign_starts, lambda s: None, "does not start where"),
    "the obstacles removed": (_no_obstacles, lambda s: None, "its map is not 'wall'"),
    "a horizon of 20 under 12": (_longer_horizon, lambda s: None, "the run's horizon was 12"),
    "per-trial goals under the map's": (
        lambda d: d.__setitem__("goals", "per-trial"),
        lambda s: None,
        "summary says 'map'",
    ),
}


@pytest.mark.parametrize("case", list(FORGERIES))
def test_a_file_and_summary_edited_together_are_refused(run, tmp_path, case):
    edit, summary_edit, message = FORGERIES[case]
    path, summary = _forged(run, tmp_path, edit, summary_edit)
    with pytest.raises(TrajectoryError, match=message):
        replay_trajectories(path, summary=summary)


def test_a_summary_without_the_fields_replay_checks_is_refused(run):
    _, path, _, summary, _ = run
    with pytest.raises(TrajectoryError, match=r"the summary lacks \['seed'\]"):
        replay_trajectories(path, summary={k: v for k, v in summary.items() if k != "seed"})
