"""What every arm control script shares: its common options, the one rule for the
harness's random starts, and the end of a run (evaluate → log → save trajectories →
summary).

- :class:`ArmRunArgs`: the options of every arm script (map, simulator backend, trials,
  horizon, on top of :class:`~experiment_tools.experiment.RunArgs`); :class:`ControlArgs` adds
  the saved trajectories of a script that judges one controller.
- :class:`ExplorationArgs`: the options of a script that learns from GA solutions.
- :func:`harness_generator`: the evaluation's random stream, ``seed + 1`` — the same seed
  gives every script the same start states, so their rows compare trial for trial.
- :func:`exploration_data`: the GA paths a script learns from, saved or explored afresh.
- :func:`script_argv`: the command line of a script run as a row of a table.
- :func:`finish_evaluation`: the harness's figures logged, drawn and saved, the summary
  written.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from arm_env.exploration.explore import Fractured, explore_and_save, load_exploration
from arm_env.harness.evaluate import HEADLINE_KEYS, Evaluation
from arm_env.harness.replay import trajectory_digest, trajectory_fingerprint, trajectory_settings
from arm_env.harness.report import log_evaluation
from arm_env.world.ccd import BACKENDS
from arm_env.world.sim import ArmSim
from experiment_tools.experiment import RunArgs, finish_run, option
from torchfuzzy.distributed import World

#: the thesis's arm reaches 9 cells (three segments of 3); ``--segments N`` keeps that reach
ARM_REACH = 9.0
#: the most segments an arm of the scripts may have (the neighbour grid of the critics'
#: features holds up to six angles; beyond, the ball tree: slower, not wrong)
MAX_SEGMENTS = 8


@dataclass
class ArmRunArgs(RunArgs):
    """The options of every arm script that judges controllers."""

    map: str = option("wall", "shipped map name or map file path")
    sim_backend: str = option("auto", "continuous collision", choices=BACKENDS)
    trials: int = option(100, "evaluation trials", interval="[1, inf)")
    horizon: int = option(50, "control steps per trial", interval="[1, inf)")
    segments: int = option(
        3, f"arm segments of equal length, {ARM_REACH:g} cells in all (the thesis's arm: 3)",
        interval=f"[1, {MAX_SEGMENTS}]",
    )  # fmt: skip

    @property
    def lengths(self) -> tuple[float, ...]:
        """The arm's segment lengths: ``segments`` equal ones reaching :data:`ARM_REACH`
        cells, as the thesis's three of 3 cells do."""
        return (ARM_REACH / self.segments,) * self.segments

    def make_sim(self, device: str | None = None, map_name: str | None = None) -> ArmSim:
        """The run's simulator: its map (or ``map_name``), arm, backend and device."""
        return ArmSim(
            self.map if map_name is None else map_name,
            lengths=self.lengths,
            device=self.device if device is None else device,
            backend=self.sim_backend,
        )


@dataclass
class ControlArgs(ArmRunArgs):
    """The options of every script that learns and judges one controller."""

    save_trajectories: str = option("", "save the trials' paths here")


@dataclass
class ExplorationArgs:
    """The options of a script that learns from a GA exploration (its own or a saved one)."""

    dataset: str = option("", "a saved exploration to learn from")
    starts: int = option(400, "starts explored without --dataset", interval="[1, inf)")
    ga_trials: int = option(1, "GA trials when exploring", interval="[1, inf)")
    max_generations: int = option(300, "GA generation cap", interval="[1, inf)")


def three_segments_only(args: ArmRunArgs, script: str) -> None:
    """Refuse ``--segments`` other than 3 by name for a script built for the thesis's arm (its
    models' inputs, its reference on the planner's grid): only ``evaluator_control.py``
    takes any number of segments."""
    if args.segments != 3:
        raise SystemExit(
            f"error: --segments {args.segments}: {script} is built for the thesis's arm of 3 "
            "segments; train/evaluator_control.py takes any (its reference OMPL's beyond 3)"
        )


def exploration_data(
    args: ExplorationArgs,
    sim: ArmSim,
    logdir: Path,
    world: World | None = None,
    progress: bool | None = None,
    goals: bool = False,
) -> tuple[Fractured, float]:
    """A learning script's GA paths: the saved exploration ``args.dataset`` (refused if it
    was made on another map or arm), or a fresh exploration of ``args.starts`` starts
    saved as ``logdir/exploration.pt`` (the blocks shared among the ranks of ``world``;
    rank 0's dataset on every rank).  Returns the fractured paths on the simulator's device
    and the seconds the exploration took (0 for a saved one).  ``progress``: the
    exploration's bar of starts (``None``: on a terminal only, ``False``: never).
    ``goals``: explore for every goal (each start its own goal cell)."""
    if args.dataset:
        return load_exploration(args.dataset, sim).fractured, 0.0
    begin = time.perf_counter()
    fractured = explore_and_save(
        sim, args.starts, logdir / "exploration.pt", args.seed, args.ga_trials,
        args.max_generations, world, progress=progress, goals=goals,
    )  # fmt: skip
    return fractured, time.perf_counter() - begin


def script_argv(script: str | Path, args: ArmRunArgs, out: Path) -> list[str]:
    """The command line that runs an arm control script as a row of a table (a comparison,
    a map sweep): this run's seed, device, backend, trials, horizon and ``--quick``, its
    logs, summary and trajectories under ``out``; the caller adds the row's own options."""
    argv = [
        sys.executable, str(script),
        "--seed", str(args.seed),
        "--device", args.device,
        "--sim-backend", args.sim_backend,
        "--trials", str(args.trials),
        "--horizon", str(args.horizon),
        "--segments", str(args.segments),
        "--logdir", str(out),
        "--summary-json", str(out / "summary.json"),
        "--save-trajectories", str(out / "trajectories.pt"),
    ]  # fmt: skip
    return argv + (["--quick"] if args.quick else [])


def finish_evaluation(
    writer,
    logdir: Path,
    sim: ArmSim,
    evaluation: Evaluation,
    args: ControlArgs,
    identity: dict[str, Any],
    figures: dict[str, Any],
    begin: float,
    world: World | None = None,
) -> dict[str, Any]:
    """The end of an arm control run: the evaluation logged to TensorBoard and drawn into
    ``logdir``, the trials' paths saved (``--save-trajectories``), and the summary —
    ``map``, ``sim_backend``, ``identity`` (which controller), the harness's headline
    figures, ``trials``, ``horizon``, ``world_size``, the script's own ``figures``, the
    ``trajectory_fingerprint`` of the run's settings (and with saved trajectories their
    ``trajectory_digest``: ``replay_trajectories(path, summary=summary)`` checks that the file
    is the one this run wrote) and ``seconds`` since ``begin`` — printed and written
    (:func:`finish_run`).  Returns the summary."""
    log_evaluation(writer, "evaluation", sim, evaluation, folder=logdir)
    pinned = {"trajectory_fingerprint": trajectory_fingerprint(trajectory_settings(sim))}
    unsaved = None  # the summary is written even when the trajectories cannot be
    if args.save_trajectories:
        try:
            evaluation.save_trajectories(args.save_trajectories, sim)
            pinned["trajectory_digest"] = trajectory_digest(evaluation.trajectory_data(sim))
        except OSError as error:
            unsaved = error
    harness = evaluation.summary()
    summary = {
        "map": sim.map.name,
        "sim_backend": sim.ccd.backend,
        **identity,
        **{k: harness[k] for k in HEADLINE_KEYS},
        "mean_steps": harness["mean_steps"],
        "blocked_step_fraction": harness["blocked_step_fraction"],
        "trials": args.trials,
        "horizon": args.horizon,
        "seed": args.seed,  # replay draws the starts (and random goals) again from it
        "goals": evaluation.goal_kind,
        "reference": evaluation.reference,  # grid (the planner's), ompl, or none
        "world_size": (world or World()).size,
        **figures,
        **pinned,
        "seconds": time.perf_counter() - begin,
    }
    finish_run(writer, logdir, summary, args.summary_json or None)
    if unsaved is not None:
        raise SystemExit(
            f"--save-trajectories {args.save_trajectories}: {unsaved.strerror}; the run's "
            f"summary is in {logdir / 'summary.json'}"
        )
    return summary
