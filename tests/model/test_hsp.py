import pytest
import torch

from srvt_model.hsp import HSPConfig, dense_argmax, hierarchical_argmax, hsp_num_points, sample_heatmaps
from srvt_model.renderer import VIEW_SETS, OrthographicViews
from srvt_model.synthetic import unimodal_heatmaps


@pytest.mark.parametrize("num_views", [3, 4, 5])
@pytest.mark.parametrize("size", [32, 48])
def test_hsp_equals_dense_argmax_on_unimodal_heatmaps(num_views, size):
    g = torch.Generator().manual_seed(size + num_views)
    views = OrthographicViews(VIEW_SETS[num_views], size)
    hm = unimodal_heatmaps(views, size, 8, g)
    dense = dense_argmax(hm, views)
    hsp = hierarchical_argmax(hm, views, config=HSPConfig(coarse_res=8, refine_factor=4, window=2))
    assert torch.equal(hsp, dense)
    # and it is the true maximum of the score on the lattice
    scores = sample_heatmaps(hm, views, dense[:, None])
    jitter = dense[:, None] + (torch.randint(-1, 2, (8, 50, 3), generator=g) * 2.0 / size)
    assert (sample_heatmaps(hm, views, jitter) <= scores + 1e-7).all()


def test_hsp_finds_one_hot_peaks_narrower_than_its_coarse_stride():
    views = OrthographicViews(VIEW_SETS[4], 64)
    cube = torch.rand(6, 3, generator=torch.Generator().manual_seed(0)) * 1.9 - 0.95
    hm = views.heatmap_target(cube, 64)
    assert torch.equal(hierarchical_argmax(hm, views, config=HSPConfig(coarse_res=8)), dense_argmax(hm, views))


def test_hsp_scores_a_small_fraction_of_the_points():
    assert hsp_num_points(224) <= 0.02 * 224**3
    assert hsp_num_points(896) <= 0.0001 * 896**3
