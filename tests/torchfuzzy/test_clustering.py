import pytest
import torch

from torchfuzzy import NotFittedError
from torchfuzzy.clustering import FuzzyCMeans, fuzzy_c_means, kmeans, subtractive_clustering

CENTRES = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]], dtype=torch.float64)


def _blobs(seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.cat(
        [c + 0.2 * torch.randn(150, 2, generator=g, dtype=torch.float64) for c in CENTRES]
    )


def _match(found):
    # each true centre has a found centre within 0.15
    d = torch.cdist(CENTRES, found)
    return bool((d.min(1).values < 0.15).all())


def test_kmeans_finds_blobs():
    centers, labels = kmeans(_blobs(), 3, torch.Generator().manual_seed(0))
    assert _match(centers) and labels.shape == (450,)


def test_fuzzy_c_means_finds_blobs_and_memberships_sum_to_one():
    centers, u = fuzzy_c_means(_blobs(), 3, generator=torch.Generator().manual_seed(0))
    assert _match(centers)
    torch.testing.assert_close(u.sum(1), torch.ones(450, dtype=torch.float64))
    assert (u.max(1).values > 0.8).float().mean() > 0.9


def test_subtractive_finds_blobs_and_stops_by_itself():
    centers = subtractive_clustering(_blobs(), radius=0.5)
    assert len(centers) == 3 and _match(centers)  # three blobs, three centres, no more
    assert len(subtractive_clustering(_blobs(), radius=0.5, n_centers=7)) == 7


def test_clustering_errors():
    with pytest.raises(ValueError, match=r"must be a floating-point \(N, D\) matrix"):
        kmeans(torch.zeros(5), 2)
    with pytest.raises(ValueError, match=r"n_clusters \(9\) must not exceed the 5 samples"):
        fuzzy_c_means(torch.zeros(5, 2), 9)
    with pytest.raises(ValueError, match="m \\(fuzzifier\\) must be > 1"):
        fuzzy_c_means(torch.rand(5, 2), 2, m=1.0)
    with pytest.raises(ValueError, match="x contains NaN"):
        subtractive_clustering(torch.tensor([[0.0, float("nan")]]))


INIT = torch.tensor([[1.0, 1.0], [3.0, 0.5], [0.5, 3.0]], dtype=torch.float64)


def test_fuzzy_c_means_in_float32_far_from_the_origin():
    reference = FuzzyCMeans(3, init=INIT).fit(_blobs())
    far = FuzzyCMeans(3, init=(INIT + 1000).float()).fit((_blobs() + 1000).float())
    gap = (far.memberships_.double() - reference.memberships_).abs().max()
    assert float(gap) < 1e-4  # torch.cdist on the raw data: 2.8e-2
    centres = far.cluster_centers_.double() - 1000
    assert float((centres - reference.cluster_centers_).abs().max()) < 1e-3


def test_fuzzy_c_means_reports_its_run_and_predicts_new_data():
    x = _blobs()
    model = FuzzyCMeans(3, generator=torch.Generator().manual_seed(0)).fit(x)
    history = torch.tensor(model.objective_history_)
    assert len(history) == model.n_iter_ and 1 < model.n_iter_ < 300
    assert bool((history[1:] <= history[:-1] + 1e-9).all())  # J never rises
    assert 0.9 < model.partition_coefficient_ <= 1.0  # three tight blobs: nearly crisp
    torch.testing.assert_close(model.predict(x), model.memberships_, rtol=0, atol=1e-6)
    new = model.predict(CENTRES)  # each true centre belongs to one cluster
    assert bool((new.max(1).values > 0.99).all()) and len(set(new.argmax(1).tolist())) == 3
    # a start from given centres needs few iterations and lands on the same partition
    started = FuzzyCMeans(3, init=model.cluster_centers_).fit(x)
    assert started.n_iter_ <= 3
    torch.testing.assert_close(started.memberships_, model.memberships_, rtol=0, atol=1e-5)
    # the partition coefficient spans [1/K, 1]: uniform noise is far less crisp
    noise = torch.rand(300, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    fuzzy = FuzzyCMeans(3, generator=torch.Generator().manual_seed(0)).fit(noise)
    assert 1 / 3 <= fuzzy.partition_coefficient_ < model.partition_coefficient_ - 0.2


def test_fuzzy_c_means_errors():
    with pytest.raises(NotFittedError, match="FuzzyCMeans is not fitted"):
        FuzzyCMeans(3).predict(CENTRES)
    with pytest.raises(ValueError, match=r"init must be 'random' or a \(3, D\) tensor"):
        FuzzyCMeans(3, init=torch.zeros(2, 2))
    with pytest.raises(ValueError, match="unknown init 'kmeans'"):
        FuzzyCMeans(3, init="kmeans")
    with pytest.raises(ValueError, match="init centres have 3 features, x has 2"):
        FuzzyCMeans(3, init=torch.zeros(3, 3, dtype=torch.float64)).fit(_blobs())
    model = FuzzyCMeans(3, generator=torch.Generator().manual_seed(0)).fit(_blobs())
    with pytest.raises(ValueError, match="x has 3 features, the clusters 2"):
        model.predict(torch.zeros(4, 3, dtype=torch.float64))
