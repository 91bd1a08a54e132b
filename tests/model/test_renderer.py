import numpy as np
import pytest
import torch

from srvt_model.hsp import hierarchical_argmax
from srvt_model.renderer import (BACKGROUND_DEPTH, VIEW_SETS, OrthographicViews, PointRenderer, RendererConfig,
                                 numpy_zbuffer, view_rotation)


@pytest.mark.parametrize("name", ["top", "front", "right", "down", "left", "back"])
def test_view_frames_are_rotations(name):
    r = view_rotation(name)
    assert torch.allclose(r @ r.T, torch.eye(3), atol=1e-6) and abs(torch.det(r).item() - 1) < 1e-6


def test_project_unproject_round_trip():
    views = OrthographicViews(VIEW_SETS[6], 224)
    cube = torch.rand(1000, 3) * 2 - 1
    uv, depth = views.project(cube)
    assert uv.shape == (1000, 6, 2) and depth.shape == (1000, 6)
    assert uv.min() >= 0 and uv.max() <= 224 and depth.min() >= 0 and depth.max() <= 2
    back = views.unproject(uv, depth)
    assert (back - cube[:, None]).abs().max() < 1e-5


def test_top_view_orientation():
    views = OrthographicViews(("top",), 100)
    uv, depth = views.project(torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]]))
    # +x is to the right, +y is up (small row), the highest point is nearest
    assert torch.allclose(uv[:, 0], torch.tensor([[100.0, 0.0], [0.0, 100.0]]))
    assert torch.allclose(depth[:, 0], torch.tensor([0.0, 2.0]))


def test_zbuffer_keeps_the_nearest_point():
    r = PointRenderer(RendererConfig(VIEW_SETS[4], 16, 0.0))
    cube = torch.tensor([[[0.1, 0.1, 0.5], [0.1, 0.1, -0.5], [0.1, 0.1, 0.0]]])
    index, depth = r.zbuffer(cube, torch.ones(1, 3, dtype=torch.bool))
    uv, _ = r.views.project(cube[0, 0])  # (V, 2): all three points share their pixel in top/down
    col, row = uv[0].floor().long()
    assert index[0, 0, row, col] == 0  # the top view sees the highest point
    col, row = uv[3].floor().long()
    assert index[0, 3, row, col] == 1  # the down view sees the lowest point
    assert (index[0, 0] >= 0).sum() == 1


@pytest.mark.parametrize("radius", [0.0, 1.34, 2.5])
def test_zbuffer_equals_numpy_reference(radius):
    g = torch.Generator().manual_seed(1)
    cube = torch.rand(1, 3000, 3, generator=g) * 2 - 1
    cube[0, 1500:2000] = cube[0, :500]  # exact duplicates: ties go to the lower index
    r = PointRenderer(RendererConfig(VIEW_SETS[4], 32, radius))
    index, _ = r.zbuffer(cube, torch.ones(1, 3000, dtype=torch.bool))
    uv, depth = r.views.project(cube[0])
    for v in range(4):
        ref = numpy_zbuffer(uv[:, v].numpy(), depth[:, v].numpy(), 32, radius)
        assert np.array_equal(index[0, v].numpy(), ref)


def test_splat_covers_the_pixels_whose_centres_lie_in_the_disc():
    r = PointRenderer(RendererConfig(("top",), 20, 1.34))
    cube = torch.tensor([[[0.03, -0.02, 0.0]]])
    index, _ = r.zbuffer(cube, torch.ones(1, 1, dtype=torch.bool))
    uv = r.views.project(cube[0])[0][0, 0]
    centres = torch.arange(20) + 0.5
    inside = ((centres[None, :] - uv[0]) ** 2 + (centres[:, None] - uv[1]) ** 2) <= 1.34**2
    assert torch.equal(index[0, 0] == 0, inside)


def test_channels_and_per_view_masks():
    r = PointRenderer(RendererConfig(VIEW_SETS[4], 24, 1.0))
    g = torch.Generator().manual_seed(2)
    cube = torch.rand(2, 400, 3, generator=g) * 1.6 - 0.8
    colors = torch.rand(2, 400, 3, generator=g)
    mask = torch.ones(2, 4, 400, dtype=torch.bool)
    mask[:, 3] = False  # nothing visible in the down view
    img = r.render(cube, colors, mask)
    index, depth = r.zbuffer(cube, mask)
    assert img.shape == (2, 4, 10, 24, 24)
    hit = index >= 0
    assert not hit[:, 3].any() and (img[:, 3, 6] == BACKGROUND_DEPTH).all() and (img[:, 3, :6] == 0).all()
    b, v, i, j = hit.nonzero(as_tuple=True)
    pid = index[b, v, i, j]
    assert torch.allclose(img[b, v, 0:3, i, j], cube[b, pid])
    assert torch.allclose(img[b, v, 3:6, i, j], colors[b, pid] * 2 - 1)
    d = img[:, :3, 6][hit[:, :3]]
    assert abs(d.mean().item()) < 0.2  # mean-centred over covered pixels (per view)
    for bb in range(2):
        for vv in range(3):
            dv = img[bb, vv, 6][hit[bb, vv]]
            assert abs(dv.mean().item()) < 1e-5
    # pixel-location channels: view index, row centre, column centre in [-1, 1]
    assert torch.allclose(img[0, :, 7, 0, 0], torch.linspace(-1, 1, 4))
    assert torch.isclose(img[0, 0, 8, 0, 5], torch.tensor(0.5 / 24 * 2 - 1)) and torch.isclose(img[0, 0, 9, 3, 0], torch.tensor(0.5 / 24 * 2 - 1))


@pytest.mark.parametrize("sr", [1, 2, 4])
def test_render_label_and_decode_share_one_pixel_convention(sr):
    """A point renders into pixel floor(u), is labelled at floor(u sr) and HSP decodes it within
    half a fine cell."""
    size = 16
    res = size * sr
    r = PointRenderer(RendererConfig(VIEW_SETS[4], size, 0.0))
    g = torch.Generator().manual_seed(3)
    cube = torch.rand(8, 3, generator=g) * 1.98 - 0.99
    uv, _ = r.views.project(cube)
    index, _ = r.zbuffer(cube[:, None], torch.ones(8, 1, dtype=torch.bool))
    for b in range(8):
        for v in range(4):
            col, row = uv[b, v].floor().long()
            assert index[b, v, row, col] == 0 and (index[b, v] >= 0).sum() == 1
    hm = r.views.heatmap_target(cube, res)
    flat = hm.flatten(2).argmax(-1)
    fine = (uv * sr).floor().long()
    assert torch.equal(flat, fine[..., 1] * res + fine[..., 0])
    decoded = hierarchical_argmax(hm, r.views)
    assert ((decoded - cube).abs() <= 1.0 / res + 1e-6).all()
