"""Relocalisation after a tracking loss: the camera is blacked out, moves back to a mapped place meanwhile, and is
found again against the map's key-frames (ORB descriptors of rendered images, PnP)."""
from __future__ import annotations

import cv2
import numpy as np

from test_odometry import BASELINE, T_BODY_CAM0, _frames, _rig, _true_body_pose, project_visible
from test_odometry_map import AtFrames
from keyshot_torch.odometry import OdometryConfig, StereoOdometry
from keyshot_torch.odometry.relocalisation import KeyframeDescriptors, describe
from keyshot_torch.types import FrameObservation, StereoFrame

BLACK = range(16, 22)  # frames with a black image
RETURN = 22


def _pose(index: int) -> np.ndarray:
    """Forward along _true_body_pose to frame 15; after the black-out back at frame 6's place, creeping on."""
    return _true_body_pose(index) if index < RETURN else _true_body_pose(6 + 0.25 * (index - RETURN))


class SpotFrontEnd:
    """Exact stereo observations of a point cloud, and an image of it: each point a blurred spot of its own
    grey level, so a place looks the same whenever it is seen again. The tracks are lost at the black-out:
    from then on the points have new ids (landmark + 10000)."""

    def __init__(self):
        rig = _rig()
        self.camera, self.baseline_m, self.T_cam0_rect = rig.left, BASELINE, np.eye(4)
        rng = np.random.default_rng(0)
        z = rng.uniform(3.0, 9.0, 900)
        points_cam = np.column_stack([rng.uniform(-0.7, 0.7, 900) * z, rng.uniform(-0.45, 0.45, 900) * z, z])
        self.points_world = points_cam @ T_BODY_CAM0[:3, :3].T + T_BODY_CAM0[:3, 3]
        self.grey = rng.integers(40, 256, 900)

    def process(self, frame: StereoFrame, T_world_cam) -> FrameObservation:
        c = self.camera
        size = (c.width, c.height)
        image = np.zeros((c.height, c.width), np.uint8)
        if frame.index in BLACK:
            empty = np.zeros(0)
            return FrameObservation(frame.index, frame.t_ns, size, np.zeros(0, np.int64), np.zeros((0, 2)),
                                    depth_m=empty, imu=frame.imu, baseline_m=BASELINE, image=image)
        seen, uv, depth_m = project_visible(self.points_world, _pose(frame.index) @ T_BODY_CAM0, c)
        for (u, v), grey in zip(np.round(uv).astype(int), self.grey[seen]):
            cv2.circle(image, (int(u), int(v)), 3, int(grey), -1)
        image = cv2.GaussianBlur(image, (0, 0), 1.0)
        ids = seen.astype(np.int64) + (10_000 if frame.index >= RETURN else 0)
        return FrameObservation(frame.index, frame.t_ns, size, ids, uv, depth_m=depth_m, imu=frame.imu,
                                baseline_m=BASELINE, image=image)


def _run(relocalise: bool):
    config = OdometryConfig(tracking="local-map", relocalise=relocalise)
    odometry = StereoOdometry(_rig(), AtFrames({3, 6, 9, 12, 15, 26}), config, front_end=SpotFrontEnd())
    result = odometry.run(_frames(30))
    truth = np.array([_pose(i)[:3, 3] for i in range(30)])
    return odometry, result, np.linalg.norm(result.T_world_body[:, :3, 3] - truth, axis=1)


def test_a_camera_back_at_a_mapped_place_is_relocalised_against_the_keyframes():
    odometry, result, errors = _run(True)
    assert [f.frame_index for f in result.failures] == list(BLACK)  # recovery key-frames while it sees nothing
    found = odometry.relocalisations[0]
    assert found["frame_index"] == RETURN and found["keyframe"] in (3, 6, 9) and found["inliers"] >= 100
    assert result.map_stats["relocalisations"] == 1  # then tracked on the map through the aliases
    assert errors[:16].max() < 1e-3 and errors[RETURN:].max() < 5e-3
    # Without relocalisation the camera is put where constant velocity took it: tens of centimetres off.
    _, lost, lost_errors = _run(False)
    assert lost.map_stats["relocalisations"] == 0 and lost_errors[RETURN:].min() > 0.2


def test_descriptors_skip_corners_at_the_border_and_keep_their_rows():
    image = cv2.GaussianBlur(np.random.default_rng(1).integers(0, 256, (120, 160)).astype(np.uint8), (0, 0), 1.0)
    uv = np.array([[80.0, 60.0], [3.0, 60.0], [100.0, 40.0], [159.0, 119.0]])
    rows, descriptors = describe(image, uv)
    assert rows.tolist() == [0, 2] and descriptors.shape == (2, 32) and descriptors.dtype == np.uint8
    database = KeyframeDescriptors()
    database.add(5, image, np.array([7, 8, 9, 10]), uv)
    assert database.entries[5][0].tolist() == [7, 9]
    database.remove(5)
    database.remove(5)
    assert database.entries == {}
