"""Relocalisation against the map's key-frames after a tracking loss (ORB-SLAM3's ``Tracking::Relocalization``).

The front end tracks corners by optical flow and keeps no descriptor, so appearance for relocalisation is
added here: each key-frame stores an ORB descriptor (OpenCV, 31 px patch at the corner, no orientation: the
camera does not roll much between a key-frame and its revisit) for each of its map-point observations
(:meth:`KeyframeDescriptors.add`). When the camera is lost, :func:`relocalise` matches the frame's corners to
each stored key-frame's (brute-force Hamming, nearest over second nearest below ``reloc_ratio``, distance at
most ``reloc_max_hamming``), most matches first, and solves the pose by PnP RANSAC on the map points' world
positions (:func:`~.motion.pnp_pose`); the first key-frame giving ``reloc_min_inliers`` inliers wins (ORB-SLAM3
asks 50 after its optimisation; its candidates come from a bag of words, here every stored key-frame is tried,
at most ``reloc_max_candidates`` by match count).

Shapes: uv ``(K, 2)`` rectified left pixels, descriptors ``(K, 32)`` uint8.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .config import OdometryConfig
from .map import KeyframeMap
from .motion import pnp_pose

PATCH_PX = 31


def describe(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ORB descriptors at given corners (module docstring). Rows too close to the border get none.

    Shape: image ``(H, W)`` uint8, uv ``(K, 2)`` -> rows ``(R,)`` int64 into uv, descriptors ``(R, 32)`` uint8.
    """
    keypoints = [cv2.KeyPoint(float(u), float(v), PATCH_PX, 0.0, 0.0, 0, row) for row, (u, v) in enumerate(uv)]
    orb = cv2.ORB_create(edgeThreshold=PATCH_PX, patchSize=PATCH_PX)
    kept, descriptors = orb.compute(image, keypoints)
    if descriptors is None or not kept:
        return np.zeros(0, np.int64), np.zeros((0, 32), np.uint8)
    return np.array([k.class_id for k in kept], np.int64), descriptors


@dataclass
class KeyframeDescriptors:
    """Each key-frame's map point ids and their descriptors (``index -> (ids (R,), descriptors (R, 32))``)."""

    entries: dict

    def __init__(self):
        self.entries = {}

    def add(self, index: int, image: np.ndarray, ids: np.ndarray, uv: np.ndarray) -> None:
        rows, descriptors = describe(image, uv)
        self.entries[index] = (np.asarray(ids, np.int64)[rows], descriptors)

    def remove(self, index: int) -> None:
        self.entries.pop(index, None)


@dataclass(frozen=True)
class Relocalisation:
    """A relocalised frame: ``T_rect_world`` ``(4, 4)``, the key-frame it was found against, and the frame
    rows ``(R,)`` with the map point ids ``(R,)`` they matched (PnP inliers)."""

    T_rect_world: np.ndarray
    keyframe: int
    rows: np.ndarray
    point_ids: np.ndarray


def relocalise(world_map: KeyframeMap, database: KeyframeDescriptors, image: np.ndarray, uv: np.ndarray,
               config: OdometryConfig) -> Relocalisation | None:
    """The frame's pose from the stored key-frames (module docstring), or None."""
    if not database.entries or len(uv) == 0:
        return None
    rows, descriptors = describe(image, uv)
    if len(rows) < config.reloc_min_inliers:
        return None
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    candidates = []
    for index, (ids, stored) in database.entries.items():
        if index not in world_map.keyframes or len(stored) < 2:
            continue
        alive = world_map.is_map_point(ids)
        if alive.sum() < config.reloc_min_inliers:
            continue
        pairs = matcher.knnMatch(descriptors, stored[alive], k=2)
        good = [(m.queryIdx, m.trainIdx) for m, n in (p for p in pairs if len(p) == 2)
                if m.distance <= config.reloc_max_hamming and m.distance < config.reloc_ratio * n.distance]
        if len(good) >= config.reloc_min_inliers:
            query, train = np.array(good, np.int64).T
            candidates.append((len(good), index, rows[query], world_map.resolve(ids[alive][train])))
    candidates.sort(key=lambda c: (-c[0], -c[1]))
    for _, index, frame_rows, point_ids in candidates[:config.reloc_max_candidates]:
        _, first = np.unique(point_ids, return_index=True)  # one frame row per map point
        frame_rows, point_ids = frame_rows[first], point_ids[first]
        pnp = pnp_pose(world_map.positions(point_ids), uv[frame_rows], world_map.camera.K,
                       config.pnp_reprojection_px, config.pnp_iterations, config.ransac_confidence,
                       config.reloc_min_inliers)
        if pnp is not None:
            return Relocalisation(pnp.T_cam_ref, index, frame_rows[pnp.inliers], point_ids[pnp.inliers])
    return None
