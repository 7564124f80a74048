import math

import pytest
import torch

from torchfuzzy import GeneticAlgorithm


def _targets(p, genes, seed=0):
    return torch.rand(p, genes, generator=torch.Generator().manual_seed(seed)) * 4 - 2


def test_sphere_optimum_per_problem_and_independence():
    targets = _targets(6, 4)

    def sphere(x, index):
        return -(x - targets[index][:, None, :]).square().sum(-1)

    ga = GeneticAlgorithm(4, -5, 5, trials=2)
    result = ga.run(sphere, 6, torch.Generator().manual_seed(0))
    assert result.best.shape == (6, 4) and result.fitness.shape == (6,)
    torch.testing.assert_close(result.best, targets, atol=1e-3, rtol=0)
    assert bool((result.generations >= 2 * ga.stagnation).all())
    # a problem's answer does not depend on the other problems in the batch
    alone = GeneticAlgorithm(4, -5, 5, trials=2).run(
        lambda x, index: -(x - targets[3:4][:, None, :]).square().sum(-1),
        1,
        torch.Generator().manual_seed(5),
    )
    torch.testing.assert_close(alone.best[0], targets[3], atol=1e-3, rtol=0)


def test_rastrigin_global_optimum():
    def rastrigin(x):  # a fitness without problem indices sees every problem
        return -(10 * x.shape[-1] + (x.square() - 10 * torch.cos(2 * math.pi * x)).sum(-1))

    ga = GeneticAlgorithm(3, -5.12, 5.12)
    result = ga.run(rastrigin, 8, torch.Generator().manual_seed(0))
    solved = result.fitness > -1e-3
    assert int(solved.sum()) >= 6  # 8 independent runs of a multimodal function
    assert bool((result.fitness > -2.1).all())  # the rest sit in a next-best basin
    assert bool((result.best[solved].abs() < 0.01).all())


def test_seeded_runs_are_deterministic_and_history_is_recorded():
    def f(x):
        return -x.square().sum(-1)

    ga = GeneticAlgorithm(2, -1, 1, trials=2, max_generations=50)
    a = ga.run(f, 3, torch.Generator().manual_seed(7))
    b = ga.run(f, 3, torch.Generator().manual_seed(7))
    c = ga.run(f, 3, torch.Generator().manual_seed(8))
    assert torch.equal(a.best, b.best) and not torch.equal(a.best, c.best)
    best = a.history["best"]
    # one row per generation round of any trial: at least the longest run, at most all
    assert best.shape[1] == 3
    assert int(a.generations.max()) <= best.shape[0] <= int(a.generations.sum())
    for p in range(3):
        column = best[:, p][~torch.isnan(best[:, p])]
        assert column.numel() == int(a.generations[p])
    assert a.trial_best.shape == (2, 3, 2)


def test_trial_seeding_keeps_the_best():
    calls = []

    def f(x, index):
        calls.append(x.shape)
        return -(x - 0.3).abs().sum(-1)

    seeds = torch.full((2, 3), 0.3)
    ga = GeneticAlgorithm(3, -1, 1, trials=1, max_generations=1, stagnation=1)
    result = ga.run(f, 2, torch.Generator().manual_seed(0), seeds=seeds)
    torch.testing.assert_close(result.best, seeds)  # the seeded optimum survives
    assert calls[0] == (2, 100, 3) and calls[1] == (2, 60, 3)  # only new chromosomes evaluated


def test_generation_shares_follow_table_7_1():
    ga = GeneticAlgorithm(9)
    assert (ga.n_keep, ga.n_children, ga.n_mutate, ga.n_recreate) == (40, 40, 10, 10)
    elite = torch.zeros(5, 40, 9)
    elite[:, 0] = 1.0  # the winner
    fresh = ga.breed(elite, torch.Generator().manual_seed(0))
    assert fresh.shape == (5, 60, 9)
    winner_mutant = fresh[:, 40]
    assert bool(((winner_mutant - 1.0).abs() < 1.0).all())
    assert bool((fresh >= -math.pi).all() and (fresh <= math.pi).all())


def test_bad_configuration():
    with pytest.raises(ValueError, match="sum to 1"):
        GeneticAlgorithm(3, persistence=0.5)
    with pytest.raises(ValueError, match="high > low"):
        GeneticAlgorithm(2, 1.0, 1.0)
    ga = GeneticAlgorithm(2, trials=1, max_generations=2)
    with pytest.raises(ValueError, match=r"fitness must return shape \(3, 100\)"):
        ga.run(lambda x: x.sum(-1)[:, :5], 3)
    with pytest.raises(ValueError, match="seeds must have shape"):
        ga.run(lambda x: x.sum(-1), 3, seeds=torch.zeros(3, 5))


def test_callback_sees_every_generation_of_every_trial():
    calls = []

    def record(trial, generation, best, mean):
        calls.append((trial, generation, best.clone(), mean.clone()))

    ga = GeneticAlgorithm(2, -1, 1, trials=2, max_generations=12, stagnation=1000)
    result = ga.run(
        lambda x: -x.square().sum(-1), 3, torch.Generator().manual_seed(0), None, record
    )
    assert [(t, g) for t, g, _, _ in calls] == [(t, g) for t in range(2) for g in range(12)]
    assert all(b.shape == (3,) and m.shape == (3,) for _, _, b, m in calls)
    assert all(bool((b >= m).all()) for _, _, b, m in calls)  # the best beats the mean
    torch.testing.assert_close(calls[-1][2], result.history["best"][-1])


def test_per_gene_bounds_hold_for_every_chromosome():
    low, high = torch.tensor([-1.0, 0.0, 10.0]), torch.tensor([1.0, 0.5, 20.0])
    seen = []

    def fitness(x, index):  # with indices it sees only real chromosomes
        seen.append(x.clone())
        return x.sum(-1)  # pushes every gene to its upper bound

    ga = GeneticAlgorithm(3, low, high, trials=1, max_generations=60)
    result = ga.run(fitness, 4, torch.Generator().manual_seed(1))
    everything = torch.cat([x.reshape(-1, 3) for x in seen])
    assert bool((everything >= low).all() and (everything <= high).all())
    torch.testing.assert_close(result.best, high.expand(4, 3), atol=0.05, rtol=0)


def test_tolerance_decides_what_counts_as_progress():
    # improvements of a steadily improving fitness are small relative to its size: with a
    # large tolerance none counts, and the run stops after `stagnation` generations
    def slow(x):
        return 1000 - x.square().sum(-1)

    strict = GeneticAlgorithm(2, -1, 1, trials=1, stagnation=5, tolerance=0.5)
    lenient = GeneticAlgorithm(2, -1, 1, trials=1, stagnation=5, tolerance=0.0)
    a = strict.run(slow, 4, torch.Generator().manual_seed(2))
    b = lenient.run(slow, 4, torch.Generator().manual_seed(2))
    assert a.generations.tolist() == [5, 5, 5, 5]
    assert bool((b.generations > 5).all())
    with pytest.raises(ValueError, match="tolerance must be >= 0"):
        GeneticAlgorithm(2, tolerance=-0.1)
