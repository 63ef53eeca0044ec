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
voxel size, the config), ``reconstruction.png`` and ``timing.json`` (``timings_s`` per step, the only file
that differs between two identical runs). They are written into a temporary folder next to ``out_dir`` and
moved into it at the end, so a failed run leaves nothing half-written.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from ..config import load_config, to_dict
from ..errors import FormatError, InputError
from ..files import check_output, staged_files, write_text_atomic, write_timing
from ..reconstruction.config import ReconstructionConfig
from ..reconstruction.io import write_mesh_ply, write_points_ply
from ..reconstruction.render import save_reconstruction_png
from ..reconstruction.run import DEFAULT_TUM_FRAME, TumFrame, integrate_keyframes, keyframe_poses, open_stereo
from ..reconstruction.surface import reconstruct_surface
from ..sources.calibration import StereoRectifier
from ..sources.euroc import EurocSequence
from ..sources.keyframes_csv import read_keyframes_csv


RECONSTRUCTION_FILES = ("points.ply", "mesh.ply", "reconstruction.png", "reconstruction.json")


def reconstruct_command(sequence: str | Path, out_dir: str | Path, keyframes_csv: str | Path | None = None,
                        poses_tum: str | Path | None = None, ground_truth: bool = False,
                        config_path: str | Path | None = None, progress: bool = True,
                        tum_frame: TumFrame = DEFAULT_TUM_FRAME,
                        config: ReconstructionConfig | None = None) -> dict:
    """The whole ``keyshot reconstruct`` run (see the module docstring); returns its summary.

    ``config`` (a :class:`ReconstructionConfig`) is used instead of ``config_path`` when given.
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    inputs = (sequence, keyframes_csv, poses_tum, config_path)
    check_output(out_dir, inputs, kind="into", names=RECONSTRUCTION_FILES)
    if not out_dir.parent.is_dir():
        raise InputError(f"{out_dir}: parent folder {out_dir.parent} does not exist")
    if config is None:
        config = load_config(ReconstructionConfig, config_path)
    seq = open_stereo(sequence)
    if keyframes_csv is not None:
        keyframes, keyframe_source = read_keyframes_csv(keyframes_csv, seq), str(keyframes_csv)
    else:
        keyframes = [(i, int(seq.cam0_t_ns[i])) for i in range(0, len(seq), config.keyframe_every)]
        keyframe_source = f"every {config.keyframe_every} frames from frame 0"
    rectifier = StereoRectifier(seq.rig)
    poses, pose_source = keyframe_poses(seq, keyframes, poses_tum, ground_truth, tum_frame, config,
                                         rectifier.rectified.left.T_body_cam)

    run = integrate_keyframes(seq, rectifier, keyframes, poses, config, progress)
    if not run["keyframes"]:
        raise InputError(f"{seq.mav0}: none of the {len(keyframes)} key-frames has a stereo pair")
    timings, voxel_map = run["timings_s"], run["voxel_map"]
    clock = time.perf_counter()
    cloud, mesh = reconstruct_surface(voxel_map.cloud(), config.surface)
    timings["surface"] = time.perf_counter() - clock
    accuracy = _synthetic_accuracy(seq, run, cloud, mesh, poses_tum is not None, config, rectifier)

    with staged_files(out_dir, inputs=inputs) as tmp:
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
            "keyframes": run["keyframes"], "skipped_keyframes": run["skipped"],
            "config": to_dict(config),
        }
        write_text_atomic(tmp / "reconstruction.json", json.dumps(report, indent=1) + "\n")
        write_timing(tmp, {"timings_s": timings})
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
    from ..evaluation.reconstruction_accuracy import align_to_truth, surface_scores
    from ..synth.world import SyntheticSequence

    used = [(k["frame_index"], k["t_ns"]) for k in run["keyframes"]]
    points, vertices, extra = cloud.positions_xyz, mesh.vertices_xyz, {}
    try:
        world = SyntheticSequence(seq.root)
        if aligned:
            true_poses, _ = keyframe_poses(seq, used, None, True, "body", config,
                                            rectifier.rectified.left.T_body_cam)
            R, t, rmse = align_to_truth(run["camera_xyz"], true_poses[:, :3, 3])
            points, vertices = points @ R.T + t, vertices @ R.T + t
            extra = {"keyframe_ate_rmse_m": rmse, "note": "cloud aligned by the SE(3) fit of the key-frame positions"}
        return {**surface_scores(points, world, [i for i, _ in used], mesh_vertices_xyz=vertices), **extra}
    except (InputError, FormatError) as exc:
        return {"note": f"not scored against the true geometry: {exc}"}
