"""``keyshot reconstruct``: dense stereo reconstruction from a sequence's key-frames.

Inputs and the choices made where they are open:

* **Key-frames**: the rows of a ``keyframes.csv`` (``t_ns,frame_index,reason``, as ``keyshot select``
  writes it; frame indices strictly increasing, each row's ``t_ns`` equal to the sequence's time of that
  frame), or by default every ``keyframe_every``-th frame (0, N, 2N, ...; 10 = 0.5 s at 20 Hz).
* **Poses**: a TUM file (``poses_tum``) of ``T_world_body`` (the EuRoC ground-truth frame, as odometry
  is scored; ``tum_frame="cam0"`` for files of ``T_world_cam0``), or the sequence's ground truth. With
  neither given, the ground truth is used when the sequence has one. A key-frame takes the pose within
  ``pose_tolerance_ns`` of its time, else the interpolation (linear position, geodesic rotation) of the
  two poses around it when they are at most ``max_pose_gap_ns`` apart; key-frames without either are an
  error that names them. Points live in the rectified left camera, whose pose is
  ``T_world_rect = T_world_body @ T_body_cam0 @ T_cam0_rect`` (``T_cam0_rect`` the rectifying rotation
  ``R_left`` transposed).
* A key-frame whose right image is missing (EuRoC lists some) is skipped and reported.

Outputs (``out_dir``): ``points.ply`` (merged cloud after outlier removal, world frame), ``mesh.ply``
(trimmed Poisson mesh), ``reconstruction.json`` (per key-frame point counts before and after merging,
voxel size, timings, the config) and ``reconstruction.png``. They are written into a temporary folder next
to ``out_dir`` and moved into it at the end, so a failed run leaves nothing half-written.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from ..config import load_config, to_dict
from ..errors import FormatError, InputError
from ..geometry import so3_exp, so3_log
from ..sources import csvio
from ..sources.calibration import StereoRectifier
from ..sources.euroc import EurocSequence
from ..types import Trajectory
from ..reconstruction.config import ReconstructionConfig
from ..reconstruction.dense import compute_disparity, points_from_disparity
from ..reconstruction.io import write_mesh_ply, write_points_ply
from ..reconstruction.render import save_reconstruction_png
from ..reconstruction.surface import reconstruct_surface
from ..reconstruction.voxel import VoxelMap


def read_keyframes_csv(path: str | Path, sequence: EurocSequence) -> list[tuple[int, int]]:
    """``(frame_index, t_ns)`` of every row of a ``keyframes.csv``, checked against ``sequence``."""
    path = Path(path)
    rows = csvio.read_rows(path, widths=(2, 3))
    if rows and rows[0][1][0] == "t_ns":
        rows = rows[1:]
    if not rows:
        raise InputError(f"{path}: no key-frames listed (expected rows t_ns,frame_index,reason)")
    keyframes = []
    last = len(sequence) - 1
    for line, fields in rows:
        t_ns = csvio.to_int(path, line, fields[0], "t_ns")
        index = csvio.to_int(path, line, fields[1], "frame_index")
        if not 0 <= index <= last:
            raise InputError(f"{path}:{line}: frame_index {index} is not in the sequence {sequence.root} "
                             f"(it has frames 0..{last})")
        if int(sequence.cam0_t_ns[index]) != t_ns:
            raise InputError(f"{path}:{line}: t_ns {t_ns} is not the time of frame {index} of "
                             f"{sequence.root} ({int(sequence.cam0_t_ns[index])}); was the list made for "
                             "another sequence?")
        if keyframes and index <= keyframes[-1][0]:
            raise FormatError(path, f"frame_index {index} after {keyframes[-1][0]}: expected increasing "
                                    "frame indices", line)
        keyframes.append((index, t_ns))
    return keyframes


def poses_at(trajectory: Trajectory, t_ns: np.ndarray, tolerance_ns: int,
             max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses of ``trajectory`` at times ``t_ns`` (rules of the module docstring) and which were found.

    Shape: ``t_ns`` ``(K,)`` -> poses ``(K, 4, 4)`` (identity where not found), found ``(K,)`` bool.
    """
    t_ns = np.asarray(t_ns, np.int64)
    poses = np.tile(np.eye(4), (len(t_ns), 1, 1))
    found = np.zeros(len(t_ns), bool)
    if len(trajectory) == 0:
        return poses, found
    all_poses = trajectory.poses
    times = trajectory.t_ns
    for k, t in enumerate(t_ns.tolist()):
        j = int(np.searchsorted(times, t))
        near = [i for i in (j - 1, j) if 0 <= i < len(times)]
        best = min(near, key=lambda i: abs(int(times[i]) - t))
        if abs(int(times[best]) - t) <= tolerance_ns:
            poses[k], found[k] = all_poses[best], True
        elif 0 < j < len(times) and int(times[j]) - int(times[j - 1]) <= max_gap_ns:
            f = (t - int(times[j - 1])) / (int(times[j]) - int(times[j - 1]))
            T0, T1 = all_poses[j - 1], all_poses[j]
            poses[k, :3, :3] = T0[:3, :3] @ so3_exp(f * so3_log(T0[:3, :3].T @ T1[:3, :3]))
            poses[k, :3, 3] = (1 - f) * T0[:3, 3] + f * T1[:3, 3]
            found[k] = True
    return poses, found


def _keyframe_poses(sequence: EurocSequence, keyframes: list[tuple[int, int]], poses_tum, ground_truth: bool,
                    tum_frame: str, config: ReconstructionConfig, T_body_rect: np.ndarray
                    ) -> tuple[np.ndarray, str]:
    """``T_world_rect`` ``(K, 4, 4)`` of the key-frames and a description of where the poses came from."""
    if poses_tum is not None and ground_truth:
        raise InputError("poses: give either a TUM pose file or ground_truth, not both")
    if poses_tum is not None:
        from ..evaluation.trajectory import read_trajectory

        if tum_frame not in ("body", "cam0"):
            raise InputError(f"tum_frame: expected 'body' or 'cam0', got {tum_frame!r}")
        source, trajectory = Path(poses_tum), read_trajectory(poses_tum, format="tum")
        T_cam0_rect = np.linalg.inv(sequence.cam0.T_body_cam) @ T_body_rect
        T_frame_rect = T_body_rect if tum_frame == "body" else T_cam0_rect
        description = f"tum ({tum_frame}): {source}"
    else:
        if sequence.groundtruth is None:
            raise InputError(f"{sequence.mav0}: no ground truth (state_groundtruth_estimate0); give the "
                             "key-frame poses as a TUM file")
        source, trajectory = sequence.mav0 / "state_groundtruth_estimate0", sequence.groundtruth
        T_frame_rect, description = T_body_rect, "groundtruth"
    t_ns = np.array([t for _, t in keyframes], np.int64)
    poses, found = poses_at(trajectory, t_ns, config.pose_tolerance_ns, config.max_pose_gap_ns)
    if not found.all():
        missing = [keyframes[k] for k in np.flatnonzero(~found)]
        listed = ", ".join(f"frame {i} (t_ns {t})" for i, t in missing[:5]) + (" ..." if len(missing) > 5 else "")
        span = f"{int(trajectory.t_ns[0])}..{int(trajectory.t_ns[-1])}" if len(trajectory) else "nothing"
        raise InputError(f"{source}: no pose for {len(missing)} of {len(keyframes)} key-frames (none within "
                         f"{config.pose_tolerance_ns} ns, nor two around at most {config.max_pose_gap_ns} ns "
                         f"apart; the poses span t_ns {span}): {listed}")
    return poses @ T_frame_rect, description


def _open_stereo(sequence_path) -> EurocSequence:
    sequence = EurocSequence(sequence_path)
    if sequence.rig is None:
        raise InputError(f"{sequence.mav0}: no cam1 (right camera); dense reconstruction needs a stereo sequence")
    return sequence


def integrate_keyframes(seq: EurocSequence, rectifier: StereoRectifier, keyframes: list[tuple[int, int]],
                        T_world_rect: np.ndarray, config: ReconstructionConfig, progress: bool = True) -> dict:
    """Dense points of every key-frame merged into one :class:`VoxelMap`.

    Returns:
        ``voxel_map``, ``keyframes`` (per used key-frame: its frame, the share of pixels with a disparity
        and the :class:`IntegrationStats`), ``skipped`` (key-frames without a right image),
        ``camera_xyz`` ``(K, 3)`` and ``timings_s``.
    """
    camera = rectifier.rectified.left
    voxel_map = VoxelMap(camera, config.voxel)
    timings = dict.fromkeys(("read_rectify", "disparity", "points", "merge"), 0.0)
    used, skipped, camera_xyz = [], [], []

    def timed(step, function, *args):
        clock = time.perf_counter()
        result = function(*args)
        timings[step] += time.perf_counter() - clock
        return result

    bar = tqdm(total=len(keyframes), desc="reconstruct", unit="key-frame", disable=not progress)
    for number, ((index, t_ns), pose) in enumerate(zip(keyframes, T_world_rect)):
        partner = seq.stereo_partner(index)
        if partner is None:
            skipped.append({"frame_index": index, "t_ns": t_ns, "reason": "no right image"})
        else:
            left, right = timed("read_rectify", lambda: rectifier.rectify(
                seq.image("cam0", index, gray=False), seq.image("cam1", partner, gray=False)))
            disparity = timed("disparity", compute_disparity, left, right, config.dense)
            points = timed("points", points_from_disparity, disparity, camera, rectifier.baseline_m, left,
                           config.dense)
            stats = timed("merge", voxel_map.integrate, points, pose, number)
            used.append({"frame_index": index, "t_ns": t_ns,
                         "disparity_valid_fraction": float(np.isfinite(disparity).mean()), **stats.to_dict()})
            camera_xyz.append(pose[:3, 3])
            bar.set_postfix(points=len(voxel_map))
        bar.update(1)
    bar.close()
    return {"voxel_map": voxel_map, "keyframes": used, "skipped": skipped,
            "camera_xyz": np.array(camera_xyz).reshape(-1, 3), "timings_s": timings}


def reconstruct_command(sequence: str | Path, out_dir: str | Path, keyframes_csv: str | Path | None = None,
                        poses_tum: str | Path | None = None, ground_truth: bool = False,
                        config_path: str | Path | None = None, progress: bool = True,
                        tum_frame: Literal["body", "cam0"] = "body",
                        config: ReconstructionConfig | None = None) -> dict:
    """The whole ``keyshot reconstruct`` run (see the module docstring); returns its summary.

    ``config`` (a :class:`ReconstructionConfig`) is used instead of ``config_path`` when given.
    """
    started = time.perf_counter()
    if config is None:
        config = load_config(ReconstructionConfig, config_path)
    seq = _open_stereo(sequence)
    out_dir = Path(out_dir)
    if not out_dir.parent.is_dir():
        raise InputError(f"{out_dir}: parent folder {out_dir.parent} does not exist")
    if keyframes_csv is not None:
        keyframes, keyframe_source = read_keyframes_csv(keyframes_csv, seq), str(keyframes_csv)
    else:
        keyframes = [(i, int(seq.cam0_t_ns[i])) for i in range(0, len(seq), config.keyframe_every)]
        keyframe_source = f"every {config.keyframe_every} frames from frame 0"
    rectifier = StereoRectifier(seq.rig)
    poses, pose_source = _keyframe_poses(seq, keyframes, poses_tum, ground_truth, tum_frame, config,
                                         rectifier.rectified.left.T_body_cam)

    run = integrate_keyframes(seq, rectifier, keyframes, poses, config, progress)
    if not run["keyframes"]:
        raise InputError(f"{seq.mav0}: none of the {len(keyframes)} key-frames has a stereo pair")
    timings, voxel_map = run["timings_s"], run["voxel_map"]
    clock = time.perf_counter()
    cloud, mesh = reconstruct_surface(voxel_map.cloud(), config.surface)
    timings["surface"] = time.perf_counter() - clock
    accuracy = _synthetic_accuracy(seq, run, cloud, mesh, poses_tum is not None, config, rectifier)

    with csvio.staged_files(out_dir) as tmp:
        clock = time.perf_counter()
        write_points_ply(tmp / "points.ply", cloud)
        write_mesh_ply(tmp / "mesh.ply", mesh)
        timings["write_ply"] = time.perf_counter() - clock
        clock = time.perf_counter()
        save_reconstruction_png(tmp / "reconstruction.png", cloud, mesh, run["camera_xyz"],
                                max_points=config.render_max_points, max_triangles=config.render_max_triangles,
                                title=f"{seq.root.name}: {len(run['keyframes'])} key-frames, {pose_source}")
        timings["render"] = time.perf_counter() - clock
        timings["total"] = time.perf_counter() - started
        report = {
            "sequence": str(seq.root), "frame": "world", "poses": pose_source, "keyframes_source": keyframe_source,
            "keyframes_used": len(run["keyframes"]), "voxel_size_m": config.voxel.voxel_size_m,
            "points_without_merging": sum(k["new_points"] for k in run["keyframes"]),
            "points_merged": len(voxel_map), "points": len(cloud),
            "mesh_vertices": len(mesh.vertices_xyz), "mesh_triangles": len(mesh.triangles),
            "mesh_area_m2": mesh.area_m2,
            "bounds_min_xyz": cloud.positions_xyz.min(0).tolist() if len(cloud) else None,
            "bounds_max_xyz": cloud.positions_xyz.max(0).tolist() if len(cloud) else None,
            "accuracy": accuracy,
            "timings_s": timings, "keyframes": run["keyframes"], "skipped_keyframes": run["skipped"],
            "config": to_dict(config),
        }
        csvio.write_text_atomic(tmp / "reconstruction.json", json.dumps(report, indent=1) + "\n")
    return {"out": str(out_dir), "poses": pose_source, "keyframes": report["keyframes_used"],
            "skipped": len(run["skipped"]), "points_without_merging": report["points_without_merging"],
            "points_merged": len(voxel_map), "points": len(cloud), "mesh_triangles": len(mesh.triangles),
            **({f"accuracy_{k}": v for k, v in accuracy.items() if k != "note"} if accuracy else {}),
            "seconds": timings["total"]}


def _synthetic_accuracy(seq: EurocSequence, run: dict, cloud, mesh, aligned: bool, config: ReconstructionConfig,
                        rectifier: StereoRectifier) -> dict | None:
    """Accuracy and completeness against the true geometry when ``seq`` is a synthetic world (else None);
    with poses other than the ground truth, after aligning the key-frame positions onto the true ones
    (see :mod:`keyshot_torch.reconstruction.evaluate`). Scoring never fails a finished reconstruction: when it
    cannot be done (no true pose at a key-frame, fewer than 3 key-frames to align) only a ``note`` says why."""
    if not (seq.root / "labels.json").is_file() or not (seq.root / "world").is_dir() or not len(cloud):
        return None
    from ..reconstruction.evaluate import align_to_truth, surface_scores
    from ..sources.synthetic import SyntheticSequence

    used = [(k["frame_index"], k["t_ns"]) for k in run["keyframes"]]
    points, vertices, extra = cloud.positions_xyz, mesh.vertices_xyz, {}
    try:
        world = SyntheticSequence(seq.root)
        if aligned:
            true_poses, _ = _keyframe_poses(seq, used, None, True, "body", config,
                                            rectifier.rectified.left.T_body_cam)
            R, t, rmse = align_to_truth(run["camera_xyz"], true_poses[:, :3, 3])
            points, vertices = points @ R.T + t, vertices @ R.T + t
            extra = {"keyframe_ate_rmse_m": rmse, "note": "cloud aligned by the SE(3) fit of the key-frame positions"}
        return {**surface_scores(points, world, [i for i, _ in used], mesh_vertices_xyz=vertices), **extra}
    except (InputError, FormatError) as exc:
        return {"note": f"not scored against the true geometry: {exc}"}
