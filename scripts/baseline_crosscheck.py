"""Time the Monodepth2 code's training step against monopp's Monodepth2-style baseline step.

    python scripts/baseline_crosscheck.py [--height 192] [--width 640] [--batch 1]
        [--rounds 3] [--depth-layers 50] [--pose-layers 18] [--json FILE]

The benchmark's baseline (:class:`monopp.perf.training.BaselineStep`) is built from monopp's
networks and losses. This script builds the same step from the networks of the Monodepth2
code as published on PyPI (``monodepth2`` 1.0.0: its ``networks`` ResnetEncoder,
DepthDecoder, PoseDecoder and its ``layers`` BackprojectDepth, Project3D, SSIM,
disp_to_depth, transformation_from_parameters, get_smooth_loss) with the loss of its default
training options (four scales upsampled to full resolution, sources -1 and +1, separate
ResNet pose network, auto-masked minimum reprojection with the identity errors' 1e-5 noise,
mean-normalised disparity smoothness 1e-3, Adam), and times both steps round-robin in one
process on the same rendered batch. It prints the ratio monodepth2 step / monopp baseline
step (the issue asks for agreement within 35 %).

The Monodepth2 code is licensed for non-commercial use only, so it is not a dependency of
monopp. Install it into a scratch environment, or unpack its wheel and put it on the path:

    pip download monodepth2==1.0.0 --no-deps -d /tmp/md2
    cd /tmp/md2 && unzip monodepth2-1.0.0-py3-none-any.whl -d pkg
    PYTHONPATH=/tmp/md2/pkg python scripts/baseline_crosscheck.py

(its top-level modules are called ``networks`` and ``layers``). Its encoder calls
``torchvision.models.resnetXX(pretrained)`` positionally, which torchvision >= 0.13 no longer
accepts; the script builds the encoders with ``weights=None`` instead (random initialisation,
as monopp's baseline with ``model.pretrained=none``), which changes nothing in the networks.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from typing import Any

import torch
import torch.nn.functional as F

HOW_TO_INSTALL = (
    "the Monodepth2 code is not importable (modules 'networks' and 'layers'). It is not a "
    "monopp dependency (non-commercial licence). Get it with:\n"
    "  pip download monodepth2==1.0.0 --no-deps -d /tmp/md2 && "
    "unzip /tmp/md2/monodepth2-1.0.0-py3-none-any.whl -d /tmp/md2/pkg\n"
    "and run with PYTHONPATH=/tmp/md2/pkg"
)


def _import_monodepth2():
    try:
        import layers  # noqa: F401  (monodepth2's top-level module)
        import networks
        from networks import resnet_encoder
    except ImportError:
        return None
    if not hasattr(networks, "ResnetEncoder") or not hasattr(layers, "SSIM"):
        return None
    return networks, layers, resnet_encoder


class Monodepth2Step(torch.nn.Module):
    """Monodepth2's default training step (mono, separate ResNet pose) from its own modules."""

    def __init__(self, md2, height: int, width: int, batch: int, depth_layers=50, pose_layers=18):
        super().__init__()
        networks, layers, resnet_encoder = md2
        import torchvision.models as tv

        # torchvision >= 0.13: resnetXX(pretrained) positionally is an error; weights=None
        # is the same random initialisation
        originals = {n: getattr(tv, f"resnet{n}") for n in (18, 34, 50, 101, 152)}
        saved = dict(resnet_encoder.models.__dict__)
        try:
            for n, fn in originals.items():
                setattr(
                    resnet_encoder.models, f"resnet{n}", lambda _p=False, fn=fn: fn(weights=None)
                )
            self.encoder = networks.ResnetEncoder(depth_layers, False)
            self.pose_encoder = networks.ResnetEncoder(pose_layers, False, num_input_images=2)
        finally:
            for n in originals:
                setattr(resnet_encoder.models, f"resnet{n}", saved[f"resnet{n}"])
        self.decoder = networks.DepthDecoder(self.encoder.num_ch_enc, range(4))
        self.pose_decoder = networks.PoseDecoder(self.pose_encoder.num_ch_enc, 1, 2)
        self.backproject = layers.BackprojectDepth(batch, height, width)
        self.project = layers.Project3D(batch, height, width)
        self.ssim = layers.SSIM()
        self.layers = layers
        self.size = (height, width)

    def _pe(self, pred, target):
        l1 = (target - pred).abs().mean(1, keepdim=True)
        return 0.85 * self.ssim(pred, target).mean(1, keepdim=True) + 0.15 * l1

    def forward(self, frames: dict[int, torch.Tensor], K: torch.Tensor) -> torch.Tensor:
        """The loss of one batch: frames {0: target, -1, +1: sources} [B,3,H,W], K [B,4,4]."""
        L = self.layers
        inv_K = torch.linalg.inv(K)
        poses = {}
        for f in (-1, 1):
            pair = [frames[f], frames[0]] if f < 0 else [frames[0], frames[f]]
            axisangle, translation = self.pose_decoder([self.pose_encoder(torch.cat(pair, 1))])
            poses[f] = L.transformation_from_parameters(
                axisangle[:, 0], translation[:, 0], invert=f < 0
            )
        outputs = self.decoder(self.encoder(frames[0]))
        target = frames[0]
        total = target.new_zeros(())
        for s in range(4):
            disp = outputs[("disp", s)]
            full = F.interpolate(disp, self.size, mode="bilinear", align_corners=False)
            _, depth = L.disp_to_depth(full, 0.1, 100.0)
            reprojection = []
            for f in (-1, 1):
                points = self.backproject(depth, inv_K)
                grid = self.project(points, K, poses[f])
                warped = F.grid_sample(frames[f], grid, padding_mode="border", align_corners=True)
                reprojection.append(self._pe(warped, target))
            identity = [self._pe(frames[f], target) for f in (-1, 1)]
            identity = torch.cat(identity, 1)
            identity = identity + torch.randn_like(identity) * 1e-5
            combined = torch.cat([identity, torch.cat(reprojection, 1)], 1)
            loss = combined.min(1)[0].mean()
            image_s = F.interpolate(target, size=disp.shape[-2:], mode="area")
            norm_disp = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
            loss = loss + 1e-3 * L.get_smooth_loss(norm_disp, image_s) / 2**s
            total = total + loss / 4
        return total


def run(height, width, batch, rounds, depth_layers, pose_layers, md2) -> dict[str, Any]:
    """Both steps round-robin: seconds per round and the median ratio."""
    from monopp.perf.training import (
        make_runners,
        monopp_config,
        paired_ratio,
        synthetic_batch,
        time_round_robin,
    )

    cfg = monopp_config(height, width, depth_layers, depth_layers, pose_layers)
    data = synthetic_batch(height, width, batch)
    ours = make_runners(cfg, "cpu", ("baseline",))["baseline"]
    torch.manual_seed(0)
    theirs = Monodepth2Step(md2, height, width, batch, depth_layers, pose_layers)
    optimizer = torch.optim.Adam(theirs.parameters(), lr=cfg.optim.learning_rate)
    K4 = torch.eye(4).repeat(batch, 1, 1)
    K4[:, :3, :3] = data.intrinsics.K
    frames = {0: data.target, -1: data.sources[-1], 1: data.sources[1]}

    def their_step() -> None:
        theirs.train()
        optimizer.zero_grad(set_to_none=True)
        theirs(frames, K4).backward()
        optimizer.step()

    times = time_round_robin(
        {"monopp_baseline": lambda: ours.step(data), "monodepth2": their_step}, rounds
    )
    return {
        "height": height,
        "width": width,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "monopp_baseline_s": statistics.median(times["monopp_baseline"]),
        "monodepth2_s": statistics.median(times["monodepth2"]),
        "ratio_monodepth2_over_baseline": paired_ratio(
            times["monodepth2"], times["monopp_baseline"]
        ),
        "times": times,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Time the PyPI monodepth2 training step against monopp's baseline step."
    )
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds (after 1 untimed)")
    parser.add_argument("--depth-layers", type=int, default=50)
    parser.add_argument("--pose-layers", type=int, default=18)
    parser.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = parser.parse_args(argv)
    md2 = _import_monodepth2()
    if md2 is None:
        print(HOW_TO_INSTALL, file=sys.stderr)
        return 2
    result = run(
        args.height, args.width, args.batch, args.rounds, args.depth_layers, args.pose_layers, md2
    )
    r = result["ratio_monodepth2_over_baseline"]
    print(
        f"{args.width}x{args.height}, batch {args.batch}, {result['threads']} thread(s): "
        f"monodepth2 step {result['monodepth2_s']:.3f} s, monopp baseline step "
        f"{result['monopp_baseline_s']:.3f} s, ratio {r:.3f} "
        f"({'within' if abs(r - 1) <= 0.35 else 'NOT within'} 35 %)"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
