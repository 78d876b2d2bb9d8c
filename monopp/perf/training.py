"""Training-step timing: MonoPP's stages against a Monodepth2-style step, in one process.

The baseline (:class:`BaselineStep`) is what a Monodepth2 implementation trains, built from
monopp's own networks and losses: a ResNet-50 depth network with four decoder scales, each
upsampled to full resolution, a ResNet-18 pose network run once per source, and one
auto-masked minimum-reprojection loss (plus the usual edge-aware disparity smoothness).
The MonoPP steps are :class:`monopp.method.MonoPP` in stage 1 (warm-up: the teacher trains)
and stage 3 (distillation: the teacher frozen by :meth:`MonoPP.freeze_teacher`). Every step
is ``zero_grad``, forward, backward and an Adam update over the networks that train; the
three are timed round-robin, so a noisy machine slows them alike and their ratios hold.

Peak memory per step: on CUDA ``torch.cuda.max_memory_allocated`` over the step minus what
was allocated before it; on a CPU the same quantity replayed from the allocation events of
the PyTorch profiler (the tensors the step allocates beyond the parameters and optimiser
state, which are reported separately).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from monopp.batch import Batch, Sample, collate
from monopp.config import Config, StageConfig, load_config
from monopp.geometry import warp_with_depth
from monopp.losses import edge_aware_smoothness, mono_loss
from monopp.method import MonoPP
from monopp.networks import DepthDecoder, PoseNet, ResNetEncoder, disp_to_depth
from monopp.perf.flops import count_flops, overhead

__all__ = [
    "AMP_KINDS",
    "BaselineStep",
    "StepRunner",
    "benchmark_training",
    "make_runners",
    "monopp_config",
    "paired_ratio",
    "peak_step_memory",
    "step_flops",
    "synthetic_batch",
    "time_round_robin",
]

STEP_KINDS = ("baseline", "stage1", "stage3")
AMP_KINDS = ("stage1_amp", "stage3_amp")
"""The whole step under mixed precision (``train.precision = "bf16"``, as the trainer runs it):
the networks under bfloat16 autocast in channels-last memory, the planar-parallax geometry and
the losses in float32 (:meth:`monopp.method.MonoPP.forward`); stage 3 also with the frozen
teacher's weights cast to bfloat16 once (``model.frozen_teacher_precision = "bf16"``)."""
EXTRA_KINDS = ("stage3_bf16", *AMP_KINDS)
"""Measured on request: stage 3 with ``model.frozen_teacher_precision = "bf16"`` alone, and
the mixed-precision steps of :data:`AMP_KINDS`."""


def synthetic_batch(height: int, width: int, batch_size: int = 1, seed: int = 0) -> Batch:
    """A training batch of rendered synthetic triplets (sources -1 and +1, no jitter)."""
    from monopp.data.synthetic import make_scene

    samples = []
    for b in range(batch_size):
        scene = make_scene(width=width, height=height, num_frames=3, seed=seed + b)
        frames = torch.from_numpy(scene.images).permute(0, 3, 1, 2).float().contiguous()
        sources = {-1: frames[0], 1: frames[2]}
        samples.append(
            Sample(
                target=frames[1],
                sources=sources,
                target_aug=frames[1],
                sources_aug=sources,
                K=torch.as_tensor(scene.K).float(),
                camera_height=float(scene.height),
                normal=torch.as_tensor(scene.normals[1]).float(),
                name=f"scene{seed + b}",
            )
        )
    return collate(samples)


def monopp_config(
    height: int,
    width: int,
    mono_layers: int = 50,
    warp_layers: int = 50,
    pose_layers: int = 18,
) -> Config:
    """The config of the benchmarked MonoPP (the paper's networks, no pretrained download)."""
    return load_config(
        [],
        [
            f"data.height={height}",
            f"data.width={width}",
            f"model.mono_encoder_layers={mono_layers}",
            f"model.warp_encoder_layers={warp_layers}",
            f"model.pose_encoder_layers={pose_layers}",
            "model.pretrained=none",
        ],
    )


class BaselineStep(nn.Module):
    """A Monodepth2-style training step's networks and loss.

    Args:
        depth_layers: ResNet depth of the depth encoder (50 here, as the student).
        pose_layers: ResNet depth of the pose encoder (18).
        num_scales: decoder scales, each upsampled to full resolution for the loss.
        min_depth: depth at disparity 1 (metres).
        max_depth: depth at disparity 0 (metres).
        disp_smoothness: weight of the edge-aware disparity smoothness.
    """

    def __init__(
        self,
        depth_layers: int = 50,
        pose_layers: int = 18,
        num_scales: int = 4,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
        disp_smoothness: float = 1e-3,
    ):
        super().__init__()
        self.encoder = ResNetEncoder(depth_layers, "none")
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, tuple(range(num_scales)))
        self.pose_net = PoseNet(pose_layers, "none")
        self.min_depth, self.max_depth = min_depth, max_depth
        self.disp_smoothness = disp_smoothness

    def forward(self, batch: Batch) -> Tensor:
        """The loss of one batch (min reprojection over sources, auto-masked, all scales)."""
        target, K = batch.target, batch.intrinsics.K
        size = tuple(target.shape[-2:])
        poses = {o: self.pose_net(batch.target_aug, batch.sources_aug[o], o) for o in batch.offsets}
        disps = [d for d in self.decoder(self.encoder(batch.target_aug)) if d is not None]
        sources = [batch.sources[o] for o in batch.offsets]
        loss = target.new_zeros(())
        for s, disp in enumerate(disps):
            full = F.interpolate(disp, size=size, mode="bilinear", align_corners=False)
            depth = disp_to_depth(full, self.min_depth, self.max_depth)
            warped = [warp_with_depth(batch.sources[o], depth, poses[o], K)[0] for o in poses]
            reprojection, _ = mono_loss(target, warped, sources)
            image_s = F.interpolate(target, size=disp.shape[-2:], mode="area")
            smooth = edge_aware_smoothness(disp, image_s) / 2**s
            loss = loss + (reprojection + self.disp_smoothness * smooth) / len(disps)
        return loss


@dataclass
class StepRunner:
    """One kind of training step, ready to run.

    Attributes:
        name: "baseline", "stage1" or "stage3".
        module: the networks (train mode).
        optimizer: Adam over the parameters that train.
        loss: batch -> scalar loss (the forward pass).
    """

    name: str
    module: nn.Module
    optimizer: torch.optim.Optimizer
    loss: Callable[[Batch], Tensor]

    def step(self, batch: Batch) -> float:
        """zero_grad, forward, backward, Adam update; returns the loss."""
        self.module.train()
        self.optimizer.zero_grad(set_to_none=True)
        loss = self.loss(batch)
        loss.backward()
        self.optimizer.step()
        return float(loss.detach())

    def state_bytes(self) -> int:
        """Bytes of the parameters (frozen ones too) and of the optimiser state."""
        total = sum(p.numel() * p.element_size() for p in self.module.parameters())
        total += sum(b.numel() * b.element_size() for b in self.module.buffers())
        for state in self.optimizer.state.values():
            total += sum(v.numel() * v.element_size() for v in state.values() if torch.is_tensor(v))
        return total


def _monopp_loss(
    model: MonoPP, stage: StageConfig, autocast: torch.dtype | None = None
) -> Callable[[Batch], Tensor]:
    if autocast is None:
        return lambda batch: model(batch, stage).loss
    device_type = next(model.parameters()).device.type

    def loss(batch: Batch) -> Tensor:
        # what Trainer.train_step does under train.precision = "bf16"
        with torch.autocast(device_type, dtype=autocast):
            return model(batch, stage).loss

    return loss


def make_runners(
    cfg: Config,
    device: torch.device | str = "cpu",
    kinds=STEP_KINDS,
    seed: int = 0,
    amp_dtype: torch.dtype = torch.bfloat16,
    amp_channels_last: bool = True,
) -> dict[str, StepRunner]:
    """The baseline and the MonoPP stage-1 / stage-3 steps, each with its own networks.

    Args:
        cfg: MonoPP's config (its model and loss sections; the baseline uses its depth
            range, encoder depths and scale count).
        device: Where the networks live.
        kinds: Which of "baseline", "stage1", "stage3", "stage3_bf16" (stage 3 with the
            frozen teacher in bfloat16), "stage1_amp" and "stage3_amp" (the whole step under
            ``amp_dtype`` autocast, :data:`AMP_KINDS`) to build.
        seed: Initialisation seed (every kind starts from the same draw).
        amp_dtype: The autocast precision of the amp kinds (bfloat16; float16 on CUDA
            would also need the trainer's gradient scaler, not timed here).
        amp_channels_last: Whether the amp kinds' networks are channels-last.
    """
    m, lr = cfg.model, cfg.optim.learning_rate
    runners = {}
    for kind in kinds:
        torch.manual_seed(seed)
        if kind == "baseline":
            net = BaselineStep(
                m.mono_encoder_layers,
                m.pose_encoder_layers,
                m.num_scales,
                m.min_depth,
                m.max_depth,
                cfg.loss.disp_smoothness,
            ).to(device)
            params, loss = list(net.parameters()), net.forward
        elif kind in ("stage1", "stage3", "stage3_bf16", *AMP_KINDS):
            amp = kind in AMP_KINDS
            if kind == "stage3_bf16" or (kind == "stage3_amp" and amp_dtype == torch.bfloat16):
                net = MonoPP(_with_model(cfg, frozen_teacher_precision="bf16")).to(device)
            else:
                net = MonoPP(cfg).to(device)
            if amp and amp_channels_last:
                net = net.to(memory_format=torch.channels_last)
            if kind.startswith("stage1"):
                stage = cfg.schedule.warmup
                params = net.student_parameters() + net.teacher_parameters()
            else:
                stage = cfg.schedule.distill
                net.freeze_teacher()
                params = net.student_parameters()
            loss = _monopp_loss(net, stage, amp_dtype if amp else None)
        else:
            known = ", ".join(STEP_KINDS + EXTRA_KINDS)
            raise ValueError(f"unknown step kind {kind!r}; known: {known}")
        runners[kind] = StepRunner(kind, net, torch.optim.Adam(params, lr=lr), loss)
    return runners


def _with_model(cfg: Config, **changes: Any) -> Config:
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **changes))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def paired_ratio(numerators: list[float], denominators: list[float]) -> float:
    """The median over rounds of numerator / denominator timed in the same round.

    Two calls of one round run seconds apart, so a slow spell of a shared machine changes
    both; the per-round ratio cancels it where a ratio of two medians would not.
    """
    return statistics.median(n / d for n, d in zip(numerators, denominators, strict=True))


def time_round_robin(
    calls: dict[str, Callable[[], Any]],
    repeats: int,
    warmup: int = 1,
    device: torch.device | str = "cpu",
) -> dict[str, list[float]]:
    """Seconds per call of each function, the functions taking turns.

    Each round calls every function once, in order, so a slow spell of a shared machine
    slows all of them alike; ``warmup`` rounds are run first and not timed.

    Returns:
        name -> the ``repeats`` times in seconds.
    """
    device = torch.device(device)
    times: dict[str, list[float]] = {name: [] for name in calls}
    for round_ in range(warmup + repeats):
        for name, call in calls.items():
            _sync(device)
            start = time.perf_counter()
            call()
            _sync(device)
            if round_ >= warmup:
                times[name].append(time.perf_counter() - start)
    return times


@contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2 (the profiler's C++ start/stop lines) for a moment."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (e.g. captured): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _cpu_peak_bytes(call: Callable[[], Any]) -> int | None:
    """Peak bytes of the memory ``call`` allocated and had not yet freed (profiler events)."""
    from torch.profiler import ProfilerActivity, profile

    try:
        from torch._C._profiler import _EventType
    except ImportError:  # pragma: no cover - a torch without the event tree
        return None
    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        call()
    events: list[tuple[int, int, int]] = []
    pending = list(prof.profiler.kineto_results.experimental_event_tree())
    while pending:
        node = pending.pop()
        if node.tag == _EventType.Allocation:
            fields = node.extra_fields
            events.append((node.start_time_ns, fields.alloc_size, fields.ptr))
        pending.extend(node.children)
    # Frees of memory allocated before the call (the previous step's gradients, released by
    # zero_grad) are not the call's: only what it allocated itself counts, until freed.
    live = peak = 0
    mine: dict[int, int] = {}
    for _, size, ptr in sorted(events):
        if size > 0:
            mine[ptr] = size
            live += size
            peak = max(peak, live)
        elif ptr in mine:
            live -= mine.pop(ptr)
    return peak


def peak_step_memory(call: Callable[[], Any], device: torch.device | str = "cpu") -> int | None:
    """Peak bytes a call allocates on ``device`` beyond what was allocated before it.

    CUDA: ``torch.cuda.max_memory_allocated``; CPU: replayed from the profiler's allocation
    events (None where this torch does not expose them).
    """
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        call()
        torch.cuda.synchronize(device)
        return torch.cuda.max_memory_allocated(device) - before
    try:
        return _cpu_peak_bytes(call)
    except Exception:  # noqa: BLE001 - private profiler API: no number rather than a crash
        return None


def step_flops(runner: StepRunner, batch: Batch) -> int:
    """FLOPs of one step's forward and backward (convolutions and matrix products).

    Counted as the step runs (:func:`monopp.perf.flops.count_flops`, 2 per multiply-accumulate):
    a trained network costs its forward plus the gradient convolutions it computes (about 3x
    its forward), a frozen one run under no_grad its forward only (1x). Adam's update has no
    convolution or matrix product and is not counted.
    """
    runner.module.train()
    runner.optimizer.zero_grad(set_to_none=True)
    flops = count_flops(lambda: runner.loss(batch).backward())
    runner.optimizer.zero_grad(set_to_none=True)
    return flops


def benchmark_training(
    height: int,
    width: int,
    batch_size: int = 1,
    repeats: int = 3,
    warmup: int = 1,
    device: torch.device | str = "cpu",
    layers: tuple[int, int, int] = (50, 50, 18),
    memory: bool = True,
    kinds=STEP_KINDS,
    flops: bool = False,
    amp_channels_last: bool = True,
) -> dict[str, Any]:
    """Step time (median seconds) and peak memory of the baseline and MonoPP stages 1 and 3.

    Args:
        height: Image height.
        width: Image width.
        batch_size: Samples per step.
        repeats: Timed rounds (each runs every kind once).
        warmup: Untimed rounds first (allocations, Adam state, oneDNN primitives).
        device: Where to train.
        layers: ResNet depths of the student, the warping encoder and the pose net.
        memory: Also measure each kind's peak memory (one extra, untimed step each).
        kinds: The step kinds to run ("baseline" is needed for the ratios).
        flops: Also count each kind's forward + backward FLOPs (an untimed pass each), their
            ratios to the baseline (the ratio the step times would have if every FLOP cost
            the same) and each stage's overhead: its time ratio / its FLOP ratio (not for the
            amp kinds, whose FLOPs run at another precision's speed than the baseline's).
        amp_channels_last: Whether the amp kinds' networks are channels-last.

    Returns:
        {"height", "width", "batch_size", "repeats", "<kind>_step_s", "<kind>_times_s",
        "<stage>_ratio" (stage time / baseline time, the median of the rounds' ratios),
        "<kind>_peak_mib",
        "<kind>_state_mib", "<kind>_samples_per_s", "loss" (per kind, the last value),
        "<stage>_amp_speedup" (the float32 stage's time / the amp stage's, per round),
        "flops" ({"<kind>_gflop", "<stage>_ratio"}, with ``flops``), "<stage>_overhead"
        (``<stage>_ratio`` / ``flops["<stage>_ratio"]``, with ``flops``)}.
    """
    device = torch.device(device)
    cfg = monopp_config(height, width, *layers)
    batch = synthetic_batch(height, width, batch_size).to(device)
    runners = make_runners(cfg, device, kinds, amp_channels_last=amp_channels_last)
    losses: dict[str, float] = {}

    def call(runner: StepRunner) -> Callable[[], None]:
        def run() -> None:
            losses[runner.name] = runner.step(batch)

        return run

    times = time_round_robin(
        {name: call(r) for name, r in runners.items()}, repeats, warmup, device
    )
    out: dict[str, Any] = {
        "height": height,
        "width": width,
        "batch_size": batch_size,
        "repeats": repeats,
        "layers": {"mono": layers[0], "warp": layers[1], "pose": layers[2]},
    }
    for name, t in times.items():
        out[f"{name}_step_s"] = statistics.median(t)
        out[f"{name}_times_s"] = t
        out[f"{name}_samples_per_s"] = batch_size / statistics.median(t)
    if "baseline" in times:
        for name in times:
            if name != "baseline":
                out[f"{name}_ratio"] = paired_ratio(times[name], times["baseline"])
    for name in AMP_KINDS:
        fp32 = name.removesuffix("_amp")
        if name in times and fp32 in times:
            out[f"{name}_speedup"] = paired_ratio(times[fp32], times[name])
    for name, runner in runners.items():
        peak = peak_step_memory(call(runner), device) if memory else None
        out[f"{name}_peak_mib"] = None if peak is None else peak / 2**20
        out[f"{name}_state_mib"] = runner.state_bytes() / 2**20
    out["loss"] = losses
    if flops:
        counts = {name: step_flops(runner, batch) for name, runner in runners.items()}
        out["flops"] = {f"{name}_gflop": c / 1e9 for name, c in counts.items()}
        if counts.get("baseline"):
            out["flops"].update(
                {f"{n}_ratio": c / counts["baseline"] for n, c in counts.items() if n != "baseline"}
            )
            for name in counts:
                if name not in ("baseline", *AMP_KINDS) and f"{name}_ratio" in out:
                    out[f"{name}_overhead"] = overhead(
                        out[f"{name}_ratio"], out["flops"][f"{name}_ratio"]
                    )
    return out
