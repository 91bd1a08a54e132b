import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from srvt_model.rotation import (BIN_DEG, GIMBAL_TOL_DEG, NUM_BINS, bins_to_quat, euler_deg_to_quat, geodesic_deg,
                                 logits_to_quat, quat_to_bins, quat_to_euler_deg)


def _angle_diff(a, b):
    return np.abs((a - b + 180.0) % 360.0 - 180.0)


def test_bins_are_5_degrees():
    assert NUM_BINS == 72 and BIN_DEG == 5.0


def test_round_trip_within_half_a_bin_per_axis():
    q = Rotation.random(2000, random_state=0).as_quat()
    e = quat_to_euler_deg(q)
    q2 = bins_to_quat(quat_to_bins(q))
    assert np.all(q2[:, 3] >= 0)
    assert _angle_diff(quat_to_euler_deg(q2), e).max() <= 2.5 + 1e-6
    # per-axis errors of at most 2.5 deg bound the rotation error by 3 x 2.5 (triangle inequality)
    err = geodesic_deg(q, q2)
    assert err.max() <= 7.5 + 1e-6 and np.median(err) <= 2.5


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("offset", [0.0, 1e-6, 0.01, 0.3, 0.9])
def test_round_trip_near_gimbal_lock(sign, offset):
    rng = np.random.default_rng(1)
    e = np.c_[rng.uniform(-180, 180, 200), sign * (90.0 - offset) * np.ones(200), rng.uniform(-180, 180, 200)]
    q = euler_deg_to_quat(e)
    fixed = quat_to_euler_deg(q)
    assert np.allclose(fixed[:, 2], 0.0)  # the locked rotation is put into roll
    q2 = bins_to_quat(quat_to_bins(q))
    assert _angle_diff(quat_to_euler_deg(q2), fixed).max() <= 2.5 + 1e-6
    # snapping the pitch moves the rotation by < GIMBAL_TOL_DEG, roll quantisation by <= 2.5
    assert geodesic_deg(q, q2).max() <= 2.5 + GIMBAL_TOL_DEG + 1e-6
    # q and -q are the same rotation and get the same bins
    assert np.array_equal(quat_to_bins(q), quat_to_bins(-q))


def test_bin_centres_are_fixed_points():
    rng = np.random.default_rng(2)
    pitch = rng.choice(np.r_[0:18, 55:72], 500)  # pitch in (-90, 90) exclusive of the lock
    k = np.c_[rng.integers(0, 72, 500), pitch, rng.integers(0, 72, 500)]
    assert np.array_equal(quat_to_bins(bins_to_quat(k)), k)


def test_torch_in_torch_out_and_logits():
    q = torch.tensor(Rotation.random(5, random_state=3).as_quat(), dtype=torch.float32)
    bins = quat_to_bins(q)
    assert bins.dtype == torch.int64 and bins.shape == (5, 3)
    logits = torch.full((5, 3, 72), -10.0)
    logits.scatter_(2, bins[..., None], 10.0)
    q2 = logits_to_quat(logits)
    assert q2.shape == (5, 4)
    assert geodesic_deg(q.numpy(), q2.numpy()).max() <= 7.5 + 1e-4


def test_bad_bins_raise():
    with pytest.raises(ValueError, match="rotation bins"):
        bins_to_quat(np.array([[0, 72, 0]]))
