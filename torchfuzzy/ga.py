"""A real-valued genetic algorithm batched over many independent problems (thesis ch. 7,
Table 7.1, §7.4).

Populations are ``(problems, population, genes)`` tensors; one generation of every active
problem is a handful of tensor operations.  Each generation keeps the fittest part
(persistence, separated by ``topk`` rather than a full sort, §7.4.1), breeds children by
blend crossover of parents drawn with a half-normal distribution over the fittest ranks
(procreation), adds mutated copies of fit members (mutation) including one of the winner
(winner mutation), and fresh random chromosomes (recreation).  A problem stops after
``stagnation`` generations without improvement (or at ``max_generations``); several trials
run one after another, each seeded with the previous trial's best (§7.4.2).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchfuzzy._validation import check_size


@dataclass
class GAResult:
    """What :meth:`GeneticAlgorithm.run` returns, per problem.

    Attributes:
        best: ``(P, genes)`` the fittest chromosome found over all trials.
        fitness: ``(P,)`` its fitness.
        generations: ``(P,)`` generations run, summed over trials.
        history: per-generation ``best`` and ``mean`` fitness, each ``(T, P)`` (NaN where a
            problem had already stopped), trials one after another.
        trial_best: ``(trials, P, genes)`` the best of each trial.
        trial_fitness: ``(trials, P)``.
    """

    best: Tensor
    fitness: Tensor
    generations: Tensor
    history: dict[str, Tensor] = field(default_factory=dict)
    trial_best: Tensor | None = None
    trial_fitness: Tensor | None = None


class GeneticAlgorithm:
    """Real-valued GA of Table 7.1, maximising a batched fitness.

    Args:
        genes: chromosome length.
        low, high: gene bounds, scalars or ``(genes,)``.
        population: chromosomes per problem (Table 7.1: 100).
        persistence, procreation, mutation, recreation: shares of each new generation
            (Table 7.1: 40 %, 40 %, 10 %, 10 %); the winner's mutant is one of the mutation
            share.
        stagnation: stop a problem after this many generations without improvement (30).
        tolerance: an improvement counts when it exceeds ``tolerance · |best|`` (relative), so
            that endless refinement in the last digits does not keep a problem running.
        max_generations: per trial, whatever happens.
        trials: independent runs, each seeded with the previous best (5).
        mutation_scale: standard deviation of mutation noise as a share of ``high - low``.
        parent_spread: standard deviation of the half-normal parent rank distribution, as a
            share of the fittest part (0.5: half the parents come from its top 34 %).
        device, dtype: of the populations.
    """

    def __init__(
        self,
        genes: int,
        low: float | Tensor = -math.pi,
        high: float | Tensor = math.pi,
        population: int = 100,
        persistence: float = 0.4,
        procreation: float = 0.4,
        mutation: float = 0.1,
        recreation: float = 0.1,
        stagnation: int = 30,
        tolerance: float = 1e-2,
        max_generations: int = 300,
        trials: int = 5,
        mutation_scale: float = 0.05,
        parent_spread: float = 0.5,
        device=None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.genes = check_size(genes, "genes")
        self.population = check_size(population, "population", minimum=4)
        shares = {
            "persistence": persistence,
            "procreation": procreation,
            "mutation": mutation,
            "recreation": recreation,
        }
        for name, share in shares.items():
            if not 0 <= share <= 1:
                raise ValueError(f"{name} must lie in [0, 1], got {share}")
        if abs(sum(shares.values()) - 1) > 1e-9:
            raise ValueError(f"the shares must sum to 1, got {sum(shares.values())} ({shares})")
        self.n_keep = max(1, round(persistence * population))
        self.n_mutate = max(1, round(mutation * population))  # includes the winner's mutant
        self.n_recreate = round(recreation * population)
        self.n_children = population - self.n_keep - self.n_mutate - self.n_recreate
        if self.n_children < 0:
            raise ValueError("population too small for these shares")
        self.stagnation = check_size(stagnation, "stagnation")
        if not tolerance >= 0:
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        self.tolerance = float(tolerance)
        self.max_generations = check_size(max_generations, "max_generations")
        self.trials = check_size(trials, "trials")
        self.mutation_scale = float(mutation_scale)
        self.parent_spread = float(parent_spread)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        kw = {"device": self.device, "dtype": dtype}
        self.low = torch.as_tensor(low, **kw).expand(genes).clone()
        self.high = torch.as_tensor(high, **kw).expand(genes).clone()
        if not bool((self.high > self.low).all()):
            raise ValueError("every gene needs high > low")

    def settings(self) -> dict[str, object]:
        """The configuration, for provenance records."""
        return {
            "genes": self.genes,
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "population": self.population,
            "keep": self.n_keep,
            "children": self.n_children,
            "mutants": self.n_mutate,
            "recreated": self.n_recreate,
            "stagnation": self.stagnation,
            "tolerance": self.tolerance,
            "max_generations": self.max_generations,
            "trials": self.trials,
            "mutation_scale": self.mutation_scale,
            "parent_spread": self.parent_spread,
        }

    # ------------------------------------------------------------------ randomness
    def _rand(self, *shape: int, generator: torch.Generator | None) -> Tensor:
        device = generator.device if generator is not None else self.device
        return torch.rand(shape, generator=generator, device=device, dtype=self.dtype).to(
            self.device
        )

    def _randn(self, *shape: int, generator: torch.Generator | None) -> Tensor:
        device = generator.device if generator is not None else self.device
        return torch.randn(shape, generator=generator, device=device, dtype=self.dtype).to(
            self.device
        )

    def random(self, problems: int, count: int, generator=None) -> Tensor:
        """``(problems, count, genes)`` chromosomes uniform within the bounds."""
        return self.low + (self.high - self.low) * self._rand(
            problems, count, self.genes, generator=generator
        )

    def _mutate(self, chromosomes: Tensor, generator) -> Tensor:
        """Gaussian noise on every gene, each mutant with its own scale drawn log-uniformly
        from ``mutation_scale / 100`` to ``mutation_scale`` of the gene range, so that some
        mutants explore and others refine."""
        noise = self._randn(*chromosomes.shape, generator=generator)
        exponent = self._rand(*chromosomes.shape[:-1], 1, generator=generator)
        scale = self.mutation_scale * 100.0 ** (-exponent)
        noise = noise * scale * (self.high - self.low)
        return torch.maximum(torch.minimum(chromosomes + noise, self.high), self.low)

    # ------------------------------------------------------------------ one generation
    def breed(self, elite: Tensor, generator=None) -> Tensor:
        """The new chromosomes of a generation from the fittest part ``elite``
        ``(P, keep, genes)`` (sorted best first): children, mutants (the first one the
        winner's) and fresh ones, ``(P, population - keep, genes)``."""
        p, keep, genes = elite.shape
        parts = []
        if self.n_children:
            ranks = self._randn(p, self.n_children, 2, generator=generator).abs()
            ranks = (ranks * (self.parent_spread * keep)).long().clamp_max(keep - 1)
            parents = elite.gather(1, ranks.reshape(p, -1, 1).expand(-1, -1, genes)).reshape(
                p, self.n_children, 2, genes
            )
            # blend crossover (BLX-0.25): each gene anywhere on the parents' span, widened by
            # a quarter on both sides
            u = self._rand(p, self.n_children, genes, generator=generator) * 1.5 - 0.25
            child = parents[:, :, 0] + u * (parents[:, :, 1] - parents[:, :, 0])
            parts.append(torch.maximum(torch.minimum(child, self.high), self.low))
        donors = torch.randint(
            0,
            keep,
            (p, self.n_mutate - 1),
            generator=generator,
            device=generator.device if generator is not None else self.device,
        ).to(self.device)
        sources = torch.cat(
            [elite[:, :1], elite.gather(1, donors[..., None].expand(-1, -1, genes))], 1
        )
        parts.append(self._mutate(sources, generator))
        if self.n_recreate:
            parts.append(self.random(p, self.n_recreate, generator))
        return torch.cat(parts, 1)

    # ------------------------------------------------------------------ the run
    def run(
        self,
        fitness: Callable[..., Tensor],
        problems: int,
        generator: torch.Generator | None = None,
        seeds: Tensor | None = None,
        callback: Callable[[int, int, Tensor, Tensor], None] | None = None,
    ) -> GAResult:
        """Maximise ``fitness`` for ``problems`` independent problems.

        Args:
            fitness: ``fitness(x)`` with ``x`` ``(P, m, genes)`` → ``(P, m)``, or
                ``fitness(x, problems)`` taking also the ``(P,)`` indices of the problems in
                ``x`` (then only problems still running are evaluated).  Only new
                chromosomes are evaluated: the kept ones keep their fitness.
            problems: ``P``.
            generator: makes the run deterministic.
            seeds: ``(P, genes)`` chromosomes put into the first trial's population.
            callback: ``callback(trial, generation, best, mean)`` with ``(P,)`` tensors.
        """
        check_size(problems, "problems")
        takes_index = len(inspect.signature(fitness).parameters) >= 2
        everyone = torch.arange(problems, device=self.device)

        def evaluate(x: Tensor, index: Tensor) -> Tensor:
            if takes_index:
                value = fitness(x, index)
            else:  # a fitness without indices sees every problem
                full = x.new_zeros(problems, *x.shape[1:])
                full[index] = x
                value = fitness(full)[index]
            if value.shape != x.shape[:2]:
                raise ValueError(
                    f"fitness must return shape {tuple(x.shape[:2])}, got {tuple(value.shape)}"
                )
            return torch.nan_to_num(value.to(self.dtype), nan=-math.inf)

        best = seeds.to(self.device, self.dtype).clone() if seeds is not None else None
        if best is not None and best.shape != (problems, self.genes):
            raise ValueError(
                f"seeds must have shape {(problems, self.genes)}, got {tuple(best.shape)}"
            )
        best_fit = torch.full((problems,), -math.inf, device=self.device, dtype=self.dtype)
        generations = torch.zeros(problems, dtype=torch.long, device=self.device)
        history_best, history_mean = [], []
        trial_best, trial_fit = [], []
        for trial in range(self.trials):
            pop = self.random(problems, self.population, generator)
            if best is not None:
                pop[:, 0] = best
            fit = evaluate(pop, everyone)
            winner = fit.argmax(1)
            t_best = pop[everyone, winner].clone()
            t_fit = fit[everyone, winner].clone()
            # the running problems' state, compacted as problems stop; rows of `active`
            active, stale = everyone.clone(), torch.zeros_like(everyone)
            a_pop, a_fit, a_best, a_bestfit = pop, fit, t_best.clone(), t_fit.clone()
            for generation in range(self.max_generations):
                keep_fit, order = a_fit.topk(self.n_keep, dim=1)  # the fittest part
                elite = a_pop.gather(1, order[..., None].expand(-1, -1, self.genes))
                fresh = self.breed(elite, generator)
                fresh_fit = evaluate(fresh, active)
                a_pop = torch.cat([elite, fresh], 1)
                a_fit = torch.cat([keep_fit, fresh_fit], 1)
                gen_fit, gen_arg = a_fit.max(1)
                better = gen_fit > a_bestfit  # always keep the best seen
                significant = gen_fit > a_bestfit + self.tolerance * a_bestfit.abs()
                a_best = torch.where(
                    better[:, None],
                    a_pop.gather(1, gen_arg[:, None, None].expand(-1, 1, self.genes))[:, 0],
                    a_best,
                )
                a_bestfit = torch.where(better, gen_fit, a_bestfit)
                stale = torch.where(significant, 0, stale + 1)
                generations[active] += 1
                row_best = torch.full_like(best_fit, math.nan)
                row_mean = torch.full_like(best_fit, math.nan)
                row_best[active] = a_bestfit
                row_mean[active] = a_fit.mean(1)
                history_best.append(row_best)
                history_mean.append(row_mean)
                if callback is not None:
                    callback(trial, generation, row_best, row_mean)
                running = stale < self.stagnation
                if generation + 1 == self.max_generations or not bool(running.all()):
                    t_best[active], t_fit[active] = a_best, a_bestfit  # results out
                    if generation + 1 == self.max_generations:
                        break
                    keep = running.nonzero().squeeze(-1)
                    active, stale = active[keep], stale[keep]
                    a_pop, a_fit = a_pop[keep], a_fit[keep]
                    a_best, a_bestfit = a_best[keep], a_bestfit[keep]
                    if active.numel() == 0:
                        break
            trial_best.append(t_best.clone())
            trial_fit.append(t_fit.clone())
            better = t_fit > best_fit
            best = t_best if best is None else torch.where(better[:, None], t_best, best)
            best_fit = torch.where(better, t_fit, best_fit)
        return GAResult(
            best,
            best_fit,
            generations,
            {"best": torch.stack(history_best), "mean": torch.stack(history_mean)},
            torch.stack(trial_best),
            torch.stack(trial_fit),
        )
