"""Where the teacher's depth error comes from, on the synthetic world: its flow or its pose.

    python scripts/teacher_error.py --checkpoint RUN/checkpoints/last.pt --out OUT \
        [--data-path W] [--drives train,val,test | 2011_01_01_drive_0000_sync,...]

The teacher's D_pp is a function of two learned things: the pose (it builds the road
homography, the epipolar direction and the metric baseline) and the flowscale decoder's signed
flow m. On the synthetic world both have exact ground truth, so the error of D_pp splits in
two. For every target pixel with a GT depth and both neighbours as sources:

- m*: the flow a perfect matcher of (I_t, I_w) outputs under the model's own pose: the pixel's
  true source position (GT depth and GT pose, :func:`monopp.geometry.match_to_residual_flow`
  through the model's homography), its component along the model's epipolar direction;
- D*: D_pp of m* under the model's pose (the teacher's depth had its flow been perfect: the
  pose's part of the error); the teacher's own D_pp (of its m, the same formulas and clamp);
- the student's depth on the same pixels;
- L_res's photometric error with the teacher's flow and with m* (is the wrong flow the loss's
  minimum, or a minimum the teacher did not reach?).

Per drive role (train / val / test, from ``W/splits/synthetic``) and per label class
(``monopp.data.synthetic.LABEL_NAMES``; sky and moving cars left out: no rigid GT flow), over
the pixels where the teacher's pair is valid (moving, D_pp defined): the share of pixels,
median abs(m*) and abs(m - m*) in pixels at this width, mean and median AbsRel of D_pp, D* and the
student, the share M_cert keeps and D_pp's AbsRel there; per drive the pose's translation
length over the GT's (median over pairs) and the direction's cosine. ``OUT/teacher_error.json``
holds every number, ``OUT/teacher_error.md`` the tables (also printed). The frames of a drive
with two sources are listed in ``OUT/splits/<drive>.txt`` (the files the dataset reads).
``KEY=VALUE`` tokens override the checkpoint's ``data.*`` and ``loss.*`` settings (e.g.
``loss.cert_flow_px=2`` to see what a stricter M_cert keeps); any other key is refused, since
the networks are the checkpoint's. Diagnosis only: no number here selects a model.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
ROLES = ("train", "val", "test")
SKIPPED_CLASSES = ("sky", "moving_car")
FIELDS = ("m_star", "m", "d_teacher", "d_star", "d_student", "gt", "cert", "label", "pe_teacher",
          "pe_star")  # fmt: skip


class TeacherErrorError(Exception):
    """Bad input: the message names the path or value and what was expected."""


def flow_decomposition(batch, poses, m, model_cfg, alpha: float = 0.85) -> dict[str, torch.Tensor]:
    """Per-pixel m*, D*, the teacher's D_pp and both flows' photometric errors, per source.

    Args:
        batch: a :class:`monopp.batch.Batch` with ``depth_gt`` at the network's size and
            ``poses_gt``.
        poses: {offset: [B,4,4]} the model's T_src_tgt.
        m: {offset: [B,1,H,W]} the teacher's signed flow (pixels at this width).
        model_cfg: the run's ``ModelConfig`` (the depth clamp).
        alpha: ``loss.ssim_alpha`` of the photometric error.

    Returns:
        per offset a dict of [B,1,H,W] maps: ``m_star``, ``d_star``, ``d_teacher`` (0 where
        undefined), ``pe_teacher`` / ``pe_star`` (L_res's per-pixel error: the homography-warped
        source sampled at p + u_res of m / m*, against the target) and ``ok`` (the GT match,
        both depths and both samples defined).
    """
    from monopp.geometry import (
        backproject,
        camera_rays,
        gamma_to_depth,
        homography,
        match_to_residual_flow,
        pixel_grid,
        project,
        residual_flow_to_signed_flow,
        sample,
        signed_flow_to_gamma,
        signed_flow_to_residual_flow,
        transform_points,
        warp_with_homography,
    )
    from monopp.losses import photometric_error

    K, K_inv = batch.intrinsics.K, batch.intrinsics.inverse
    normal, height = batch.normal, batch.camera_height
    B, _, H, W = batch.target.shape
    gt = batch.depth_gt
    if gt is None or gt.shape[-2:] != (H, W):
        raise TeacherErrorError(
            f"need GT depth at the network's size {H}x{W}, got "
            f"{None if gt is None else tuple(gt.shape[-2:])}: a synthetic world rendered at "
            "the run's data.height x data.width"
        )
    pixels = pixel_grid(H, W, gt.device, gt.dtype)
    points = backproject(gt, K_inv, camera_rays(K_inv, H, W))

    def depth_of(flow, pose):
        gamma, valid = signed_flow_to_gamma(flow, pixels, K, pose, normal, height)
        depth, positive = gamma_to_depth(gamma, pixels, K, normal, height, return_valid=True)
        ok = valid & positive
        depth = depth.clamp(model_cfg.min_depth, model_cfg.max_depth)
        return torch.where(ok, depth, torch.zeros_like(depth)), ok

    out = {}
    for o, pose in poses.items():
        source_points = transform_points(batch.poses_gt[o].to(gt), points)
        match, z = project(source_points, K)
        in_front = z > 1e-6
        H_src_tgt = homography(K, pose, normal, height)
        u_star, reached = match_to_residual_flow(match, pixels, H_src_tgt)
        m_star = residual_flow_to_signed_flow(u_star, pixels, K, pose)
        d_star, ok_star = depth_of(m_star, pose)
        d_teacher, ok_teacher = depth_of(m[o], pose)
        ok = (gt > 0) & in_front & reached & ok_star & ok_teacher
        out[o] = {"m_star": m_star, "d_star": d_star, "d_teacher": d_teacher}
        warped, _ = warp_with_homography(batch.sources[o], H_src_tgt)
        for key, flow in (("pe_teacher", m[o]), ("pe_star", m_star)):
            u = signed_flow_to_residual_flow(flow, pixels, K, pose)
            synth, inside = sample(warped, pixels + u)
            out[o][key] = photometric_error(synth, batch.target, alpha)
            ok = ok & inside
        out[o]["ok"] = ok
    return out


def _labels(data_path: Path, name: str, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    folder, frame = name.split()[:2]
    path = data_path / folder / "labels" / f"{int(frame):010d}.png"
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.shape != shape:
        raise TeacherErrorError(
            f"{path}: need the synthetic world's label image of {shape[1]}x{shape[0]} "
            f"({'missing or unreadable' if labels is None else f'got {labels.shape}'})"
        )
    return labels


def _drives(data_path: Path, splits_dir: Path, wanted: str) -> list[tuple[str, str, int]]:
    """[(folder, role, frames)] of the drives that ``wanted`` names (roles or folder names)."""
    roles: dict[str, str] = {}
    for role in ROLES:
        path = splits_dir / "synthetic" / f"{role}_files.txt"
        if not path.is_file():
            raise TeacherErrorError(f"{path} is missing: need the synthetic world's split files")
        for line in path.read_text().splitlines():
            if line.strip():
                roles.setdefault(line.split()[0], role)
    chosen = []
    for token in [t for t in wanted.split(",") if t]:
        hits = [f for f, r in roles.items() if token in (r, f, f.split("/")[-1])]
        if not hits:
            raise TeacherErrorError(
                f"--drives: '{token}' is neither a role ({', '.join(ROLES)}) nor a drive of "
                f"{splits_dir / 'synthetic'} (e.g. {next(iter(roles))})"
            )
        chosen += [f for f in hits if f not in chosen]
    out = []
    for folder in chosen:
        frames = len(list((data_path / folder / "image_02" / "data").glob("*.png")))
        out.append((folder, roles[folder], frames))
    return out


def measure(args: argparse.Namespace) -> dict[str, Any]:
    from monopp.batch import collate
    from monopp.config import load_config
    from monopp.config.dump import dump_yaml
    from monopp.data.loader import build_dataset
    from monopp.data.synthetic import LABEL_NAMES
    from monopp.method import load_monopp
    from monopp.trainer import SELECTION_STAGE
    from monopp.utils.checkpoint import CheckpointError

    try:
        model, saved = load_monopp(args.checkpoint)
    except CheckpointError as error:
        raise TeacherErrorError(str(error)) from None
    if not model.has_teacher:
        raise TeacherErrorError(f"checkpoint {args.checkpoint} has no teacher to measure")
    out = Path(args.out)
    (out / "splits").mkdir(parents=True, exist_ok=True)
    base = out / "_config.yaml"
    base.write_text(dump_yaml(saved))
    overrides = ["data.num_workers=0"]
    if args.data_path:
        world = Path(args.data_path)
        overrides += [f"data.data_path={world}", f"data.splits_dir={world / 'splits'}"]
    cfg = load_config([base], [*overrides, *args.overrides])
    data_path = Path(cfg.data.data_path)
    if cfg.model.road_normal != "given":
        raise TeacherErrorError(
            f"model.road_normal is '{cfg.model.road_normal}': this measure reads the world's "
            "given road normal (model.road_normal: given)"
        )
    # the networks are the checkpoint's: only what reads them may change (e.g. a stricter M_cert)
    fixed = [k.split("=")[0] for k in args.overrides if not k.startswith(("data.", "loss."))]
    if fixed:
        raise TeacherErrorError(
            f"override {', '.join(fixed)}: only data.* and loss.* act here (the networks and "
            "the model settings are the checkpoint's)"
        )
    model.cfg = dataclasses.replace(model.cfg, loss=cfg.loss)
    offsets = cfg.data.source_frames
    lo, hi = -min(offsets), max(offsets)
    pixels: dict[str, dict[str, list[np.ndarray]]] = {}
    poses: dict[str, dict[str, Any]] = {}
    from tqdm import tqdm

    for folder, role, frames in _drives(data_path, Path(cfg.data.splits_dir), args.drives):
        split = out / "splits" / f"{folder.split('/')[-1]}.txt"
        split.write_text("".join(f"{folder} {i} l\n" for i in range(lo, frames - hi)))
        dataset = build_dataset(cfg.data, split=split, mode="val", load_depth=True)
        acc = pixels.setdefault(role, {k: [] for k in FIELDS})
        lengths, cosines = [], []
        loader = torch.utils.data.DataLoader(dataset, batch_size=4, collate_fn=collate)
        for batch in tqdm(loader, desc=folder.split("/")[-1], leave=False):
            if batch.poses_gt is None:
                raise TeacherErrorError(f"{data_path / folder / 'poses.txt'}: no GT poses")
            with torch.no_grad():
                result = model(batch, SELECTION_STAGE, teacher_depth=True)
            pairs = result.teacher_pairs
            maps = flow_decomposition(
                batch, result.poses, {o: p.m for o, p in pairs.items()}, cfg.model,
                cfg.loss.ssim_alpha,
            )  # fmt: skip
            labels = np.stack([_labels(data_path, n, batch.target.shape[-2:]) for n in batch.names])
            for o, pair in pairs.items():
                t, t_gt = result.poses[o][:, :3, 3], batch.poses_gt[o][:, :3, 3]
                lengths += (t.norm(dim=1) / t_gt.norm(dim=1)).tolist()
                cosines += torch.nn.functional.cosine_similarity(t, t_gt, dim=1).tolist()
                keep = (maps[o]["ok"] & pair.valid)[:, 0].numpy()
                values = {
                    "m_star": maps[o]["m_star"], "m": pair.m, "d_teacher": maps[o]["d_teacher"],
                    "d_star": maps[o]["d_star"], "d_student": result.depth,
                    "gt": batch.depth_gt, "cert": pair.cert,
                    "pe_teacher": maps[o]["pe_teacher"], "pe_star": maps[o]["pe_star"],
                }  # fmt: skip
                for k, v in values.items():
                    acc[k].append(v[:, 0].numpy()[keep])
                acc["label"].append(labels[keep])
        poses[folder] = {
            "role": role,
            "translation_length_pred_over_gt": float(np.median(lengths)),
            "direction_cosine": float(np.median(cosines)),
        }
    if not any(a.size for acc in pixels.values() for a in acc["gt"]):
        raise TeacherErrorError(
            f"no pixel of {args.drives} has a valid teacher pair: every pose of "
            f"{args.checkpoint} moves less than loss.min_translation "
            f"({cfg.loss.min_translation} m), or no flow gives a D_pp"
        )
    rows = []
    for role, acc in pixels.items():
        c = {k: np.concatenate(v) for k, v in acc.items()}
        if not c["gt"].size:
            continue
        skipped = [LABEL_NAMES.index(n) for n in SKIPPED_CLASSES]
        counted = ~np.isin(c["label"], skipped)
        for index, name in [(None, "all")] + list(enumerate(LABEL_NAMES)):
            if name in SKIPPED_CLASSES:
                continue
            sel = counted if index is None else c["label"] == index
            if sel.sum() == 0:
                continue
            rows.append(summarise(role, name, c, sel, counted.sum()))
    return {"checkpoint": str(args.checkpoint), "overrides": list(args.overrides),
            "drives": poses, "rows": rows}  # fmt: skip


def summarise(role: str, name: str, c: dict[str, np.ndarray], sel, total: int) -> dict[str, Any]:
    """One table row: the pixels ``sel`` of the concatenated per-pixel arrays ``c``."""

    def rel(key: str, where=sel) -> np.ndarray:
        return np.abs(c[key][where] - c["gt"][where]) / c["gt"][where]

    certain = sel & c["cert"].astype(bool)
    teacher, star, student = rel("d_teacher"), rel("d_star"), rel("d_student")
    return {
        "role": role,
        "class": name,
        "pixels": int(sel.sum()),
        "share": float(sel.sum() / total),
        "m_star_px": float(np.median(np.abs(c["m_star"][sel]))),
        "flow_error_px": float(np.median(np.abs(c["m"][sel] - c["m_star"][sel]))),
        "teacher_abs_rel": float(teacher.mean()),
        "teacher_abs_rel_median": float(np.median(teacher)),
        "perfect_flow_abs_rel": float(star.mean()),
        "student_abs_rel": float(student.mean()),
        "student_abs_rel_median": float(np.median(student)),
        "photometric_error_teacher": float(c["pe_teacher"][sel].mean()),
        "photometric_error_perfect_flow": float(c["pe_star"][sel].mean()),
        "cert_share": float(certain.sum() / sel.sum()),
        "teacher_abs_rel_cert": float(rel("d_teacher", certain).mean()) if certain.any() else None,
        "student_abs_rel_cert": float(rel("d_student", certain).mean()) if certain.any() else None,
    }


def format_tables(result: dict[str, Any]) -> str:
    def f(x, digits=3):
        return "-" if x is None else f"{x:.{digits}f}"

    lines = ["| drive | role | pose translation length pred/GT | direction cosine |",
             "| --- | --- | --- | --- |"]  # fmt: skip
    for folder, d in result["drives"].items():
        length, cosine = d["translation_length_pred_over_gt"], d["direction_cosine"]
        lines.append(f"| {folder.split('/')[-1]} | {d['role']} | {length:.3f} | {cosine:.4f} |")
    header = ("| role | class | share | median abs(m*) px | median abs(m - m*) px | D_pp AbsRel "
              "(median) | perfect-flow D* AbsRel | student AbsRel (median) | L_res error m / m* "
              "| M_cert keeps | D_pp / student AbsRel on M_cert |")  # fmt: skip
    lines += ["", header, "|" + " --- |" * 11]
    for r in result["rows"]:
        lines.append(
            f"| {r['role']} | {r['class']} | {r['share']:.2f} | {r['m_star_px']:.2f} | "
            f"{r['flow_error_px']:.2f} | {f(r['teacher_abs_rel'])} "
            f"({f(r['teacher_abs_rel_median'])}) | {f(r['perfect_flow_abs_rel'])} | "
            f"{f(r['student_abs_rel'])} ({f(r['student_abs_rel_median'])}) | "
            f"{f(r['photometric_error_teacher'], 4)} / "
            f"{f(r['photometric_error_perfect_flow'], 4)} | "
            f"{r['cert_share']:.2f} | {f(r['teacher_abs_rel_cert'])} / "
            f"{f(r['student_abs_rel_cert'])} |"
        )
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="teacher_error", description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="a monopp checkpoint (.pt)")
    parser.add_argument("--out", required=True, help="folder for teacher_error.{json,md}")
    parser.add_argument("--data-path", help="the synthetic world (default: the run's data_path)")
    parser.add_argument(
        "--drives",
        default="train,val,test",
        help="comma-separated roles (train, val, test) or drive folders",
    )
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE config overrides")
    return parser.parse_intermixed_args(argv)  # KEY=VALUE tokens before and after options


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"teacher_error: --checkpoint {args.checkpoint}: no such file", file=sys.stderr)
        return 2
    try:
        result = measure(args)
    except (TeacherErrorError, ValueError) as error:
        print(f"teacher_error: {error}", file=sys.stderr)
        return 2
    out = Path(args.out)
    (out / "teacher_error.json").write_text(json.dumps(result, indent=1) + "\n")
    table = format_tables(result)
    (out / "teacher_error.md").write_text(table)
    print(table, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
