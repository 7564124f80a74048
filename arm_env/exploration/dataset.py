"""Exploration datasets: GA solutions and their fractured control steps saved with their
provenance (map, arm, GA settings, seed, versions), one file per run, and reloaded with a
check that they were made on the same map and arm."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from arm_env.exploration.fracture import Fractured
from arm_env.exploration.records import Solutions
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import InputError
from torchfuzzy.distributed import atomic_save
from torchfuzzy.ga import GeneticAlgorithm

#: version 2: solutions and fractured transitions saved as tensor records
DATASET_FORMAT = "arm_env.exploration/2"


@dataclass
class Provenance:
    """Where an exploration dataset came from."""

    map_text: str
    map_name: str
    lengths: tuple[float, ...]
    max_step: float
    ga: dict
    seed: int
    kind: str  # "global", "goals" (each start its own goal cell) or "local"
    versions: dict[str, str]
    world_size: int = 1  # processes that explored it
    block_size: int | None = None  # starts per random stream (None: one stream, an old run)


def _versions() -> dict[str, str]:
    import torchfuzzy

    return {"torchfuzzy": str(torchfuzzy.__version__), "torch": str(torch.__version__)}


class DatasetError(InputError):
    """An exploration dataset that cannot be learnt from: unreadable, of another format,
    map or arm, or holding a non-finite value; the message names the file."""


def _check_finite(path: Path, data: dict, prefix: str = "") -> None:
    """Every floating tensor of ``data`` (nested dicts too) finite, or a
    :class:`DatasetError` naming the field and the first bad row."""
    for name, value in data.items():
        if isinstance(value, dict):
            _check_finite(path, value, f"{prefix}{name}.")
        elif isinstance(value, torch.Tensor) and value.is_floating_point():
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                row = int(bad.reshape(bad.shape[0], -1).any(1).nonzero()[0]) if bad.dim() else 0
                raise DatasetError(
                    f"{path}: {prefix}{name} row {row} is not finite ({int(bad.sum())} "
                    "values in all); a critic would learn NaN from it"
                )


def save_dataset(
    path: str | Path,
    sim: ArmSim,
    solutions: Solutions,
    fractured: Fractured,
    ga: GeneticAlgorithm,
    seed: int,
    kind: str,
    world_size: int = 1,
    block_size: int | None = None,
) -> Path:
    """Save solutions and their fractured steps (:func:`arm_env.exploration.fracture.fracture` of
    them) with provenance, one file per run (written atomically: a reader never sees half a
    dataset)."""
    if fractured.lengths.shape[0] != solutions.starts.shape[0]:
        raise ValueError(
            f"{fractured.lengths.shape[0]} fractured paths for {solutions.starts.shape[0]} "
            "solutions: fracture the solutions being saved"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    provenance = Provenance(
        sim.map.to_text(),
        sim.map.name,
        tuple(sim.params.lengths),
        sim.max_step,
        ga.settings(),
        int(seed),
        kind,
        _versions(),
        int(world_size),
        block_size,
    )
    tensors = {k: v for k, v in solutions.to("cpu").as_dict().items() if v is not None}
    tensors["fractured"] = fractured.to("cpu").as_dict()
    atomic_save({"format": DATASET_FORMAT, "provenance": asdict(provenance), **tensors}, path)
    return path


@dataclass
class Exploration:
    """A saved exploration as :func:`load_exploration` reads it: the GA's solutions, their
    fractured control steps (on the simulator's device) and where they came from."""

    solutions: Solutions
    fractured: Fractured
    provenance: Provenance


def load_exploration(path: str | Path, sim: ArmSim) -> Exploration:
    """Reload a dataset written by :func:`save_dataset` for ``sim``: refused with a
    :class:`DatasetError` naming the file when it is unreadable, of another format, made on
    another map or arm, malformed, holding a non-finite value, or holding a step the
    simulator does not make (:func:`_check_transitions`: a fabricated or edited dataset is
    refused with the step named)."""
    path = Path(path)
    data = _read(path)
    try:
        provenance = Provenance(
            **{**data["provenance"], "lengths": tuple(data["provenance"]["lengths"])}
        )
    except (KeyError, TypeError) as error:
        raise DatasetError(f"{path}: its provenance is malformed ({error})") from None
    if provenance.map_text != sim.map.to_text():
        raise DatasetError(
            f"{path} was explored on map {provenance.map_name!r}, not on {sim.map.name!r} "
            "(the maps differ)"
        )
    if provenance.lengths != tuple(sim.params.lengths) or not math.isclose(
        provenance.max_step, sim.max_step
    ):
        raise DatasetError(
            f"{path} was explored with lengths {provenance.lengths}, "
            f"max_step {provenance.max_step}; "
            f"this arm has {tuple(sim.params.lengths)}, {sim.max_step}"
        )
    records = {k: v for k, v in data.items() if k not in ("format", "provenance", "fractured")}
    try:
        solutions = Solutions.from_dict(records)
        fractured = Fractured.from_dict(data["fractured"])
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise DatasetError(f"{path}: its records are malformed ({error})") from None
    if fractured.n_paths != solutions.batch_size:
        raise DatasetError(
            f"{path}: {fractured.n_paths} fractured paths for {solutions.batch_size} solutions"
        )
    fractured = fractured.to(sim.device)
    goals = None
    if solutions.goals is not None:
        goals = solutions.goals.to(sim.device)
        if goals.shape != (solutions.batch_size, 2) or goals.is_floating_point():
            raise DatasetError(f"{path}: goals must be ({solutions.batch_size}, 2) integer cells")
        try:
            sim.reached(solutions.starts.to(sim.device), goals)  # the cells on the map
        except ValueError as error:
            raise DatasetError(f"{path}: {error}") from None
    _check_transitions(path, sim, fractured, solutions.starts.to(sim.device), goals)
    return Exploration(solutions, fractured, provenance)


#: how far a re-executed step may end from the recorded one, radians per joint (a dataset
#: explored with the other collision backend, or on another device, differs by rounding)
STEP_ATOL = 1e-5


def _check_transitions(path: Path, sim: ArmSim, fractured: Fractured, starts, goals=None) -> None:
    """Every recorded control step is one the simulator makes: each path starts at its
    solution's start and chains (a step starts where the last one ended), every step is
    within ``±max_step`` per joint, and executed from its state it ends within
    :data:`STEP_ATOL` of the recorded next state, blocked and in the goal exactly where the
    record says.  All of them, in one batched step (the main job's 400 paths: about 6 000
    steps, a few milliseconds).  ``goals`` ``(P, 2)``: each path's own goal cell (in the
    goal exactly where the record says, for that cell)."""
    n, t = sim.n_joints, fractured.transitions
    for name in ("state", "action", "next_state"):
        value = getattr(t, name)
        if value.dim() != 2 or value.shape[1] != n or not value.is_floating_point():
            raise DatasetError(
                f"{path}: fractured {name} must be floating (steps, {n}), got "
                f"{value.dtype} {tuple(value.shape)}"
            )
    state, action, nxt = (getattr(t, k).to(sim.dtype) for k in ("state", "action", "next_state"))
    first = fractured.begins
    gap = wrap_angle(state[first] - starts.to(state)).abs().amax(-1)
    if bool((gap > STEP_ATOL).any()):
        row = int(first.nonzero()[int(gap.argmax())])
        raise DatasetError(f"{path}: fractured step {row} does not start at its solution's start")
    chain = wrap_angle(state[1:] - nxt[:-1]).abs().amax(-1) > STEP_ATOL
    chain &= ~first[1:]
    if bool(chain.any()):
        row = int(chain.nonzero()[0]) + 1
        raise DatasetError(f"{path}: fractured step {row} does not start where step {row - 1} ends")
    large = (action.abs() > sim.max_step * (1 + 1e-6)).any(-1)
    if bool(large.any()):
        raise DatasetError(
            f"{path}: fractured step {int(large.nonzero()[0])} is larger than max_step"
        )
    goal = None if goals is None else goals[fractured.path.to(goals.device)]
    result = sim.step(state, action, goal)
    off = wrap_angle(result.q - nxt).abs().amax(-1)
    wrong = (
        (off > STEP_ATOL)
        | (result.blocked != fractured.blocked.to(result.blocked.device))
        | (result.reached != t.terminated.to(result.reached.device))
    )
    if bool(wrong.any()):
        row = int(wrong.nonzero()[0])
        raise DatasetError(
            f"{path}: fractured step {row} is not what the simulator does from its state "
            f"(ends {float(off[row]):.3g} rad from the record; blocked "
            f"{bool(result.blocked[row])}, in the goal {bool(result.reached[row])} — the "
            f"record says {bool(fractured.blocked[row])}, {bool(t.terminated[row])})"
        )


def _read(path: Path) -> dict:
    """A dataset file's contents, of this format and finite, or a :class:`DatasetError`."""
    try:
        data = torch.load(path, weights_only=True)
    except Exception as error:  # torch raises several types for a truncated or foreign file
        raise DatasetError(f"{path} is not a readable exploration dataset ({error})") from None
    if not isinstance(data, dict) or not str(data.get("format", "")).startswith(
        "arm_env.exploration/"
    ):
        raise DatasetError(f"{path} is not an arm_env exploration dataset")
    if data["format"] != DATASET_FORMAT:
        raise DatasetError(
            f"{path} is an exploration dataset in format {data['format']!r}; this version "
            f"reads {DATASET_FORMAT!r} (explore again to rebuild it)"
        )
    _check_finite(path, {k: v for k, v in data.items() if k not in ("format", "provenance")})
    return data
