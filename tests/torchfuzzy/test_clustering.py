import pytest
import torch

from torchfuzzy.clustering import fuzzy_c_means, kmeans, subtractive_clustering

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
