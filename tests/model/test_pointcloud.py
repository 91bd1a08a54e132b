import numpy as np
import pytest
import torch

from srvt_data.geometry import quat_xyzw_to_matrix
from srvt_model.pointcloud import (AugmentConfig, SceneBounds, augment_scene, crop_to_bounds, fuse_cameras, pad_batch)


def test_cube_round_trip_and_uniform_scale():
    b = SceneBounds()
    assert b.half_size == 0.5
    pts = torch.rand(100, 3) * b.extent + b.lo
    cube = b.to_cube(pts)
    assert torch.allclose(b.from_cube(cube), pts, atol=1e-6)
    assert cube.abs().max() <= 1.0 + 1e-6
    assert torch.allclose(b.to_cube(b.centre), torch.zeros(3))
    # uniform: distances scale by the same factor on every axis
    d_world = torch.cdist(pts[:10], pts[10:20])
    assert torch.allclose(torch.cdist(cube[:10], cube[10:20]), d_world / b.half_size, atol=1e-5)


def test_bad_bounds_raise():
    with pytest.raises(ValueError, match="scene bounds"):
        SceneBounds((0, 0, 0, 1, -1, 1))


def test_fuse_cameras_back_projects_a_plane_and_drops_invalid_depth():
    K = np.array([[50.0, 0, 16], [0, 50.0, 16], [0, 0, 1]])
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down -z
    cam_to_world[:3, 3] = [0, 0, 2.0]
    depth = np.full((32, 32), 1.2, np.float32)
    depth[0, 0] = 0.0
    rgb = np.full((32, 32, 3), 255, np.uint8)
    pts, cols = fuse_cameras([(rgb, depth, K, cam_to_world)])
    assert pts.shape == (32 * 32 - 1, 3) and np.allclose(pts[:, 2], 0.8, atol=1e-5)
    assert np.allclose(cols, 1.0)
    kept, _ = crop_to_bounds(pts, cols, SceneBounds((-0.1, -0.1, 0.7, 0.1, 0.1, 0.9)))
    assert 0 < len(kept) < len(pts) and np.all(np.abs(kept[:, :2]) <= 0.1)


def test_pad_batch_masks_padding_and_subsamples():
    clouds = [(np.ones((5, 3)), np.zeros((5, 3))), (np.ones((300, 3)), np.zeros((300, 3)))]
    pts, cols, mask = pad_batch(clouds, max_points=100)
    assert pts.shape == (2, 100, 3) and mask.sum(1).tolist() == [5, 100]


def test_augmentation_keeps_target_on_the_same_scene_point():
    bounds = SceneBounds()
    g = torch.Generator().manual_seed(0)
    points = torch.rand(64, 500, 3, generator=g) * bounds.extent + bounds.lo
    k = 123
    target = points[:, k].clone()
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]]).repeat(64, 1)
    new_points, new_pos, new_quat = augment_scene(points, target, quat, bounds, AugmentConfig(), g)
    # the target is still the same scene point, and the transform is rigid
    assert torch.allclose(new_points[:, k], new_pos, atol=1e-5)
    assert torch.allclose(torch.cdist(new_points[:, :50], new_points[:, 50:100]),
                          torch.cdist(points[:, :50], points[:, 50:100]), atol=1e-4)
    assert bool(bounds.contains(new_pos).all())
    shift = new_pos - target
    assert bool((shift.abs() <= 0.125 * bounds.extent + 1e-6).all())
    # the orientation turns with the scene: the yaw of R q equals the yaw of the points
    rot = torch.from_numpy(quat_xyzw_to_matrix(new_quat.numpy())).float()
    assert torch.allclose(rot[:, 2, 2], torch.ones(64), atol=1e-5)  # pure yaw
    yaw_q = torch.atan2(rot[:, 1, 0], rot[:, 0, 0])
    d0 = points[:, 7] - points[:, k]
    d1 = new_points[:, 7] - new_points[:, k]
    yaw_p = torch.atan2(d1[:, 1], d1[:, 0]) - torch.atan2(d0[:, 1], d0[:, 0])
    yaw_p = torch.remainder(yaw_p + np.pi, 2 * np.pi) - np.pi
    assert torch.allclose(yaw_q, yaw_p, atol=1e-4)
    assert yaw_q.abs().max() <= np.deg2rad(45) + 1e-5 and yaw_q.abs().max() > np.deg2rad(30)
