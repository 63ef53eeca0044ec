"""The matched-feature overlap on a textured scene panned past the camera: it falls as the view moves on, stays
near 1 while the camera stands still, and drives the selection where the 2D motion sees no change."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import ShapeError
from keyshot_torch.frames.config import SelectionConfig
from keyshot_torch.frames.features import FeatureOverlap, FrameFeatures, describe, detector
from keyshot_torch.frames.overlap import step_matrices
from keyshot_torch.frames.selection import FrameSignals, select_keyshot

SIZE = (512, 384)


def scene(width: int = 2400) -> np.ndarray:
    """A textured gray panorama: smoothed noise and random rectangles (corners for ORB)."""
    rng = np.random.default_rng(7)
    image = cv2.GaussianBlur(rng.uniform(0, 255, (SIZE[1], width)).astype(np.uint8), (0, 0), 2.0)
    for _ in range(900):
        x, y = int(rng.integers(0, width - 30)), int(rng.integers(0, SIZE[1] - 30))
        w, h = rng.integers(6, 30, 2)
        cv2.rectangle(image, (x, y), (x + int(w), y + int(h)), int(rng.integers(0, 255)), -1)
    return image


def features_of(offsets: list[int]) -> FrameFeatures:
    panorama, config = scene(), SelectionConfig()
    orb = detector(config.max_features, config.fast_threshold)
    return FrameFeatures.stack([describe(orb, panorama[:, x:x + SIZE[0]], config.max_features) for x in offsets],
                               config.max_features)


def overlap_of(features: FrameFeatures) -> FeatureOverlap:
    config = SelectionConfig()
    return FeatureOverlap(features, config.min_features, config.min_inliers, config.ransac_px)


def test_feature_overlap_falls_as_the_view_moves_on():
    offsets = [0, 0, 0, 20, 60, 120, 200, 300, 420, 520]  # still for 3 frames, then panning faster
    overlap = overlap_of(features_of(offsets))
    assert overlap(0, 1) > 0.9 and overlap(0, 2) > 0.9  # standing still
    values = [overlap(0, j) for j in range(3, len(offsets))]
    assert values[0] > 0.7, values
    assert all(b <= a + 0.05 for a, b in zip(values, values[1:])), values  # falls with the shift
    assert values[-1] < 0.1, values  # no common view left: only chance inliers of the 7-dof epipolar fit
    assert overlap(4, 5) == pytest.approx(overlap(5, 4))


def test_features_drive_the_selection_where_the_motion_sees_no_change():
    """An orbit seen by the 2D motion as standing still: the features still see the view move on."""
    offsets = list(range(0, 1800, 30))  # 60 frames, 30 px of new view each
    count = len(offsets)
    motion = np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))  # the motion says: nothing moved
    signals = FrameSignals(frames=np.arange(count), t_ns=np.arange(count) * 100_000_000,
                           steps=step_matrices(motion), measured=np.ones(count, bool), similarity=np.ones(count),
                           sharpness=np.full(count, 100.0), segments=np.array([[0, count - 1, count // 2]]),
                           revisits=np.zeros((0, 3), np.int64), size=SIZE, features=features_of(offsets))
    config = SelectionConfig(min_auto_fraction=0.0)
    with_features = [k.position for k in select_keyshot(signals, config=config)]
    motion_only = select_keyshot(signals, config=SelectionConfig(min_auto_fraction=0.0, feature_overlap=False))
    assert len(motion_only) == config.min_frames  # only the floor
    assert len(with_features) >= 8, with_features
    gaps = np.diff(with_features)
    assert gaps.max() <= 3 * max(1, int(np.median(gaps))), with_features  # spread along the pan, not bunched


def test_bad_feature_shapes_are_refused():
    with pytest.raises(ShapeError):
        FrameFeatures(np.zeros((3, 10, 2), np.float32), np.zeros((3, 9, 32), np.uint8), np.zeros(3, np.int64))
    with pytest.raises(ShapeError):
        FrameSignals(frames=np.arange(2), t_ns=np.arange(2), steps=np.tile(np.eye(3), (2, 1, 1)),
                     measured=np.ones(2, bool), similarity=np.ones(2), sharpness=np.ones(2),
                     segments=np.zeros((0, 3), np.int64), revisits=np.zeros((0, 3), np.int64), size=SIZE,
                     features=features_of([0, 10, 20]))
