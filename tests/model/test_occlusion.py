import numpy as np
import pytest

from srvt_model.occlusion import OcclusionConfig, occluder_mask, timed_occluder_mask


def table_scene(rng, arm_colour=(0.82, 0.82, 0.82)):
    """A 80 x 80 cm table at z = 0.8 (light grey), a red cube on it and a white-ish 'arm' above it
    with nearly the table's colour: only geometry tells the arm from the table."""
    table = np.c_[rng.uniform(-0.4, 0.4, (30000, 2)), 0.8 + rng.normal(0, 0.001, 30000)]
    table_c = 0.8 + rng.normal(0, 0.01, (30000, 3))
    cube = rng.uniform([-0.02, -0.02, 0.801], [0.02, 0.02, 0.84], (2000, 3))
    cube_c = np.tile([0.9, 0.1, 0.1], (2000, 1)) + rng.normal(0, 0.01, (2000, 3))
    arm = rng.uniform([0.1, 0.1, 0.85], [0.16, 0.16, 1.3], (4000, 3))
    arm_c = np.tile(arm_colour, (4000, 1))
    pts = np.r_[table, cube, arm]
    cols = np.clip(np.r_[table_c, cube_c, arm_c], 0, 1)
    labels = np.r_[np.zeros(30000), np.ones(2000), 2 * np.ones(4000)]
    return pts, cols, labels


def test_table_is_removed_and_cube_and_arm_are_kept():
    pts, cols, labels = table_scene(np.random.default_rng(0))
    occ, seconds = timed_occluder_mask(pts, cols)
    assert occ[labels == 0].mean() > 0.98
    assert occ[labels == 1].mean() < 0.02 and not occ[labels == 2].any()
    assert seconds < 5.0


def test_a_table_coloured_arm_touching_the_table_is_kept():
    # colour (and space, through the contact) chain arm and table into one cluster: only the part
    # at the table's height goes
    pts, cols, labels = table_scene(np.random.default_rng(1))
    arm = labels == 2
    pts[arm, 2] -= 0.05  # the arm now reaches down to the table top
    for cfg in (OcclusionConfig(), OcclusionConfig(spatial_eps=0.0)):
        occ = occluder_mask(pts, cols, cfg)
        assert occ[labels == 0].mean() > 0.98
        high = arm & (pts[:, 2] > 0.8 + 0.02)
        assert not occ[high].any() and occ[labels == 1].mean() < 0.02


def test_no_horizontal_plane_means_no_occluder():
    rng = np.random.default_rng(2)
    wall = np.c_[rng.uniform(-0.4, 0.4, 5000), np.zeros(5000), rng.uniform(0.8, 1.2, 5000)]
    assert not occluder_mask(wall, np.full((5000, 3), 0.5)).any()


def test_bad_input_raises():
    with pytest.raises(ValueError, match="occluder_mask"):
        occluder_mask(np.zeros((5, 3)), np.zeros((4, 3)))


def _render_lift_frame(size: int = 128):
    """A robosuite Lift frame from 4 cameras: fused world points, colours and per-point geom names
    from MuJoCo's segmentation rendering (visual geoms only, as robosuite renders them)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    mujoco = pytest.importorskip("mujoco")
    robosuite = pytest.importorskip("robosuite")
    from robosuite.utils.camera_utils import get_camera_extrinsic_matrix, get_camera_intrinsic_matrix

    from srvt_model.pointcloud import fuse_cameras

    env = robosuite.make("Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                         use_camera_obs=False, ignore_done=True)
    env.reset()
    model, data = env.sim.model._model, env.sim.data._data
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[1] = 1
    try:
        renderer = mujoco.Renderer(model, size, size)
    except Exception as exc:  # no GL context on this machine
        pytest.skip(f"MuJoCo cannot render here: {exc}")
    frames, segs = [], []
    for cam in ("agentview", "frontview", "birdview", "sideview"):
        renderer.update_scene(data, camera=cam, scene_option=option)
        rgb = renderer.render()
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera=cam, scene_option=option)
        depth = renderer.render()
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=cam, scene_option=option)
        segs.append(renderer.render().reshape(-1, 2))
        renderer.disable_segmentation_rendering()
        frames.append((rgb, depth, get_camera_intrinsic_matrix(env.sim, cam, size, size),
                       get_camera_extrinsic_matrix(env.sim, cam)))
    renderer.close()
    env.close()
    points, colors = fuse_cameras(frames)
    valid = np.concatenate([(np.isfinite(d) & (d > 0)).reshape(-1) for _, d, _, _ in frames])
    seg = np.concatenate(segs)[valid]
    names = np.array([model.geom(int(i)).name if t == mujoco.mjtObj.mjOBJ_GEOM else "" for i, t in seg])
    return points, colors, names


@pytest.mark.slow
def test_occlusion_filter_on_a_simulated_frame_against_segmentation():
    import torch

    from srvt_model.pointcloud import SceneBounds

    points, colors, names = _render_lift_frame()
    inside = SceneBounds().contains(torch.from_numpy(points)).numpy()
    points, colors, names = points[inside], colors[inside], names[inside]
    occ, seconds = timed_occluder_mask(points, colors)
    table = np.char.find(names, "table") >= 0
    cube = np.char.find(names, "cube") >= 0
    gripper = np.char.find(names, "gripper0") >= 0
    arm = np.char.find(names, "robot0") >= 0
    assert table.sum() > 1000 and cube.sum() > 50 and gripper.sum() > 100
    assert occ[table].mean() > 0.95  
    assert occ[cube].mean() < 0.05 and occ[gripper].mean() < 0.02 and occ[arm].mean() < 0.02
    print(f"occlusion filter: {len(points)} points in {seconds * 1000:.0f} ms; removed: table {occ[table].mean():.3f}, "
          f"cube {occ[cube].mean():.3f}, gripper {occ[gripper].mean():.3f}, arm {occ[arm].mean():.3f}")
