import dataclasses
import math

import numpy as np
import pytest

from agrihil.messages import (
    GnssHeading, LaserScan, Pose, message_digest, messages_equal, quat_from_rpy, rpy_from_quat,
)


def _scan(ranges):
    return LaserScan(stamp_ns=10, recv_ns=12, frame_id="lidar", angle_min=-1.0,
                     angle_increment=0.01, time_increment_s=1e-4, scan_time_s=0.1,
                     range_min=0.02, range_max=5.6, ranges=np.asarray(ranges, np.float32))


def test_messages_are_frozen_and_slotted():
    s = _scan([1.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.stamp_ns = 3  # type: ignore[misc]
    assert not hasattr(s, "__dict__")


def test_digest_sees_array_contents_and_nan():
    assert messages_equal(_scan([1.0, np.nan]), _scan([1.0, np.nan]))
    assert not messages_equal(_scan([1.0, 2.0]), _scan([1.0, 2.5]))
    assert message_digest(_scan([1.0])) != message_digest(_scan([1.0, 1.0]))


def test_per_step_times():
    s = _scan([1.0, 2.0, 3.0])
    assert list(s.step_times_ns()) == [10, 100_010, 200_010]
    assert np.allclose(s.angles, [-1.0, -0.99, -0.98])


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 0.3), (0.0, 0.0, -3.0), (1.2, 0.4, 2.9)])
def test_pose_rotation_matches_quaternion(rpy):
    pose = Pose(1, 2, 3, *rpy)
    q = quat_from_rpy(*rpy)
    x, y, z, w = q
    from_q = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    assert np.allclose(pose.rotation(), from_q)
    assert np.allclose(rpy_from_quat(q), rpy)
    assert np.allclose(pose.matrix()[:3, 3], [1, 2, 3])


def test_rep103_pitch_is_nose_down():
    # a positive pitch turns the x axis towards -z (REP-103: y left, right-handed)
    x_axis = Pose(pitch=math.radians(30)).rotation() @ np.array([1.0, 0, 0])
    assert x_axis[2] == pytest.approx(-0.5)


def test_heading_from_enu_yaw():
    assert GnssHeading(0, 0, "gnss", yaw_rad=math.pi / 2).heading_deg == pytest.approx(0.0)
    assert GnssHeading(0, 0, "gnss", yaw_rad=0.0).heading_deg == pytest.approx(90.0)
    assert GnssHeading(0, 0, "gnss", yaw_rad=-math.pi / 2).heading_deg == pytest.approx(180.0)
