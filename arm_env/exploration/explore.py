"""Exploration by action evolution (thesis chapter 7, §8.1.2): the GA finds action
sequences that bring the tip to the goal, for many start states at once, in blocks that
the ranks of a world share; fracturing (:mod:`arm_env.exploration.fracture`) cuts them into control
steps; datasets (:mod:`arm_env.exploration.dataset`) keep the result with its provenance — both
re-exported here.

- :func:`effort`: eq 7.1, ``Σ_{i,j} (n + 1 - i) · j · |g_ij|`` (joint ``i`` from the base,
  action ``j`` in the sequence; ``n + 1 - i`` is the thesis's ``4 - i`` for three joints).
- :func:`~arm_env.world.motion.execute`: the actions one after another, each executed as its
  control steps under the simulator's continuous collision.
- :func:`explore_global`: 9-gene chromosomes (3 actions × 3 joints in ``[-π, π]``), fitness
  eq 7.2 ``1 / (effort + 8 · dist²)`` with the smoothed obstacle-aware distance after the
  sequence.
- :func:`explore_local`: one action on an obstacle-free map towards a target point,
  Euclidean distance, the same effort weighting (more on joints nearer the base).
- :func:`explore_sharded`, :func:`explore_and_save`: many starts in blocks, each from its
  own random stream, checkpointed; the dataset a learning script explores for itself.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from arm_env.exploration.dataset import (
    DATASET_FORMAT,
    Exploration,
    Provenance,
    load_exploration,
    save_dataset,
)
from arm_env.exploration.fracture import Fractured, fracture
from arm_env.exploration.records import Solutions
from arm_env.world.motion import execute, move
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy.distributed import (
    BlockCheckpoints,
    CheckpointError,
    Progress,
    World,
    block_generator,
    blocks,
)
from torchfuzzy.ga import GAResult, GeneticAlgorithm

__all__ = [  # the exploration's names, and those of its fracturing and datasets
    "BLOCK_SIZE", "DATASET_FORMAT", "DISTANCE_WEIGHT", "Exploration", "Fractured", "Provenance",
    "consistency", "default_ga", "effort", "explore_and_save", "explore_block",
    "explore_global", "explore_local", "explore_sharded", "exploration_kind",
    "exploration_manifest",
    "fitness_value", "fracture", "load_exploration", "save_dataset",
]  # fmt: skip

DISTANCE_WEIGHT = 8.0  # eq 7.2


def effort(genes: Tensor, n_joints: int) -> Tensor:
    """Eq 7.1 for chromosomes ``(..., actions · n_joints)`` (action-major) → ``(...)``."""
    actions = genes.shape[-1] // n_joints
    g = genes.reshape(*genes.shape[:-1], actions, n_joints).abs()
    joint_weight = torch.arange(n_joints, 0, -1, device=genes.device, dtype=genes.dtype)
    action_weight = torch.arange(1, actions + 1, device=genes.device, dtype=genes.dtype)
    return (g * joint_weight * action_weight[:, None]).sum((-1, -2))


def fitness_value(effort_value: Tensor, distance: Tensor) -> Tensor:
    """Eq 7.2: ``1 / (effort + 8 · dist²)``."""
    return 1.0 / (effort_value + DISTANCE_WEIGHT * distance.square()).clamp_min(1e-12)


def default_ga(sim: ArmSim, actions: int = 3, **overrides) -> GeneticAlgorithm:
    """Table 7.1's GA for ``actions`` actions of the simulator's joints, genes in [-π, π]."""
    settings = {"genes": actions * sim.n_joints, "device": sim.device, "dtype": sim.dtype}
    settings.update(overrides)
    return GeneticAlgorithm(**settings)


def explore_global(
    sim: ArmSim,
    starts: Tensor,
    ga: GeneticAlgorithm | None = None,
    generator: torch.Generator | None = None,
    actions: int = 3,
    callback=None,
    goals: Tensor | None = None,
) -> Solutions:
    """Evolve an action sequence from every start state to the map's goal (eq 7.1, 7.2),
    or to each start's own goal cell ``goals`` ``(P, 2)``."""
    starts = sim.check_state(starts).reshape(-1, sim.n_joints)
    if goals is not None:
        if goals.shape != (starts.shape[0], 2) or goals.is_floating_point():
            raise ValueError(
                f"goals must be ({starts.shape[0]}, 2) integer cells, got {tuple(goals.shape)}"
            )
        goals = goals.to(sim.device)
    ga = ga or default_ga(sim, actions)
    if ga.genes != actions * sim.n_joints:
        raise ValueError(f"the GA must have {actions * sim.n_joints} genes, got {ga.genes}")
    n = sim.n_joints

    def fitness(chromosomes: Tensor, index: Tensor) -> Tensor:
        p, m, _ = chromosomes.shape
        plan = chromosomes.reshape(p * m, actions, n)
        start = starts[index].repeat_interleave(m, 0)
        final, _ = execute(sim, start, plan)
        goal = None if goals is None else goals[index].repeat_interleave(m, 0)
        distance = sim.distance(final[:, -1], goal)
        return fitness_value(effort(chromosomes, n), distance.reshape(p, m))

    result = ga.run(fitness, starts.shape[0], generator, callback=callback)
    return _solutions(sim, starts, result, actions, None, goals)


def explore_local(
    sim: ArmSim,
    starts: Tensor,
    targets: Tensor,
    ga: GeneticAlgorithm | None = None,
    generator: torch.Generator | None = None,
    callback=None,
) -> Solutions:
    """One action from each start towards a target point ``(P, 2)`` (§8.1.2): Euclidean
    distance, eq 7.1 effort for a single action, fitness eq 7.2."""
    starts = sim.check_state(starts).reshape(-1, sim.n_joints)
    if targets.shape != (starts.shape[0], 2):
        raise ValueError(
            f"targets must have shape ({starts.shape[0]}, 2), got {tuple(targets.shape)}"
        )
    targets = targets.to(sim.device, sim.dtype)
    ga = ga or default_ga(sim, 1)
    n = sim.n_joints

    def fitness(chromosomes: Tensor, index: Tensor) -> Tensor:
        p, m, _ = chromosomes.shape
        start = starts[index].repeat_interleave(m, 0)
        final, _ = move(sim, start, chromosomes.reshape(p * m, n))
        tip = sim.forward_kinematics(final)[:, -1]
        distance = (tip - targets[index].repeat_interleave(m, 0)).norm(dim=-1)
        return fitness_value(effort(chromosomes, n), distance.reshape(p, m))

    result = ga.run(fitness, starts.shape[0], generator, callback=callback)
    return _solutions(sim, starts, result, 1, targets)


def _solutions(sim, starts, result: GAResult, actions: int, targets, goals=None) -> Solutions:
    n = sim.n_joints
    best = result.best.reshape(-1, actions, n)
    states, _ = execute(sim, starts, best)
    final = states[:, -1]
    if targets is None:
        distance, reached = sim.distance(final, goals), sim.reached(final, goals)
    else:
        tip = sim.forward_kinematics(final)[:, -1]
        distance = (tip - targets).norm(dim=-1)
        reached = distance <= 0.5
    trial_actions = result.trial_best.reshape(result.trial_best.shape[0], -1, actions, n)
    return Solutions(
        starts=starts,
        actions=best,
        fitness=result.fitness,
        states=states,
        distance=distance,
        reached=reached,
        generations=result.generations,
        targets=targets,
        trial_actions=trial_actions.transpose(0, 1),
        goals=goals,
    )


# ------------------------------------------------------------- sharded exploration
#: start states per block of :func:`explore_sharded`.  A block is the unit of random
#: streams, of sharing between ranks and of checkpoints: its starts and its GA draw from
#: ``block_generator(seed, block)`` alone, so the result of a run is the same whatever the
#: number of ranks, and a resumed run redoes at most the blocks that were running.  Big
#: enough that the batched GA stays efficient, small enough that a kill loses little.
BLOCK_SIZE = 100


def explore_block(
    sim: ArmSim,
    seed: int,
    block: int,
    size: int,
    ga: GeneticAlgorithm,
    local: bool = False,
    callback=None,
    goals: bool = False,
) -> Solutions:
    """Block ``block`` (``size`` starts) of a run seeded ``seed``: random free starts (tip
    outside the goal for a global run; for a local one, targets at the tips of other random
    free states), then :func:`explore_global` or :func:`explore_local`, all drawn from the
    block's own stream.  ``goals``: a global run for every goal — each start its own goal
    cell (:meth:`ArmSim.sample_goals <arm_env.world.sim.ArmSim.sample_goals>`), the tip
    outside it."""
    g = block_generator(seed, block)
    if goals and not local:
        cells = sim.sample_goals(size, g)
        starts = sim.sample_free(size, g, outside_goal=True, goal=cells)
        return explore_global(sim, starts, ga, g, ga.genes // sim.n_joints, callback, cells)
    starts = sim.sample_free(size, g, outside_goal=not local)
    if not local:
        return explore_global(sim, starts, ga, g, ga.genes // sim.n_joints, callback)
    targets = sim.forward_kinematics(sim.sample_free(size, g))[:, -1]
    return explore_local(sim, starts, targets, ga, g, callback)


def exploration_kind(local: bool, goals: bool) -> str:
    """A dataset's ``kind``: ``local``, ``global`` (the map's goal) or ``goals`` (global,
    each start its own goal cell)."""
    if local and goals:
        raise ValueError("a local exploration has targets, not goal cells: goals=True is global")
    return "local" if local else "goals" if goals else "global"


def exploration_manifest(
    sim: ArmSim, starts: int, seed: int, ga: GeneticAlgorithm, local: bool, block_size: int,
    goals: bool = False,
) -> dict:  # fmt: skip
    """What determines the blocks of a run (a resumed run must match it)."""
    return {
        "format": DATASET_FORMAT,
        "map_text": sim.map.to_text(),
        "lengths": [float(x) for x in sim.params.lengths],
        "max_step": float(sim.max_step),
        "starts": int(starts),
        "seed": int(seed),
        "kind": exploration_kind(local, goals),
        "block_size": int(block_size),
        "ga": {k: v for k, v in ga.settings().items() if k not in ("device",)},
    }


def explore_sharded(
    sim: ArmSim,
    starts: int,
    seed: int,
    ga: GeneticAlgorithm,
    local: bool = False,
    block_size: int = BLOCK_SIZE,
    world: World | None = None,
    checkpoints: str | Path | None = None,
    callback=None,
    progress: bool | None = None,
    goals: bool = False,
) -> Solutions | None:
    """Explore ``starts`` random starts in blocks of ``block_size`` (:func:`explore_block`;
    ``goals``: each start its own goal cell),
    this rank's share of the blocks here, and return every block's solutions in block order
    on rank 0 (``None`` on the other ranks).

    With ``checkpoints`` (a folder), every finished block is saved there atomically and the
    blocks already there (of a killed or crashed run with the same settings) are reloaded
    instead of explored again; the remaining blocks are shared among the ranks of *this*
    run, so a run may resume with another number of ranks.  A folder made with other
    settings, or a corrupt block file, raises :class:`~torchfuzzy.distributed.CheckpointError`.

    ``progress``: a bar of starts done over all ranks (``None``: on a terminal only).
    """
    world = world or World()
    if starts < 1 or block_size < 1:
        raise ValueError(f"starts and block_size must be >= 1, got {starts}, {block_size}")
    parts = blocks(starts, block_size)
    store, seen = None, []
    if checkpoints is not None:
        store = BlockCheckpoints(
            checkpoints,
            exploration_manifest(sim, starts, seed, ga, local, block_size, goals),
            world,
        )
        seen = store.finished()
        if seen and seen[-1] >= len(parts):
            raise CheckpointError(f"{store.path(seen[-1])} is beyond the run's {len(parts)} blocks")
    # each finished block is reloaded by the lowest rank that sees its file (a rank sees the
    # files of its own filesystem: with a shared run folder that is rank 0)
    owner: dict[int, int] = {}
    for rank, found in enumerate(world.all_gather(seen)):
        for b in found:
            owner.setdefault(b, rank)
    mine: dict[int, Solutions] = {}
    for b, rank in owner.items():
        if rank == world.rank:
            mine[b] = Solutions.from_dict(store.load(b))
            if mine[b].batch_size != len(parts[b]):
                raise CheckpointError(
                    f"{store.path(b)} holds {mine[b].batch_size} solutions; block {b} of this "
                    f"run has {len(parts[b])} starts"
                )
    todo = world.share(b for b in range(len(parts)) if b not in owner)
    done = sum(len(parts[b]) for b in owner)
    disable = None if progress is None else not progress
    with Progress(starts, world, "explored starts", done, disable) as bar:
        for b in todo:
            solutions = explore_block(sim, seed, b, len(parts[b]), ga, local, callback, goals)
            solutions = solutions.to("cpu")
            if store is not None:
                store.save(b, solutions.as_dict())
            mine[b] = solutions
            bar.advance(len(parts[b]))
        gathered = world.gather(mine)
    if gathered is None:
        return None
    every = {b: s for part in gathered for b, s in part.items()}
    return Solutions.cat([every[b] for b in range(len(parts))]).to(sim.device)


def explore_and_save(
    sim: ArmSim,
    starts: int,
    path: str | Path,
    seed: int,
    trials: int = 1,
    max_generations: int = 300,
    world: World | None = None,
    checkpoints: str | Path | None = None,
    block_size: int | None = None,
    progress: bool | None = None,
    goals: bool = False,
) -> Fractured:
    """The global exploration a learning script runs when it is given no dataset:
    ``starts`` random free starts (tip outside the goal) in blocks (:func:`explore_sharded`,
    shared among the ranks of ``world``), the GA of Table 7.1 with ``trials`` trials, the
    solutions fractured and saved at ``path`` by rank 0 (:func:`save_dataset`).  Returns the
    fractured paths, rank 0's on every rank (no shared filesystem needed, no round trip
    through the file).

    ``block_size`` ``None``: one block of all the starts in a world of one — a learning
    script's few hundred starts are then one GA batch, whose bigger tensors use a second
    thread — and blocks of :data:`BLOCK_SIZE` in a world of several, so that the ranks have
    blocks to share (the dataset then differs from the one-process one: other blocks, other
    streams).  ``progress``: the bar of starts, as :func:`explore_sharded` draws it.
    ``goals``: every start its own goal cell (the exploration of a critic of every goal;
    the dataset's kind ``goals``)."""
    world = world or World()
    if block_size is None:
        block_size = BLOCK_SIZE if world.distributed else starts
    ga = default_ga(sim, trials=trials, max_generations=max_generations)
    solutions = explore_sharded(
        sim, starts, seed, ga, block_size=block_size, world=world, checkpoints=checkpoints,
        progress=progress, goals=goals,
    )  # fmt: skip
    fractured = None
    if solutions is not None:
        fractured = fracture(sim, solutions.starts, solutions.actions, solutions.goals)
        kind = exploration_kind(False, goals)
        save_dataset(path, sim, solutions, fractured, ga, seed, kind, world.size, block_size)
        fractured = fractured.to("cpu")
    return world.broadcast(fractured).to(sim.device)


def consistency(solutions_runs: list[Tensor]) -> float:
    """Solution consistency (§7.5): the standard deviation of each gene over repeated runs
    for the same start, averaged over genes and starts (radians); runs ``(P, genes)``."""
    stacked = torch.stack([s.reshape(s.shape[0], -1) for s in solutions_runs])  # (R, P, G)
    return float(wrap_angle(stacked - stacked[:1]).std(0).mean())
