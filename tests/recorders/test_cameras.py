"""Cameras: metric depth and extrinsics that fuse into a correct world point cloud, and replay
rendering (from the episode's sim state + MJCF) that equals live rendering."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from recorders.cli import render_main
from recorders.experts import make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.replay import RenderRequest, render_episode
from recorders.sim import ReplayRenderer
from srvt_data.geometry import depth_to_points
from srvt_data.mcap_io import EpisodeReader, read_episode


def _segmentation(sim, camera: str, size: int) -> np.ndarray:
    """(H, W) geom id per pixel, rows top-down like our images; -1 where no geom and on the one-pixel
    border between two geoms (mixed pixels, whose depth may come from either surface)."""
    seg = sim.env.sim.render(camera_name=camera, height=size, width=size, segmentation=True)[::-1]
    ids = np.where(seg[..., 0] == 5, seg[..., 1], -1)  # 5 = mjOBJ_GEOM
    padded = np.pad(ids, 1, mode="edge")
    interior = np.ones_like(ids, dtype=bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        interior &= padded[dy:dy + size, dx:dx + size] == ids
    return np.where(interior, ids, -1)


def test_fused_point_cloud_is_metric(lift_sim):
    """Table points at the table height (std <= 3 mm); cube points inside the cube's box."""
    sim = lift_sim
    sim.reset(0)
    size = 128
    cameras = ("agentview", "robot0_eye_in_hand")
    frames = sim.render_cameras(cameras, (size, size))
    model, data = sim.env.sim.model, sim.env.sim.data
    table_z = sim.env.model.mujoco_arena.table_offset[2]
    cube_geoms = {model.geom_name2id(g) for g in sim.env.cube.visual_geoms}
    table_geom = model.geom_name2id("table_visual")
    cube_pos = data.body_xpos[sim.env.cube_body_id]
    cube_rot = data.body_xmat[sim.env.cube_body_id].reshape(3, 3)
    half = np.asarray(sim.env.cube.size)
    table_points, cube_points = [], []
    for name in cameras:
        info = sim.renderer.camera_info(name, size, size)
        frame = frames[name]
        extrinsic = (info.extrinsic or frame.extrinsic).matrix()
        points = depth_to_points(frame.depth, info.K, extrinsic)
        seg = _segmentation(sim, name, size).reshape(-1)
        table_points.append(points[seg == table_geom])
        cube_points.append(points[np.isin(seg, list(cube_geoms))])
    table = np.concatenate(table_points)
    cube = np.concatenate(cube_points)
    # the table's top face only: its side faces are within the table box's border
    half_top = np.asarray(sim.env.model.mujoco_arena.table_full_size[:2]) / 2 - 0.02
    table_centre = data.geom_xpos[table_geom][:2]
    table = table[np.all(np.abs(table[:, :2] - table_centre) < half_top, axis=1)]
    assert len(table) > 1000 and len(cube) > 20
    assert abs(np.median(table[:, 2]) - table_z) < 0.002
    assert table[:, 2].std() <= 0.003
    local = (cube - cube_pos) @ cube_rot  # cube frame
    assert np.all(np.abs(local) <= half + 0.002)


def test_replay_render_equals_live_render(lift_sim, tmp_path):
    path = tmp_path / "lift.mcap"
    record_episode(lift_sim, make_expert("Lift"), 1, path, RenderPolicy.parse("every-10"))
    ep = read_episode(path)
    replay = ReplayRenderer(ep.info.attachments["model.xml"], ep.info.attachments["model_overrides.json"])
    try:
        compared = 0
        for step in ep.steps:
            for name, frame in step.cameras.items():
                info = ep.info.cameras[name]
                again = replay.render(step.sim_state, name, info.height, info.width)
                np.testing.assert_array_equal(again.rgb, frame.rgb)
                np.testing.assert_array_equal(again.depth, frame.depth)
                if frame.extrinsic is not None:  # the moving wrist camera
                    np.testing.assert_allclose(again.extrinsic.matrix(), frame.extrinsic.matrix(), atol=1e-12)
                compared += 1
    finally:
        replay.close()
    assert compared >= 2 * len(range(0, len(ep.steps), 10))


def test_fixed_camera_extrinsic_matches_opencv_axes(lift_sim):
    """The agentview camera looks at the table: its optical (z) axis points forward and down."""
    lift_sim.reset(0)
    info = lift_sim.renderer.camera_info("agentview", 64, 64)
    rotation = Rotation.from_quat(info.extrinsic.rotation).as_matrix()
    forward = rotation[:, 2]
    assert forward[2] < -0.3 and forward[0] < 0  # agentview sits in front of the robot, looking back at it
    # the image centre ray hits the table near the workspace centre
    t = (0.8 - info.extrinsic.translation[2]) / forward[2]
    hit = info.extrinsic.translation + t * forward
    assert np.linalg.norm(hit[:2]) < 0.3


def test_srvt_render_fills_frames_atomically(lift_sim, tmp_path):
    path = tmp_path / "lift.mcap"
    record_episode(lift_sim, make_expert("Lift"), 3, path, RenderPolicy("none"))
    with EpisodeReader(path) as reader:
        assert not any(s.cameras for s in reader.iter_steps())
    assert render_main([str(path), "--cameras", "agentview", "--size", "32x48", "--steps", "every-5"]) == 0
    ep = read_episode(path)
    assert not list(tmp_path.glob("*.render*"))  # the temporary file was renamed over the episode
    rendered = [s for s in ep.steps if s.cameras]
    assert [s.index for s in rendered] == list(range(0, len(ep.steps), 5))
    assert rendered[0].cameras["agentview"].rgb.shape == (32, 48, 3)
    assert ep.meta.success and ep.expert_waypoints  # annotations survive the rewrite
    # the replayed frame is what the live simulator shows at that state
    lift_sim.env.sim.set_state_from_flattened(rendered[1].sim_state)
    lift_sim.env.sim.forward()
    live = lift_sim.render_cameras(("agentview",), (32, 48))["agentview"]
    np.testing.assert_array_equal(live.rgb, rendered[1].cameras["agentview"].rgb)


def test_render_unknown_camera_is_a_clear_error(lift_sim, tmp_path):
    path = tmp_path / "lift.mcap"
    record_episode(lift_sim, make_expert("Lift"), 0, path, RenderPolicy("none"))
    with pytest.raises(ValueError, match="camera 'nope' not in the model"):
        render_episode(path, RenderRequest(cameras=("nope",)))
    assert read_episode(path).meta.success  # the episode is untouched
