"""Viewpoint-aware overlap: the share of a kept frame's ORB features that a later frame still matches.

The 2D motion of the key-shot method sees an orbit around an item (the item stays centred while the viewpoint
turns) as a small change, and cannot measure a whip turn at all. Matched features see both as SfM does: what
SfM needs between two images is enough feature matches consistent with one epipolar geometry. So each analysed
frame keeps up to ``max_features`` ORB features at the working size (found in the analysis pass), and the
overlap of frames ``i`` and ``j`` is the count of cross-checked Hamming matches that are inliers of a RANSAC
fundamental matrix, over the smaller of the two feature counts (below ``min_inliers`` inliers it is 0), relative
to what the two frames match at all: each frame's *reference* is its best such share with the analysed frames
within ``NEIGHBOURS`` of it, and the overlap is the share over the smaller reference of the two, at most 1 (so
neighbours overlap by about 1 whether the frames are crisp or soft, and a blurred frame alone does not count as
a view change). A frame with fewer than ``min_features`` features (blank, dark, heavily blurred) has no measured
feature overlap.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ShapeError

DESCRIPTOR_BYTES = 32
"""ORB descriptors are 256 bits."""
NEIGHBOURS = 2
"""A frame's reference share is its best with the frames this many positions either side."""


def detector(max_features: int, fast_threshold: int):
    """The ORB detector of the analysis pass."""
    return cv2.ORB_create(nfeatures=int(max_features), fastThreshold=int(fast_threshold))


def describe(orb, gray: np.ndarray, max_features: int) -> tuple[np.ndarray, np.ndarray]:
    """ORB on one ``(H, W)`` uint8 (or ``(H, W, 3)`` RGB) image -> keypoints ``(K, 2)`` float32 and descriptors
    ``(K, 32)`` uint8, ``K <= max_features``."""
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
    keypoints, descriptors = orb.detectAndCompute(np.ascontiguousarray(gray, dtype=np.uint8), None)
    if descriptors is None or not keypoints:
        return np.zeros((0, 2), np.float32), np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
    points = np.array([k.pt for k in keypoints], np.float32)[:max_features]
    return points, descriptors[:max_features]


@dataclass(frozen=True)
class FrameFeatures:
    """ORB features of ``A`` analysed frames, padded to ``K`` each.

    Shape:
        points: ``(A, K, 2)`` float32 pixel positions at the working size; descriptors: ``(A, K, 32)`` uint8;
        counts: ``(A,)`` int, the valid features of each frame (the first ``counts[i]`` rows).
    """

    points: np.ndarray
    descriptors: np.ndarray
    counts: np.ndarray

    def __post_init__(self):
        count = len(self.counts)
        if np.ndim(self.points) != 3 or np.shape(self.points)[0] != count or np.shape(self.points)[2] != 2:
            raise ShapeError(f"FrameFeatures.points: expected shape ({count}, K, 2), got {np.shape(self.points)}")
        if np.shape(self.descriptors) != np.shape(self.points)[:2] + (DESCRIPTOR_BYTES,):
            raise ShapeError(f"FrameFeatures.descriptors: expected shape {np.shape(self.points)[:2] + (32,)}, "
                             f"got {np.shape(self.descriptors)}")

    def __len__(self) -> int:
        return len(self.counts)

    @classmethod
    def stack(cls, per_frame: list[tuple[np.ndarray, np.ndarray]], max_features: int) -> "FrameFeatures":
        """From :func:`describe`'s ``(points, descriptors)`` of each frame."""
        count = len(per_frame)
        points = np.zeros((count, max_features, 2), np.float32)
        descriptors = np.zeros((count, max_features, DESCRIPTOR_BYTES), np.uint8)
        counts = np.zeros(count, np.int64)
        for i, (p, d) in enumerate(per_frame):
            n = min(len(p), max_features)
            points[i, :n], descriptors[i, :n], counts[i] = p[:n], d[:n], n
        return cls(points, descriptors, counts)


class FeatureOverlap:
    """Memoised matched-feature overlaps between analysed frames (see the module docstring)."""

    def __init__(self, features: FrameFeatures, min_features: int, min_inliers: int, ransac_px: float):
        self.features = features
        self.min_features, self.min_inliers, self.ransac_px = int(min_features), int(min_inliers), float(ransac_px)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self._memo: dict[tuple[int, int], float] = {}
        self._reference: dict[int, float] = {}

    def measured(self, i: int) -> bool:
        """Frame ``i`` has enough features for a feature overlap."""
        return bool(self.features.counts[i] >= self.min_features)

    def __call__(self, i: int, j: int) -> float:
        """The overlap of frames ``i`` and ``j`` in 0..1 (1 for ``i == j``); both must be :meth:`measured`."""
        if i == j:
            return 1.0
        reference = min(self.reference(i), self.reference(j))
        return float(min(1.0, self.share(i, j) / reference)) if reference > 0 else 0.0

    def reference(self, i: int) -> float:
        """Frame ``i``'s best share with the measured frames within :data:`NEIGHBOURS` of it."""
        if i not in self._reference:
            near = [j for j in range(i - NEIGHBOURS, i + NEIGHBOURS + 1)
                    if j != i and 0 <= j < len(self.features) and self.measured(j)]
            self._reference[i] = max((self.share(i, j) for j in near), default=0.0)
        return self._reference[i]

    def share(self, i: int, j: int) -> float:
        """The RANSAC inliers of frames ``i`` and ``j`` over the smaller feature count (0 below ``min_inliers``)."""
        key = (min(i, j), max(i, j))
        if key not in self._memo:
            self._memo[key] = self._overlap(*key)
        return self._memo[key]

    def _overlap(self, i: int, j: int) -> float:
        f = self.features
        ni, nj = int(f.counts[i]), int(f.counts[j])
        matches = self.matcher.match(f.descriptors[i, :ni], f.descriptors[j, :nj])
        if len(matches) < max(8, self.min_inliers):
            return 0.0
        a = f.points[i, [m.queryIdx for m in matches]]
        b = f.points[j, [m.trainIdx for m in matches]]
        cv2.setRNGSeed(i * 100_003 + j)  # RANSAC's samples: the same pair gives the same overlap in every run
        _, mask = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, self.ransac_px, 0.999, 2000)
        inliers = int(mask.sum()) if mask is not None else 0
        if inliers < self.min_inliers:
            return 0.0
        return float(min(1.0, inliers / min(ni, nj)))
