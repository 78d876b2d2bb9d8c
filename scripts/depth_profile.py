"""Where a synthetic-world checkpoint's depth is too far or too near: class x GT distance.

For every label class of the synthetic world and every GT-distance bin, the median over the
scored pixels of pred / GT (metric, no scaling) and the AbsRel, pooled over the test images.
The evaluation's per-class ``depth_scale`` is one number a class; this splits it by distance,
which is where a systematic error shows (docs/experiments.md "Where the scale's error lies":
the road metric within a few percent at 6-20 m, the facades at 6-15 m drawn 7-26% too far).

    python scripts/depth_profile.py --checkpoint RUN/checkpoints/last.pt --data-path data/synthetic

prints one line per class (``[lo-hi m n=pixels pred:GT AbsRel]`` per bin) and, with
``--output FILE``, writes the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DEFAULT_EDGES = (0.0, 6.0, 10.0, 15.0, 20.0, 30.0, 50.0, 80.0)


def profile(
    gts: list[np.ndarray], preds: list[np.ndarray], labels: list[np.ndarray], names, edges
) -> dict[str, list[dict]]:
    """{class: [{"low", "high", "pixels", "depth_scale", "abs_rel"} per bin]} over the images.

    ``gts`` / ``preds`` / ``labels``: per image, the scored pixels' GT depth, predicted depth
    and label id (1-D, one length an image). A bin without a pixel has None for both numbers.
    """
    g = np.concatenate(gts)
    p = np.concatenate(preds)
    lab = np.concatenate(labels)
    out: dict[str, list[dict]] = {}
    for cid, name in enumerate(names):
        in_class = lab == cid
        if not in_class.any():
            continue
        rows = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            k = in_class & (g >= lo) & (g < hi)
            n = int(k.sum())
            rows.append(
                {
                    "low": float(lo),
                    "high": float(hi),
                    "pixels": n,
                    "depth_scale": float(np.median(p[k] / g[k])) if n else None,
                    "abs_rel": float(np.mean(np.abs(p[k] - g[k]) / g[k])) if n else None,
                }
            )
        out[name] = rows
    return out


def format_profile(table: dict[str, list[dict]]) -> str:
    lines = []
    for name, rows in table.items():
        cells = [
            f"[{r['low']:g}-{r['high']:g} m n={r['pixels']} "
            f"x{r['depth_scale']:.2f} {r['abs_rel']:.2f}]"
            for r in rows
            if r["pixels"]
        ]
        lines.append(f"{name:11s} " + " ".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data-path", default="data/synthetic", help="a synthetic world's root")
    parser.add_argument("--splits-dir", default=None, help="default: DATA/splits")
    parser.add_argument("--weights", default="auto", choices=("auto", "raw", "ema"))
    parser.add_argument(
        "--edges", default=",".join(f"{e:g}" for e in DEFAULT_EDGES), help="bin edges in metres"
    )
    parser.add_argument("--output", default=None, help="also write the table as JSON here")
    args = parser.parse_args(argv)

    from monopp.data.images import DataError
    from monopp.data.splits import SplitError
    from monopp.data.synthetic.world import LABEL_NAMES
    from monopp.deploy.model import load_depth_model
    from monopp.evaluation import evaluator as ev
    from monopp.evaluation.scoring import evaluation_mask, resize_disparity
    from monopp.utils.checkpoint import CheckpointError

    try:
        edges = tuple(float(e) for e in args.edges.split(","))
    except ValueError:
        parser.error(f"--edges: expected comma-separated metres, got {args.edges!r}")
    if (
        len(edges) < 2
        or any(b <= a for a, b in zip(edges[:-1], edges[1:], strict=True))
        or edges[0] < 0
    ):
        parser.error(f"--edges: expected at least two increasing distances >= 0, got {edges}")
    data_path = Path(args.data_path)
    split_file = Path(args.splits_dir or data_path / "splits") / "synthetic" / "test_files.txt"
    try:
        model, cfg = load_depth_model(args.checkpoint, "cpu", args.weights)
        dataset, ground_truth, _ = ev.build_eval_dataset(
            "synthetic", data_path, split_file, cfg.data.height, cfg.data.width, cfg.data
        )
        labels = ev.synthetic_labels(dataset, data_path)
        if labels is None:
            raise DataError(
                f"{data_path}: no label maps (<drive>/labels/); is it a synthetic world?"
            )
        gts, preds, labs = [], [], []
        for pred in ev.predictions_from_model(model, dataset, ground_truth, labels=labels):
            gt = np.asarray(pred.gt, np.float32)
            mask = evaluation_mask("synthetic", gt)
            with np.errstate(divide="ignore"):
                depth = 1.0 / resize_disparity(pred.disparity, gt.shape)[mask].astype(np.float64)
            gts.append(gt[mask].astype(np.float64))
            preds.append(np.where(np.isfinite(depth) & (depth > 0), depth, 80.0))
            labs.append(np.asarray(pred.labels)[mask])
    except (CheckpointError, DataError, SplitError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    table = profile(gts, preds, labs, LABEL_NAMES, edges)
    print(f"{args.checkpoint}: pred:GT (metric) and AbsRel by class and GT distance")
    print(format_profile(table))
    if args.output:
        Path(args.output).write_text(json.dumps(table, indent=2) + "\n")
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
