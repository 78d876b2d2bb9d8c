"""Odometry evaluation: ATE on 5-frame snippets and the whole trajectory's translation error.

Conventions (GEOMETRY.md): a trajectory is [N,4,4] camera-to-world matrices T_world_cam(k);
``T_next_prev[k]`` = T_{k+1<-k} maps points of frame k into frame k+1 (the pose net's
T_src_tgt for target k and source k + 1), so T_world_cam(k+1) = T_world_cam(k) inv(T_next_prev[k]).

* Snippet ATE (Zhou et al. / monodepth2, the community number): for every run of ``length``
  consecutive frames, the camera positions relative to the snippet's first frame, GT and
  predicted; the prediction's first position is moved onto the GT's (both are 0 here), then
  (aligned variant) scaled by the least-squares factor s = sum(gt . pred) / sum(pred . pred).
  The value is ``sqrt(sum ||s pred - gt||^2) / length`` - the reference's formula, which is
  RMSE / sqrt(length), reproduced for comparable numbers. The unaligned variant (s = 1) is
  what a metric pose (MonoPP) should be judged by.
* Whole trajectory: the chained predicted trajectory against the GT, both expressed in the
  first frame: the position RMSE without and with the least-squares scale, the end-point
  error (metres and % of the GT path length), and the KITTI odometry segment errors
  (translation % and rotation deg / 100 m over 100, 200, ..., 800 m sub-sequences, when the
  trajectory is long enough).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "KITTI_SEGMENTS",
    "evaluate_trajectory",
    "load_pose_model",
    "predict_relative_poses",
    "read_pose_sequence",
    "relative_poses",
    "segment_errors",
    "snippet_ate",
    "snippet_ates",
    "snippet_positions",
    "trajectory_errors",
    "trajectory_from_relative",
]

KITTI_SEGMENTS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
"""Sub-sequence lengths (m) of the KITTI odometry translation / rotation errors."""


def _inverse(T: np.ndarray) -> np.ndarray:
    """Closed-form inverse of rigid transforms [..., 4, 4]."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def _check_poses(name: str, T: Any, min_count: int = 1) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) < min_count:
        raise ValueError(f"{name} must be [N,4,4] with N >= {min_count}, got shape {T.shape}")
    return T


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """T_next_prev[k] = inv(T_world_cam(k+1)) T_world_cam(k) of a trajectory.

    Args:
        poses: [N,4,4] camera-to-world matrices.

    Returns:
        [N-1,4,4].
    """
    poses = _check_poses("poses", poses, 1)
    return _inverse(poses[1:]) @ poses[:-1]


def trajectory_from_relative(T_next_prev: np.ndarray) -> np.ndarray:
    """Chain relative poses into camera-to-world matrices, frame 0 at the identity.

    Args:
        T_next_prev: [N-1,4,4], T_{k+1<-k}.

    Returns:
        [N,4,4] T_world_cam(k) with T_world_cam(0) = I.
    """
    rel = _check_poses("T_next_prev", T_next_prev, 0)
    poses = np.tile(np.eye(4), (len(rel) + 1, 1, 1))
    for k, T in enumerate(rel):
        poses[k + 1] = poses[k] @ _inverse(T)
    return poses


def snippet_positions(T_next_prev: np.ndarray, start: int, length: int) -> np.ndarray:
    """Camera positions of frames start .. start+length-1 in the camera frame of ``start``.

    Args:
        T_next_prev: [N-1,4,4] relative poses.
        start: First frame of the snippet.
        length: Frames in the snippet.

    Returns:
        [length, 3]; the first row is 0.
    """
    rel = _check_poses("T_next_prev", T_next_prev, 0)
    if start < 0 or length < 1 or start + length - 1 > len(rel):
        raise ValueError(f"snippet [{start}, {start + length}) does not fit {len(rel) + 1} frames")
    return trajectory_from_relative(rel[start : start + length - 1])[:, :3, 3]


def snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray, align_scale: bool = True) -> float:
    """ATE of one snippet, the community formula (module docs).

    Args:
        gt_xyz: [L,3] GT positions.
        pred_xyz: [L,3] predicted positions.
        align_scale: Scale the prediction by the least-squares factor first.

    Returns:
        sqrt(sum ||s (pred + offset) - gt||^2) / L with offset = gt[0] - pred[0].
    """
    gt = np.asarray(gt_xyz, dtype=np.float64)
    pred = np.asarray(pred_xyz, dtype=np.float64)
    if gt.shape != pred.shape or gt.ndim != 2 or gt.shape[1] != 3 or len(gt) == 0:
        raise ValueError(
            f"gt_xyz and pred_xyz must be one [L,3] shape, got {gt.shape}, {pred.shape}"
        )
    pred = pred + (gt[0] - pred[0])
    scale = 1.0
    if align_scale:
        denom = float(np.sum(pred * pred))
        scale = float(np.sum(gt * pred)) / denom if denom > 0 else 1.0
    return float(np.sqrt(np.sum((scale * pred - gt) ** 2)) / len(gt))


def snippet_ates(
    gt_poses: np.ndarray, pred_T_next_prev: np.ndarray, length: int = 5, align_scale: bool = True
) -> np.ndarray:
    """ATE of every ``length``-frame snippet of a sequence (starts 0 .. N - length).

    Args:
        gt_poses: [N,4,4] GT camera-to-world matrices.
        pred_T_next_prev: [N-1,4,4] predicted T_{k+1<-k}.
        length: Frames per snippet (5 in the community protocol).
        align_scale: Per-snippet least-squares scale (the community number) or none.

    Returns:
        [N - length + 1] ATEs.
    """
    gt_poses = _check_poses("gt_poses", gt_poses, length)
    pred = _check_poses("pred_T_next_prev", pred_T_next_prev, 0)
    if len(pred) != len(gt_poses) - 1:
        raise ValueError(
            f"{len(gt_poses)} GT poses need {len(gt_poses) - 1} relative predictions, "
            f"got {len(pred)}"
        )
    gt_rel = relative_poses(gt_poses)
    return np.array(
        [
            snippet_ate(
                snippet_positions(gt_rel, i, length),
                snippet_positions(pred, i, length),
                align_scale,
            )
            for i in range(len(gt_poses) - length + 1)
        ]
    )


def _in_first_frame(poses: np.ndarray) -> np.ndarray:
    return _inverse(poses[0])[None] @ poses


def _path_lengths(poses: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _angle(R: np.ndarray) -> float:
    return float(math.acos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def segment_errors(
    gt_poses: np.ndarray,
    pred_poses: np.ndarray,
    lengths: Sequence[float] = KITTI_SEGMENTS,
    step: int = 10,
) -> dict[str, float] | None:
    """KITTI-odometry-style errors over sub-sequences of fixed GT path length.

    From every ``step``-th frame and for every length L, the first later frame at least L
    metres further along the GT path closes a segment; the error of the predicted relative
    motion over it, E = inv(pred_rel) gt_rel, gives ||t(E)|| / L and angle(R(E)) / L.

    Args:
        gt_poses: [N,4,4] GT camera-to-world.
        pred_poses: [N,4,4] predicted camera-to-world.
        lengths: Segment lengths in metres.
        step: Frame stride of the segment starts.

    Returns:
        {"translation_pct": mean ||t(E)|| / L * 100, "rotation_deg_per_100m": mean
        angle / L * 100 in degrees, "num_segments"}, or None when no segment fits.
    """
    gt = _check_poses("gt_poses", gt_poses, 2)
    pred = _check_poses("pred_poses", pred_poses, 2)
    if len(gt) != len(pred):
        raise ValueError(f"{len(gt)} GT poses but {len(pred)} predicted")
    dist = _path_lengths(gt)
    t_errs, r_errs = [], []
    for first in range(0, len(gt), step):
        for length in lengths:
            later = np.nonzero(dist >= dist[first] + length)[0]
            if later.size == 0:
                continue
            last = int(later[0])
            gt_rel = _inverse(gt[first]) @ gt[last]
            pred_rel = _inverse(pred[first]) @ pred[last]
            error = _inverse(pred_rel) @ gt_rel
            t_errs.append(np.linalg.norm(error[:3, 3]) / length)
            r_errs.append(_angle(error[:3, :3]) / length)
    if not t_errs:
        return None
    return {
        "translation_pct": float(np.mean(t_errs) * 100.0),
        "rotation_deg_per_100m": float(np.degrees(np.mean(r_errs)) * 100.0),
        "num_segments": len(t_errs),
    }


def trajectory_errors(
    gt_poses: np.ndarray,
    pred_T_next_prev: np.ndarray,
    segment_lengths: Sequence[float] = KITTI_SEGMENTS,
) -> dict[str, Any]:
    """Whole-trajectory translation errors of a chained prediction (module docs).

    Args:
        gt_poses: [N,4,4] GT camera-to-world.
        pred_T_next_prev: [N-1,4,4] predicted T_{k+1<-k}.
        segment_lengths: Sub-sequence lengths of :func:`segment_errors`.

    Returns:
        {"ate_rmse" (m, no alignment beyond the common first frame), "ate_rmse_scaled" (m,
        after the least-squares scale), "scale" (that factor), "final_error" (m),
        "path_length" (m, GT), "final_error_pct", "segments" (:func:`segment_errors` or
        None)}.
    """
    gt = _in_first_frame(_check_poses("gt_poses", gt_poses, 2))
    pred = trajectory_from_relative(pred_T_next_prev)
    if len(pred) != len(gt):
        raise ValueError(f"{len(gt)} GT poses need {len(gt) - 1} relative predictions")
    g, p = gt[:, :3, 3], pred[:, :3, 3]
    denom = float(np.sum(p * p))
    scale = float(np.sum(g * p)) / denom if denom > 0 else float("nan")
    path = float(_path_lengths(gt)[-1])
    final = float(np.linalg.norm(p[-1] - g[-1]))
    return {
        "ate_rmse": float(np.sqrt(np.mean(np.sum((p - g) ** 2, axis=1)))),
        "ate_rmse_scaled": float(np.sqrt(np.mean(np.sum((scale * p - g) ** 2, axis=1))))
        if math.isfinite(scale)
        else float("nan"),
        "scale": scale,
        "final_error": final,
        "path_length": path,
        "final_error_pct": 100.0 * final / path if path > 0 else float("nan"),
        "segments": segment_errors(gt, pred, segment_lengths),
    }


def evaluate_trajectory(
    gt_poses: np.ndarray, pred_T_next_prev: np.ndarray, snippet_length: int = 5
) -> dict[str, Any]:
    """All pose numbers of a sequence: snippet ATE aligned and unaligned, trajectory errors.

    Args:
        gt_poses: [N,4,4] GT camera-to-world.
        pred_T_next_prev: [N-1,4,4] predicted T_{k+1<-k}.
        snippet_length: Frames per snippet.

    Returns:
        {"num_frames", "snippet_length", "num_snippets", "ate_aligned": {"mean", "std"},
        "ate_unaligned": {"mean", "std"}, "trajectory": :func:`trajectory_errors`}.
    """
    aligned = snippet_ates(gt_poses, pred_T_next_prev, snippet_length, True)
    unaligned = snippet_ates(gt_poses, pred_T_next_prev, snippet_length, False)
    return {
        "num_frames": int(len(gt_poses)),
        "snippet_length": int(snippet_length),
        "num_snippets": int(len(aligned)),
        "ate_aligned": {"mean": float(aligned.mean()), "std": float(aligned.std())},
        "ate_unaligned": {"mean": float(unaligned.mean()), "std": float(unaligned.std())},
        "trajectory": trajectory_errors(gt_poses, pred_T_next_prev),
    }


# ----------------------------------------------------------------------------------------
# Sequences and the pose net


def read_pose_sequence(
    data_path: str | Path, sequence: str, image_ext: str = "png"
) -> tuple[list[Path], np.ndarray]:
    """The frames and GT camera-to-world poses of one sequence.

    Two layouts are recognised:

    * KITTI odometry (the devkit's, not described in PROTOCOL.md):
      ``<data_path>/sequences/<sequence>/image_2/%06d.<ext>`` with the GT in
      ``<data_path>/poses/<sequence>.txt``. Those poses are the left grey camera's (cam 0);
      like the community code, they are used for the colour camera 2 unchanged.
    * KITTI raw / synthetic: ``<data_path>/<sequence>/image_02/data/%010d.<ext>`` with
      ``<data_path>/<sequence>/poses.txt`` (camera 2), e.g. ``sequence`` =
      ``2011_01_01/2011_01_01_drive_0002_sync`` of ``python -m monopp.data.synthetic``.

    Both pose files hold per frame the 12 row-major numbers of a 3x4 camera-to-world matrix.

    Args:
        data_path: Dataset root.
        sequence: Odometry sequence ("09", "10") or drive folder.
        image_ext: Image extension.

    Returns:
        (frame paths in order, [N,4,4] poses).

    Raises:
        DataError: Neither layout found, or frames and poses disagree in number.
    """
    from monopp.data.images import DataError
    from monopp.data.kitti import read_poses

    root = Path(data_path)
    ext = image_ext.lstrip(".")
    odometry = root / "sequences" / sequence / "image_2"
    raw = root / sequence / "image_02" / "data"
    if odometry.is_dir():
        images, pose_file = sorted(odometry.glob(f"*.{ext}")), root / "poses" / f"{sequence}.txt"
    elif raw.is_dir():
        images, pose_file = sorted(raw.glob(f"*.{ext}")), root / sequence / "poses.txt"
    else:
        raise DataError(
            f"no sequence {sequence!r} under {root}: expected {odometry} (KITTI odometry) or "
            f"{raw} (KITTI raw / synthetic)"
        )
    if not pose_file.is_file():
        raise DataError(f"missing GT poses {pose_file} for sequence {sequence!r}")
    poses = read_poses(pose_file)
    if len(images) < 2 or len(images) != len(poses):
        raise DataError(
            f"sequence {sequence!r}: {len(images)} .{ext} frames but {len(poses)} poses in "
            f"{pose_file}"
        )
    return images, poses


def load_pose_model(
    path: str | Path, device: Any = "cpu", weights: str = "auto"
) -> tuple[Any, Any]:
    """The pose net of a monopp checkpoint, in eval mode, and the run's config.

    ``weights``: as :func:`monopp.deploy.model.load_depth_model` (``auto``: the run's weight
    average where it kept one).

    Raises:
        CheckpointError: Unreadable checkpoint or no matching ``pose_net.*`` weights.
    """
    from monopp.config import config_from_dict
    from monopp.networks import PoseNet
    from monopp.utils.checkpoint import CheckpointError, checkpoint_weights, load_checkpoint

    state = load_checkpoint(path, map_location="cpu")
    try:
        cfg = config_from_dict(state["config"])
    except Exception as exc:  # noqa: BLE001 - any config problem means the same here
        raise CheckpointError(f"checkpoint '{path}' holds an unreadable config: {exc}") from None
    m = cfg.model
    net = PoseNet(m.pose_encoder_layers, "none", m.pose_translation_scale, m.pose_rotation_scale)
    prefix = "pose_net."
    tensors, _ = checkpoint_weights(state, path, weights)
    own = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    missing, unexpected = net.load_state_dict(own, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint '{path}' has no {cfg.model.pose_encoder_layers}-layer pose net "
            f"(missing {len(missing)} tensors, e.g. {missing[:2]})"
        )
    return net.to(device).eval(), cfg


def predict_relative_poses(
    pose_net: Any,
    frames: Sequence[Path],
    height: int,
    width: int,
    batch_size: int = 16,
    device: Any = "cpu",
    progress: bool = False,
) -> np.ndarray:
    """T_{k+1<-k} for every consecutive pair of frames, from the pose net.

    Frames are resized to the network size with PIL LANCZOS (as in training) and fed as
    (target k, source k+1, offset +1).

    Args:
        pose_net: :class:`monopp.networks.PoseNet`.
        frames: The N frame paths in order.
        height: Network height.
        width: Network width.
        batch_size: Pairs per forward pass.
        device: Where the net runs.
        progress: Show a progress bar.

    Returns:
        [N-1,4,4] float64.
    """
    import torch
    from tqdm import tqdm

    from monopp.data.images import load_rgb
    from monopp.data.transforms import resize, to_tensor

    def load(path: Path):
        return to_tensor(resize(load_rgb(path), height, width))

    out = []
    previous = load(frames[0])
    with (
        torch.no_grad(),
        tqdm(total=len(frames) - 1, desc="pose", unit="pair", disable=not progress) as bar,
    ):
        for start in range(0, len(frames) - 1, batch_size):
            targets, sources = [], []
            for k in range(start, min(start + batch_size, len(frames) - 1)):
                current = load(frames[k + 1])
                targets.append(previous)
                sources.append(current)
                previous = current
            T = pose_net(torch.stack(targets).to(device), torch.stack(sources).to(device), 1)
            out.append(T.double().cpu().numpy())
            bar.update(len(targets))
    return np.concatenate(out)
