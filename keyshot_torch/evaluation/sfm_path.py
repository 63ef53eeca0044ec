"""The camera path of an SfM model against a reference: a synthetic world's truth or the dense reconstruction.

Camera centres are matched by frame (image names ``frame_NNNNNN.ext`` carry the source frame index; any other
name is matched by name), aligned by Umeyama Sim(3) (SfM has no scale) and the ATE's RMSE taken
(:func:`~keyshot_torch.evaluation.ate.ate_by_index`, evo's definitions). The error is in the reference's units
(metres for a synthetic world) and also relative to the reference path's extent (the RMS distance of its
matched camera centres from their centroid), which makes models of real videos, in arbitrary units, comparable.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..sources.euroc import EurocSequence
from .ate import ate_by_index

_FRAME = re.compile(r"frame_(\d+)\.\w+$")


def frame_of(name: str) -> int | None:
    """The source frame index an image name carries, or None."""
    match = _FRAME.search(name)
    return int(match.group(1)) if match else None


def truth_camera_poses(sequence: str | Path) -> dict[int, np.ndarray]:
    """Source frame index -> true ``(4, 4)`` ``T_world_cam`` of cam0 of a EuRoC-layout folder with ground truth
    (a synthetic world), for the frames inside the ground truth's span
    (:func:`~keyshot_torch.tracking.frontend.groundtruth_cam0_poses`)."""
    from ..tracking.frontend import groundtruth_cam0_poses

    seq = EurocSequence(sequence)
    truth = seq.groundtruth
    if truth is None:
        raise InputError(f"{sequence}: no ground truth (mav0/state_groundtruth_estimate0/data.csv)")
    inside = np.flatnonzero((seq.cam0_t_ns >= truth.t_ns[0]) & (seq.cam0_t_ns <= truth.t_ns[-1]))
    return {int(index): T for index, T in zip(inside, groundtruth_cam0_poses(seq, inside))}


def _key(name):
    return frame_of(name) if isinstance(name, str) and frame_of(name) is not None else name


def path_error(estimate: dict, reference: dict) -> dict:
    """The Sim(3)-aligned camera-centre error of ``estimate`` (image name or frame -> ``T_world_cam``) against
    ``reference`` (the same keys): ``{matched, ate, ate_relative, scale}``; NaN when fewer than 3 match or the
    matched centres are collinear."""
    estimate = {_key(k): v for k, v in estimate.items()}
    reference = {_key(k): v for k, v in reference.items()}
    common = sorted(set(estimate) & set(reference), key=str)
    empty = {"matched": len(common), "ate": float("nan"), "ate_relative": float("nan"), "scale": float("nan")}
    if len(common) < 3:
        return empty
    ref = np.stack([reference[k] for k in common])
    est = np.stack([estimate[k] for k in common])
    try:
        stats = ate_by_index(ref, est, align="sim3")
    except InputError:
        return empty
    centres = ref[:, :3, 3]
    extent = float(np.sqrt(np.mean(np.sum((centres - centres.mean(axis=0)) ** 2, axis=1))))
    return {"matched": len(common), "ate": float(stats.rmse),
            "ate_relative": float(stats.rmse / extent) if extent > 0 else float("nan"), "scale": float(stats.scale)}
