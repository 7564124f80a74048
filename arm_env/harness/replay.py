"""Replay: a saved trajectory file checked under the simulator's rules, from the map and
arm it describes (:func:`replay_trajectories`), and pinned to the run that wrote it by the
fingerprint and digest in that run's summary (:func:`trajectory_fingerprint`,
:func:`trajectory_digest`)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from arm_env.world.maps import from_text
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import InputError

#: the trajectory file's format (2: settings and goal kind recorded; older files refused)
TRAJECTORY_FORMAT = "arm_env.trajectories/2"
#: how far a replayed step may end from the recorded next state, radians per joint, beyond
#: the rounding of the recorded states' dtype: a float32 run replays within about 1e-6
#: (rounding of the saved angles), so that a drift of 1e-4 rad in a step is caught
REPLAY_ATOL = 1e-5
#: what a trajectory file must hold
KEYS = {"format", "settings", "goals", "q", "steps", "reached", "goal"}
#: the dtypes a run's states are kept in (the simulator's): the rounding allowance follows
#: the run's declared dtype, never a file's own
DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: the most saved angles a file may hold (trials × (horizon + 1) × joints), checked before
#: anything is computed from them: 10⁸ is 100 000 trials of horizon 300
MAX_ANGLES = 10**8
#: the summary's fields replay compares with the file
SUMMARY_KEYS = ("trajectory_fingerprint", "trajectory_digest", "map", "seed", "goals",
                "trials", "horizon", "success_rate")  # fmt: skip


#: the harness's stream is the run's seed plus this (the run's own stream is the seed)
HARNESS_SEED_OFFSET = 1


def harness_generator(seed: int) -> torch.Generator:
    """The evaluation's random stream for a run of ``seed`` (its trials' start states): the
    scripts judge with it, and replay draws a run's starts again from it."""
    return torch.Generator().manual_seed(seed + HARNESS_SEED_OFFSET)


def harness_goals(sim: ArmSim, trials: int, generator: torch.Generator) -> Tensor:
    """The goal cells of a harness with random goals (``evaluate(goals="random")``): drawn
    from the harness's stream before the starts (:meth:`ArmSim.sample_goals
    <arm_env.world.sim.ArmSim.sample_goals>`), so that replay draws them again."""
    return sim.sample_goals(trials, generator)


class TrajectoryError(InputError):
    """A trajectory file that does not replay: unreadable, malformed, tampered with, or
    against the simulator's rules; the message names the file and what is wrong."""


def trajectory_settings(sim: ArmSim) -> dict[str, Any]:
    """What a trajectory depends on: the map, the arm, ``max_step``, the collision settings
    and the code version."""
    import torchfuzzy

    return {
        "map_text": sim.map.to_text(),
        "lengths": [float(v) for v in sim.params.lengths],
        "max_step": float(sim.max_step),
        "contact_tolerance": float(sim.params.contact_tolerance),
        "collision_method": sim.obstacles.method,
        "dtype": str(sim.dtype).removeprefix("torch."),
        "version": str(torchfuzzy.__version__),
    }


def settings_sim(settings: dict[str, Any], dtype: torch.dtype) -> ArmSim:
    """The simulator :func:`trajectory_settings` describe (map, arm, ``max_step``, contact
    tolerance), in ``dtype``."""
    return ArmSim(
        from_text(settings["map_text"]), settings["lengths"], settings["max_step"],
        dtype=dtype, contact_tolerance=settings["contact_tolerance"],
    )  # fmt: skip


def trajectory_fingerprint(settings: dict[str, Any]) -> str:
    """A short hash of :func:`trajectory_settings`: the harness writes it into the run's
    summary, and replay checks the file's settings against it."""
    text = json.dumps(settings, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def trajectory_digest(data: dict[str, Any]) -> str:
    """A hash of a trajectory file's settings and tensors (``q``, ``steps``, ``reached``,
    ``goal``): any edit to the trials changes it."""
    h = hashlib.sha256(trajectory_fingerprint(data["settings"]).encode())
    h.update(str(data["goals"]).encode())
    for name in ("q", "steps", "reached", "goal"):
        t = data[name].detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:32]


def _load(path: Path) -> dict[str, Any]:
    try:
        data = torch.load(path, weights_only=True)
    except Exception as error:  # torch raises several types for a truncated or foreign file
        raise TrajectoryError(f"{path} is not a readable trajectory file ({error})") from None
    if not isinstance(data, dict):
        raise TrajectoryError(f"{path} is not a trajectory file: it holds {type(data).__name__}")
    missing = KEYS - set(data)
    if missing:
        raise TrajectoryError(f"{path} is not a trajectory file: it lacks {sorted(missing)}")
    if data["format"] != TRAJECTORY_FORMAT:
        raise TrajectoryError(
            f"{path} is in format {data['format']!r}; this version reads {TRAJECTORY_FORMAT!r}"
        )
    return data


def _check_shapes(
    path: Path, data: dict[str, Any], n: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    q, steps, reached, goal = (data[k] for k in ("q", "steps", "reached", "goal"))
    for name, value in (("q", q), ("steps", steps), ("reached", reached), ("goal", goal)):
        if not isinstance(value, Tensor):
            raise TrajectoryError(f"{path}: {name} is not a tensor")
    if not q.is_floating_point() or q.dim() != 3 or q.shape[-1] != n or q.shape[1] < 2:
        raise TrajectoryError(
            f"{path}: q must be a floating (trials, horizon + 1, {n}) tensor, got "
            f"{q.dtype} {tuple(q.shape)}"
        )
    declared = DTYPES.get(str(data["settings"].get("dtype")))
    if declared is None:
        raise TrajectoryError(
            f"{path}: its settings declare dtype {data['settings'].get('dtype')!r}; a run keeps "
            f"its states in one of {', '.join(DTYPES)}"
        )
    if q.dtype != declared:
        raise TrajectoryError(
            f"{path}: q is {str(q.dtype).removeprefix('torch.')} but the run declared "
            f"{str(declared).removeprefix('torch.')}: the states were converted after the run"
        )
    if q.shape[0] == 0:
        raise TrajectoryError(f"{path}: it holds no trials")
    if q.numel() > MAX_ANGLES:
        raise TrajectoryError(
            f"{path}: {tuple(q.shape)} is {q.numel()} angles, more than replay takes ({MAX_ANGLES})"
        )
    trials = q.shape[0]
    if steps.is_floating_point() or steps.dtype == torch.bool or steps.shape != (trials,):
        raise TrajectoryError(f"{path}: steps must be ({trials},) integers, got {steps.dtype} "
                              f"{tuple(steps.shape)}")  # fmt: skip
    if reached.dtype != torch.bool or reached.shape != (trials,):
        raise TrajectoryError(f"{path}: reached must be ({trials},) bools, got {reached.dtype} "
                              f"{tuple(reached.shape)}")  # fmt: skip
    if goal.is_floating_point() or goal.shape != (trials, 2):
        raise TrajectoryError(f"{path}: goal must be ({trials}, 2) integer cells, got "
                              f"{goal.dtype} {tuple(goal.shape)}")  # fmt: skip
    return q, steps.long(), reached, goal.long()


def replay_trajectories(
    path: str | Path, atol: float = REPLAY_ATOL, summary: dict[str, Any] | None = None
) -> dict[str, float]:
    """Check a trajectory file (:meth:`Evaluation.save_trajectories
    <arm_env.harness.evaluate.Evaluation.save_trajectories>`) under the simulator's rules, from its
    own settings (map, arm, ``max_step``, contact tolerance, collision method), in float64:

    - every state is finite; every trial starts outside its goal cell and takes between 1
      and ``horizon`` steps, its states repeating its last one after its end;
    - the goals are the map's goal cell, or — where the file says its trials have their own
      goals (``random``: drawn by the harness; ``per-trial``: given by a script) — cells on
      the map that are not obstacles;
    - no state collides; every step is within ``±max_step`` per joint and, executed from its
      start, ends within ``atol`` radians (per joint, beyond two roundings of the saved
      dtype) of the recorded next state;
    - a trial's tip is in the goal cell at its last step and at no earlier one, exactly
      where ``reached`` says.

    - the states are in the dtype the run declares (``float32`` or ``float64``, the
      simulator's): the rounding allowance is that dtype's, never one a file chooses by
      converting its states.

    With ``summary`` (the run's summary: :func:`experiment_tools.arm_runs.finish_evaluation`
    writes the fields of :data:`SUMMARY_KEYS`) the file must also be the one that run wrote:
    its settings' fingerprint and its content's digest must match, and so must its trials,
    horizon, goal kind and success rate; the map the summary names (a shipped map or a file
    that exists) must be the file's map; and with the map's goal, or random goals, every
    trial must start where the harness of the run's seed starts it, with random goals at
    the goal cell it draws (:func:`harness_generator`, :func:`harness_goals`, drawn again).

    What a file and a summary edited together can still claim: the fingerprint and digest
    are unkeyed hashes, so they guard against corruption and against editing one of the
    two, not both.  Replay establishes that every trial is a path the simulator makes from
    the harness's own starts to where the file says; it cannot establish *which* controller
    produced the paths (a planner's trials in place of a learnt controller's pass), nor,
    for goals a script gave (``per-trial``, as local control's), that the goals and starts
    are the ones it drew.  Returns the
    replayed figures; a violation is a :class:`TrajectoryError` (a ``ValueError``) naming
    the file and the trial."""
    path = Path(path)
    if not (isinstance(atol, (int, float)) and 0 < atol < 0.1):
        raise ValueError(f"atol must lie in (0, 0.1) radians, got {atol!r}")
    data = _load(path)
    settings = data["settings"]
    try:
        sim = settings_sim(settings, torch.float64)
    except (KeyError, TypeError, ValueError) as error:
        raise TrajectoryError(f"{path}: its settings do not make a simulator ({error})") from None
    q, steps, reached, goal = _check_shapes(path, data, sim.n_joints)
    if summary is not None:  # the digest reads the tensors: after their shapes are checked
        _check_summary(path, data, summary)
    trials, horizon = q.shape[0], q.shape[1] - 1
    bad = ~torch.isfinite(q).all(-1)
    if bool(bad.any()):
        trial, step = (int(v) for v in bad.nonzero()[0])
        raise TrajectoryError(f"{path}: trial {trial} has a non-finite state at step {step}")
    if bool(((steps < 1) | (steps > horizon)).any()):
        trial = int(((steps < 1) | (steps > horizon)).nonzero()[0])
        raise TrajectoryError(
            f"{path}: trial {trial} takes {int(steps[trial])} steps; a trial takes 1 to "
            f"{horizon} (the horizon)"
        )
    _check_goals(path, sim, data["goals"], goal)
    rounding = 2 * torch.finfo(q.dtype).eps * math.pi  # a saved angle is rounded to its dtype
    q = q.double()
    flat = q.reshape(-1, sim.n_joints)
    collides = sim.collides(flat).reshape(trials, horizon + 1)
    if bool(collides.any()):
        raise TrajectoryError(
            f"{path}: trial {int(collides.any(1).nonzero()[0])} passes a colliding state"
        )
    inside = sim.reached(flat, goal.repeat_interleave(horizon + 1, 0)).reshape(trials, -1)
    if bool(inside[:, 0].any()):
        raise TrajectoryError(
            f"{path}: trial {int(inside[:, 0].nonzero()[0])} starts in its goal cell"
        )
    worst = 0.0
    for t in range(horizon):
        live = t < steps
        if not bool(live.any()):
            break
        dq = wrap_angle(q[:, t + 1] - q[:, t])
        large = live & (dq.abs() > sim.max_step * (1 + 1e-6) + rounding).any(-1)
        if bool(large.any()):
            trial = int(large.nonzero()[0])
            raise TrajectoryError(f"{path}: trial {trial} step {t} is larger than max_step")
        result = sim.step(q[live, t], dq[live], goal[live])
        gap = wrap_angle(result.q - q[live, t + 1]).abs().amax(-1)
        if bool((gap > atol + rounding).any()):
            trial = int(live.nonzero()[int(gap.argmax())])
            raise TrajectoryError(
                f"{path}: trial {trial} step {t} does not replay (off by "
                f"{float(gap.max()):.3g} rad, allowed {atol:.3g})"
            )
        worst = max(worst, float(gap.max()))
        early = inside[live, t] if t > 0 else torch.zeros_like(gap, dtype=torch.bool)
        if bool(early.any()):
            trial = int(live.nonzero()[int(early.nonzero()[0])])
            raise TrajectoryError(f"{path}: trial {trial} was in its goal before step {t}")
    last = inside[torch.arange(trials), steps]
    if not torch.equal(last, reached):
        wrong = (last != reached).nonzero().squeeze(-1).tolist()
        raise TrajectoryError(f"{path}: reached disagrees with the replay for trials {wrong}")
    after = torch.arange(horizon + 1)[None] >= steps[:, None]
    final = q.gather(1, steps[:, None, None].expand(-1, 1, sim.n_joints))
    if not bool((q == final).all(-1)[after].all()):
        trial = int((~(q == final).all(-1) & after).any(1).nonzero()[0])
        raise TrajectoryError(f"{path}: trial {trial}'s states after its end do not repeat")
    figures = {
        "trials": trials,
        "success_rate": float(last.double().mean()),
        "max_replay_error": worst,
    }
    if summary is not None and (
        summary.get("trials") != trials or summary.get("success_rate") != figures["success_rate"]
    ):
        raise TrajectoryError(
            f"{path}: {trials} trials replay with success {figures['success_rate']}; the "
            f"summary says {summary.get('trials')} and {summary.get('success_rate')}"
        )
    return figures


def _check_summary(path: Path, data: dict[str, Any], summary: dict[str, Any]) -> None:
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        raise TrajectoryError(
            f"the summary lacks {missing}, which replay checks the file by (a run's "
            "summary.json holds them)"
        )
    expected = summary["trajectory_fingerprint"]
    if trajectory_fingerprint(data["settings"]) != expected:
        raise TrajectoryError(
            f"{path}: its settings (map, arm, max_step, collision, version) are not the run's "
            "(fingerprint differs from the summary's)"
        )
    if trajectory_digest(data) != summary.get("trajectory_digest"):
        raise TrajectoryError(f"{path}: its trials are not the ones the run saved (digest differs)")
    # what the file and the summary could both have been edited to agree on: checked against
    # what neither holds (the shipped map, the harness's own draw of the starts)
    q = data["q"]
    if data["goals"] != summary["goals"]:
        raise TrajectoryError(
            f"{path}: its goals are {data['goals']!r}; the run's summary says {summary['goals']!r}"
        )
    if q.shape[1] - 1 != summary["horizon"]:
        raise TrajectoryError(
            f"{path}: its trials run for {q.shape[1] - 1} steps; the run's horizon was "
            f"{summary['horizon']}"
        )
    named = _named_map(str(summary["map"]))
    if named is not None and named.to_text() != data["settings"]["map_text"]:
        raise TrajectoryError(
            f"{path}: its map is not {summary['map']!r}, the map the summary names (the "
            "obstacles or the goal differ)"
        )
    if summary["goals"] in ("map", "random"):
        _check_starts(path, data, int(summary["seed"]))


def _named_map(name: str):
    """The map a summary names (a shipped one or a file that exists), or ``None``."""
    from arm_env.world.maps import MAPS_DIR, load_map

    if (MAPS_DIR / f"{name}.txt").is_file() or Path(name).is_file():
        try:
            return load_map(name)
        except (OSError, ValueError):
            return None
    return None


def _check_starts(path: Path, data: dict[str, Any], seed: int) -> None:
    """A run with the map's goal starts its trials where the harness of its ``seed`` draws
    them (:func:`harness_generator`), and a run with random goals has the goals the harness
    draws first (:func:`harness_goals`): drawn again here, in the run's own dtype, and
    compared."""
    from arm_env.control.episode import ArmEpisodes

    settings, q = data["settings"], data["q"]
    sim = settings_sim(settings, DTYPES[settings["dtype"]])
    generator, goals = harness_generator(seed), None
    if data["goals"] == "random":
        goals = harness_goals(sim, q.shape[0], generator)
        wrong = (goals.cpu() != data["goal"]).any(-1)
        if bool(wrong.any()):
            raise TrajectoryError(
                f"{path}: trial {int(wrong.nonzero()[0])}'s goal is not the one the harness of "
                f"seed {seed} draws ({int(wrong.sum())} of {q.shape[0]} trials differ): the "
                "goals were chosen, not drawn"
            )
    drawn = ArmEpisodes(sim, q.shape[1] - 1).reset(q.shape[0], generator, goal=goals).q.cpu()
    off = (drawn != q[:, 0]).any(-1)
    if bool(off.any()):
        raise TrajectoryError(
            f"{path}: trial {int(off.nonzero()[0])} does not start where the harness of seed "
            f"{seed} starts it ({int(off.sum())} of {q.shape[0]} trials differ): the starts "
            "were chosen, not drawn"
        )


def _check_goals(path: Path, sim: ArmSim, kind: str, goal: Tensor) -> None:
    rows, cols = goal[:, 0], goal[:, 1]
    off = (rows < 0) | (rows >= sim.height) | (cols < 0) | (cols >= sim.width)
    if bool(off.any()):
        trial = int(off.nonzero()[0])
        raise TrajectoryError(f"{path}: trial {trial}'s goal {goal[trial].tolist()} is off the map")
    if kind == "map":
        if sim.goal is None:
            raise TrajectoryError(f"{path}: the file says the map's goal, but its map has none")
        wrong = (goal != sim.goal.cpu()).any(-1)
        if bool(wrong.any()):
            trial = int(wrong.nonzero()[0])
            raise TrajectoryError(
                f"{path}: trial {trial}'s goal {goal[trial].tolist()} is not the map's goal "
                f"cell {sim.goal.tolist()}"
            )
    elif kind in ("per-trial", "random"):
        blocked = sim.map.occupancy.cpu()[rows, cols]
        if bool(blocked.any()):
            trial = int(blocked.nonzero()[0])
            raise TrajectoryError(
                f"{path}: trial {trial}'s goal {goal[trial].tolist()} is an obstacle"
            )
    else:
        raise TrajectoryError(f"{path}: goals must be 'map', 'random' or 'per-trial', got {kind!r}")
