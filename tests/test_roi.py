import numpy as np
import pytest

from agrilog.runs.cloud_pass import roi_points
from agrilog.runs.transforms import RigidTransform


@pytest.mark.parametrize("yaw_deg", [0.0, 7.5, -123.0])
@pytest.mark.parametrize(("range_m", "z_range"), [(30.0, (-4.0, 4.0)), (12.3, (-1.1, 2.7))])
def test_roi_crop_equals_numpy_formulation(yaw_deg, range_m, z_range):
    rng = np.random.default_rng(abs(int(yaw_deg)))
    points = rng.normal(0, 20, (20000, 4)).astype(np.float32)
    points[:50, 0] = np.float32(range_m)  # exactly on the box: the float32 comparison decides
    points[50:100, 2] = np.float32(z_range[1])
    rotation = RigidTransform.from_xyz_yaw((0.9, 0.0, 2.3), np.radians(yaw_deg)).rotation
    xyz = points[:, :3] @ rotation.T.astype(np.float32)
    z0, z1 = z_range
    keep = (
        (np.abs(xyz[:, 0]) <= range_m)
        & (np.abs(xyz[:, 1]) <= range_m)
        & (xyz[:, 2] >= z0)
        & (xyz[:, 2] <= z1)
    )
    expected = np.column_stack([xyz[keep], points[keep, 3]])
    got = roi_points(points, rotation, range_m, z_range)
    assert 0 < len(got) < len(points)
    assert got.dtype == np.float32 and got.tobytes() == expected.astype(np.float32).tobytes()
