"""The training loop: stages, optimiser, checkpoints, logging, validation, multi-GPU.

Reads top to bottom: :meth:`Trainer.fit` walks the epochs, :meth:`Trainer.train_step` runs one
step of :class:`monopp.method.MonoPP`, :meth:`Trainer.save` / :meth:`Trainer.load` write and
restore everything needed to continue exactly.

Reproducibility: each sample's augmentation is seeded by (seed, epoch, index), independent of
worker count and batch order, and the sample order of an epoch is a pure function of (seed,
epoch). A checkpoint written after k batches of an epoch therefore resumes with batch k + 1
and the same losses as an uninterrupted run (on CPU with the same seed).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from monopp.batch import Batch, collate
from monopp.config import (
    Config,
    StageConfig,
    config_diff,
    config_from_dict,
    config_to_dict,
    dump_yaml,
)
from monopp.data.loader import EightBitImages
from monopp.deploy.paths import cpu_has_bf16
from monopp.evaluation.metrics import METRIC_NAMES, compute_depth_metrics
from monopp.method import TERM_NAMES, MonoPP
from monopp.networks.conv_grad import use_gemm_weight_grad
from monopp.schedule import stage_at
from monopp.utils.checkpoint import (
    link_or_copy,
    load_checkpoint,
    remove_stale_temporaries,
    save_checkpoint,
)
from monopp.utils.distributed import DistInfo, all_reduce_sum, any_rank
from monopp.utils.ema import WeightAverage
from monopp.utils.host_memory import keep_freed_memory
from monopp.utils.seed import (
    host_rng_state,
    item_seed,
    rng_state,
    seed_everything,
    seed_host,
    set_host_rng_state,
    set_rng_state,
)

__all__ = [
    "RESUMABLE_FIELDS",
    "SELECTION_STAGE",
    "Trainer",
    "TrainingError",
    "StepResult",
    "incompatible_fields",
]

VALIDATION_KEYS = (
    "mono",
    "homo",
    "mono_all",
    "mono_keep",
    *(f"metric/{k}" for k in METRIC_NAMES),
    *(f"median/{k}" for k in (*METRIC_NAMES, "ratio")),
    *(f"teacher/{k}" for k in ("coverage", "abs_rel", "ratio", "student_abs_rel")),
)
"""What :meth:`Trainer.validate` can report, in a fixed order (a value only where it had data).

``mono`` / ``homo``: the selection stage's L_mono (the mean over the auto-mask's pixels) and
L_homo. ``mono_all``: the mean over every pixel of min(best warped, best unwarped) error, the
photometric fit before the auto-mask (a better warp can only lower it, where the masked mean
also moves with which pixels the mask keeps); ``mono_keep``: the fraction the auto-mask keeps.

``teacher/*`` (a model with a teacher, data with GT): the depth M_static and L_consist read
(D_pp of the best-fitting pair): ``coverage`` the fraction of pixels that have one,
``abs_rel`` and ``ratio`` (median GT / median D_pp) on the GT pixels that have one, and
``student_abs_rel`` the student's metric AbsRel on those same pixels. Diagnosis only: never
a selection value."""

RESUMABLE_FIELDS = (
    "data.data_path",
    "data.splits_dir",
    "data.num_workers",
    "train.run_dir",
    "train.device",
    "train.max_steps",
    "train.log_every_steps",
    "train.image_log_every_steps",
    "train.checkpoint_every_steps",
    "train.val_every_epochs",
    "train.ddp_timeout_s",
    "train.max_nonfinite_steps",
    "train.collapse_steps",
    "train.stop_on_collapse",
    "train.keep_freed_memory",
)
"""Config fields that may differ between a checkpoint and the run that resumes it: where the
data and the run live, how long to train, how often to log and checkpoint. Any other
difference changes what is trained, and resuming refuses it."""


SELECTION_STAGE = StageConfig(train_teacher=False, mono=1.0, homo=1.0)
"""The stage validation runs the model with, in every epoch: L_mono without M_static plus
L_homo on the whole trapezoid prior (``loss.flat.trapezoid``), so the self-supervised
selection value means the same thing in every epoch: stage 1's own weights would leave L_homo
out, stage 3's would mask L_mono, and M_flat from the student's depth changes its pixels from
epoch to epoch (and is empty while the student has no road: L_homo 0, a spurious best)."""


class TrainingError(RuntimeError):
    """Training cannot go on (e.g. too many non-finite steps in a row)."""


def incompatible_fields(saved: Config, cfg: Config) -> list[str]:
    """The dotted config paths that forbid resuming a ``saved`` run with ``cfg``.

    Args:
        saved: The config stored in the checkpoint.
        cfg: The config of the run that wants to continue it.

    Returns:
        The sorted paths that differ, :data:`RESUMABLE_FIELDS` excepted.
    """
    return [d for d in config_diff(saved, cfg) if d not in RESUMABLE_FIELDS]


@dataclass
class StepResult:
    """Scalars of one step (images are logged separately)."""

    loss: float
    terms: dict[str, float]
    stage: str
    skipped: bool = False
    bad_terms: list[str] = field(default_factory=list)
    moving_fraction: float = 0.0
    # optim.hold_idle_teacher: the teacher's terms read no pixel, its networks were not stepped
    teacher_held: bool = False
    # where the scale stands (see scale_readings): the batch's median student depth in
    # metres, the pose net's forward speed and its translation length in metres per frame
    depth_median: float = math.nan
    speed: float = math.nan
    translation: float = math.nan
    # the fraction of the batch's images whose M_flat was the trapezoid prior
    # (loss.flat.prior_fallback: the student's road was too small); NaN without L_homo
    flat_prior: float = math.nan


SCALE_NAMES = ("depth_median", "speed", "translation")
"""The fields of :func:`scale_readings`, in its order (StepResult, train_log.jsonl, scale/*)."""
COLLAPSE_FACTOR = 1.1
"""A batch median depth under this times model.min_depth, or over model.max_depth divided by
it, counts as collapsed (near or far)."""


def scale_readings(out) -> Tensor:
    """Where a step's scale stands: [median depth, forward speed, translation length].

    The median of the student's depth over the batch in metres, and, over the batch and the
    source offsets, the mean forward speed and the mean translation length of the pose net in
    metres per frame. ``out.poses[o]`` is T_src_tgt: moving forwards, a source before the
    target (o < 0) sees the target's points further away (t_z = +speed), one after it
    closer, so the speed is ``-sign(o) t_z / |o|``; a negative speed is a pose net that
    drives backwards. From the scratch start these show a scale collapse before the losses
    do (README "Training", "Where the scale stands"). Speed and length are NaN without a pose.
    """
    median = out.depth.detach().float().median()
    if not out.poses:
        nan = torch.full_like(median, math.nan)
        return torch.stack([median, nan, nan])
    speeds, lengths = [], []
    for o, T in out.poses.items():
        t = T[:, :3, 3].detach().float()
        speeds.append(t[:, 2] * (-math.copysign(1.0, o) / abs(o)))
        lengths.append(t.norm(dim=1) / abs(o))
    return torch.stack([median, torch.cat(speeds).mean(), torch.cat(lengths).mean()])


class SeededItems(Dataset):
    """Wraps a dataset so that item (epoch, index) draws its randomness from its own seed.

    The global RNG states of the calling process are restored afterwards, so the wrapper
    changes nothing for the training loop when it runs in the main process.
    """

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset = dataset
        self.seed = seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]):
        epoch, index = key
        state = host_rng_state()  # host generators only: items never touch torch.cuda
        try:
            seed_host(item_seed(self.seed, epoch, index))
            return self.dataset[index]
        finally:
            set_host_rng_state(state)


class EpochSampler(Sampler):
    """Yields (epoch, index) keys: a seeded permutation per epoch, sharded over ranks.

    Args:
        size: dataset length.
        seed: run seed.
        shuffle: permute (training) or keep the order (validation).
        rank: this process's rank.
        world_size: number of processes; every rank gets the same number of items.
    """

    def __init__(
        self, size: int, seed: int, shuffle: bool = True, rank: int = 0, world_size: int = 1
    ):
        self.size, self.seed, self.shuffle = size, seed, shuffle
        self.rank, self.world_size = rank, world_size
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        """Select the epoch and how many of this rank's items to skip (resuming mid-epoch)."""
        self.epoch, self.skip = epoch, skip

    def _indices(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(item_seed(self.seed, self.epoch, -1))
            order = torch.randperm(self.size, generator=g).tolist()
        else:
            order = list(range(self.size))
        per_rank = math.ceil(self.size / self.world_size)
        order = (order * (1 + self.world_size))[: per_rank * self.world_size]  # pad evenly
        return order[self.rank :: self.world_size]

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for index in self._indices()[self.skip :]:
            yield (self.epoch, index)

    def __len__(self) -> int:
        return max(0, math.ceil(self.size / self.world_size) - self.skip)


def _resolve_device(name: str) -> torch.device:
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise TrainingError("train.device = 'cuda' but no CUDA device is available")
        return torch.device("cuda")
    return torch.device("cpu")


def resolve_precision(precision: str, device: torch.device) -> str:
    """The autocast precision a run uses: ``train.precision``, with "auto" decided here.

    "auto" is bf16 where ``device`` computes bfloat16 natively (a CUDA GPU that supports it;
    a CPU with AVX512-BF16 or AMX, :func:`monopp.deploy.paths.cpu_has_bf16`) and fp32
    elsewhere: without bf16 units oneDNN emulates it, several times slower than float32.
    """
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_bf16() else "fp32"


class Trainer:
    """Trains MonoPP on a dataset of :class:`monopp.batch.Sample`.

    Args:
        cfg: the resolved config.
        train_set: training dataset (indexable, yields Samples).
        val_set: optional validation dataset (Samples with sources; depth_gt when available).
        run_dir: where config.yaml, checkpoints/, TensorBoard events and train_log.jsonl go
            (None: nothing is written; for tests).
        dist: the process's place in a torchrun job.
    """

    def __init__(
        self,
        cfg: Config,
        train_set: Dataset,
        val_set: Dataset | None = None,
        run_dir: str | Path | None = None,
        dist: DistInfo | None = None,
    ):
        self.cfg = cfg
        self.dist = dist or DistInfo()
        if cfg.train.keep_freed_memory:  # process-wide; before the loader's workers fork
            keep_freed_memory()
        self.device = _resolve_device(cfg.train.device)
        if self.device.type == "cuda":  # one input size for the whole run: tune conv kernels once
            torch.backends.cudnn.benchmark = True
        if self.dist.enabled and self.device.type == "cuda":
            self.device = torch.device("cuda", self.dist.local_rank)
        # the precision this run trains in ("auto" resolved for this device)
        self.precision = resolve_precision(cfg.train.precision, self.device)
        seed_everything(cfg.train.seed)
        self.model = MonoPP(cfg).to(self.device)
        if cfg.train.conv_weight_grad == "gemm":  # the state dict is unchanged
            use_gemm_weight_grad(self.model)
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        if self.dist.enabled and cfg.train.sync_batchnorm and self.device.type == "cuda":
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        # the shadow average of the shipped networks (optim.ema_decay; None = off)
        decay = cfg.optim.ema_decay
        self.ema = WeightAverage(self.model, decay) if decay > 0 else None
        self.train_set, self.val_set = train_set, val_set
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.epoch = 0  # the epoch being trained (0-based)
        self.epoch_step = 0  # batches of this rank done in the current epoch
        self.step = 0  # optimiser steps done in total
        self.stage_name = ""
        self.nonfinite_in_a_row = 0
        # optimiser steps in a row with the depth at its minimum (train.collapse_steps)
        self.collapsed_in_a_row = 0
        self.best_score = math.inf
        # {"criterion", "uses_ground_truth", "epoch", "value"} of best.pt (None: none yet)
        self.selection: dict[str, Any] | None = None
        # lines this run has written to train_log.jsonl / epochs.jsonl (what a resume keeps)
        self.log_lines = {"train_log.jsonl": 0, "epochs.jsonl": 0}
        self.optimizer = self._make_optimizer()
        fp16 = self.precision == "fp16" and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=fp16)
        self.ddp = self._wrap()
        self._writer = None
        self._train_loader: DataLoader | None = None
        self._log_file = None
        self.sampler = EpochSampler(
            len(train_set), cfg.train.seed, True, self.dist.rank, self.dist.world_size
        )

    # ------------------------------------------------------------------ construction
    def _trainable(self) -> list[torch.nn.Parameter]:
        params = self.model.student_parameters()
        if not self.model.teacher_frozen:
            params += self.model.teacher_parameters()
        return [p for p in params if p.requires_grad]

    def _make_optimizer(self) -> torch.optim.Optimizer:
        """Adam over the trainable parameters: the networks, then the road angles (if any).

        Each group carries its ``lr_factor``; its rate is ``_lr_at(epoch) * lr_factor``
        (times the warm-up's ramp while ``self.step < optim.warmup_steps``).
        """
        o = self.cfg.optim
        params = self._trainable()
        road = {id(p) for p in self.model.road_parameters()}
        groups = [{"params": [p for p in params if id(p) not in road], "lr_factor": 1.0}]
        angles = [p for p in params if id(p) in road]
        if angles:
            groups.append({"params": angles, "lr_factor": o.road_angle_lr_factor})
        optimizer = torch.optim.Adam(groups, weight_decay=o.weight_decay)
        self._set_lr(self.epoch, optimizer)
        return optimizer

    def _set_lr(self, epoch: int, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Every group's learning rate for the next step (the schedule times its factor)."""
        base = self._lr_at(epoch) * self._warmup_factor()
        for group in (optimizer or self.optimizer).param_groups:
            group["lr"] = base * group.get("lr_factor", 1.0)

    def _warmup_factor(self) -> float:
        """The ramp of ``optim.warmup_steps`` for the step about to be taken (1 after it)."""
        n = self.cfg.optim.warmup_steps
        return min(1.0, (self.step + 1) / n) if n else 1.0

    def _lr_at(self, epoch: int) -> float:
        o = self.cfg.optim
        return o.learning_rate * o.lr_gamma ** sum(epoch >= m for m in o.lr_milestones)

    def _holds_teacher(self, stage: StageConfig) -> bool:
        """Whether a step of ``stage`` without a pixel for L_res / L_pp leaves the teacher be.

        ``optim.hold_idle_teacher``, a teacher that trains, and a stage that weights L_res or
        L_pp (otherwise nothing but the flow smoothness trains it, and that on every step).
        """
        return (
            self.cfg.optim.hold_idle_teacher
            and self.model.has_teacher
            and not self.model.teacher_frozen
            and (stage.res > 0 or stage.pp > 0)
        )

    def _unused_parameters(self, stage: StageConfig) -> bool:
        """Whether some trainable parameter gets no gradient in ``stage``.

        Only a teacher that trains but that no term reaches: L_res and L_pp read its flow,
        and so does the flow smoothness (on every scale) whenever the teacher runs; L_consist
        and M_static read it detached. The student and the pose net are used in every stage.
        """
        if not self.model.has_teacher or self.model.teacher_frozen:
            return False
        return not (stage.res > 0 or stage.pp > 0 or self.cfg.loss.flow_smoothness > 0)

    def _wrap(self):
        if not self.dist.enabled:
            return self.model
        from torch.nn.parallel import DistributedDataParallel

        _, stage = stage_at(self.cfg.schedule, min(self.epoch, self._last_epoch()))
        ids = [self.device.index] if self.device.type == "cuda" else None
        # find_unused_parameters costs a graph traversal every step: only where it is needed
        return DistributedDataParallel(
            self.model, device_ids=ids, find_unused_parameters=self._unused_parameters(stage)
        )

    def _last_epoch(self) -> int:
        return max(self.cfg.schedule.total_epochs - 1, 0)

    @property
    def main(self) -> bool:
        """Whether this process writes logs and checkpoints."""
        return self.dist.is_main and self.run_dir is not None

    # ------------------------------------------------------------------ stages
    def _enter_stage(self, epoch: int) -> None:
        name, stage = stage_at(self.cfg.schedule, epoch)
        if name == self.stage_name:
            return
        self.stage_name = name
        if not stage.train_teacher and self.model.has_teacher and not self.model.teacher_frozen:
            self.model.freeze_teacher()
            old = self.optimizer
            self.optimizer = self._make_optimizer()  # over the networks that still train
            if self.cfg.optim.keep_state_at_freeze:
                for group in self.optimizer.param_groups:
                    for p in group["params"]:
                        if p in old.state:
                            self.optimizer.state[p] = old.state[p]
            self._print(
                f"epoch {epoch}: entering stage '{name}', teacher frozen, optimiser rebuilt"
            )
        else:
            self._print(f"epoch {epoch}: entering stage '{name}'")
        self.ddp = self._wrap()  # which parameters the stage uses may have changed

    @property
    def channels_last(self) -> bool:
        """Whether the networks run in channels-last memory (``train.memory_format``)."""
        fmt = self.cfg.train.memory_format
        if fmt == "auto":
            return self.precision != "fp32"
        return fmt == "channels_last"

    # ------------------------------------------------------------------ one step
    def _autocast(self):
        precision = self.precision
        if precision == "fp32":
            return torch.autocast(self.device.type, enabled=False)
        if precision == "fp16" and self.device.type != "cuda":
            raise TrainingError("train.precision = 'fp16' needs CUDA; use 'bf16' on CPU")
        dtype = torch.bfloat16 if precision == "bf16" else torch.float16
        return torch.autocast(self.device.type, dtype=dtype)

    def train_step(self, batch: Batch) -> StepResult:
        """One optimisation step on ``batch`` (skipped, and named, when anything is non-finite).

        Two host synchronisations a step: one read of the loss and terms (with the decision
        to skip, taken by all ranks together, before any backward), one of the gradient norm
        (fp32/bf16; with fp16 the gradient scaler decides).
        """
        _, stage = stage_at(self.cfg.schedule, self.epoch)
        batch = batch.to(self.device, non_blocking=True).images_as_float()
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        with self._autocast():
            out = self.ddp(batch, stage)
        weighted = [i for i, k in enumerate(TERM_NAMES) if out.weights[k] > 0]
        values = torch.stack(
            [out.loss.detach().float(), *(out.terms[k].detach().float() for k in TERM_NAMES)]
        )
        local_bad = ~torch.isfinite(values[[0, *(1 + i for i in weighted)]]).all()
        # one decision for all ranks: a rank that skips backward alone would leave the
        # others waiting in the gradient all-reduce
        extra = [
            torch.as_tensor(out.flat_prior, dtype=torch.float32, device=values.device),
            torch.as_tensor(out.moving_fraction, dtype=torch.float32, device=values.device),
        ]
        # the same all-reduce tells every rank whether any rank's teacher terms read a pixel
        support = torch.as_tensor(out.teacher_pixels, dtype=torch.float32, device=values.device)
        readings = scale_readings(out)
        # and whether any rank's depth is between the collapse lines (train.collapse_steps)
        m = self.cfg.model
        alive = (readings[0] > COLLAPSE_FACTOR * m.min_depth) & (
            readings[0] < m.max_depth / COLLAPSE_FACTOR
        )
        flags = torch.stack([local_bad.float(), support.gt(0).float(), alive.float()])
        extra.extend(any_rank(flags).float())
        # read with the terms (no extra host synchronisation)
        host = torch.cat([values, readings, torch.stack(extra)]).cpu()
        n = len(TERM_NAMES)
        loss, terms = float(host[0]), dict(zip(TERM_NAMES, host[1 : 1 + n].tolist(), strict=True))
        scale = dict(zip(SCALE_NAMES, host[1 + n : 4 + n].tolist(), strict=True))
        flat_prior = float(host[-5])
        moving_fraction = float(host[-4])
        collapsed = not host[-1] > 0
        teacher_held = self._holds_teacher(stage) and not host[-2] > 0
        bad: list[str] = []
        if host[-3] > 0:
            bad = [TERM_NAMES[i] for i in weighted if not math.isfinite(host[1 + i])]
            if not bad:
                bad = ["loss"] if not math.isfinite(loss) else ["another rank's terms"]
        else:
            params = self._trainable()
            self.scaler.scale(out.loss).backward()
            self.scaler.unscale_(self.optimizer)
            if teacher_held:  # no pixel for its terms: Adam skips parameters without a grad
                for p in self.model.teacher_parameters():
                    p.grad = None
            # the norm before clipping (max_norm inf multiplies by 1): one fused reduction
            clip = self.cfg.optim.grad_clip if self.cfg.optim.grad_clip > 0 else math.inf
            norm = torch.nn.utils.clip_grad_norm_(params, clip)
            # With fp16 the gradient scaler itself skips steps whose scaled gradients
            # overflow (it then lowers the scale): that is calibration, not a failure.
            # Gradients are all-reduced, so every rank sees the same norm.
            if not self.scaler.is_enabled() and not math.isfinite(float(norm)):
                bad = ["gradients"]
        if bad:
            self.optimizer.zero_grad(set_to_none=True)
            self.nonfinite_in_a_row += 1
            warnings.warn(
                f"step {self.step}: non-finite {', '.join(bad)} in batch {batch.names[:4]}; "
                f"step skipped ({self.nonfinite_in_a_row} in a row)",
                RuntimeWarning,
                stacklevel=2,
            )
            if self.nonfinite_in_a_row >= self.cfg.train.max_nonfinite_steps:
                raise TrainingError(
                    f"{self.nonfinite_in_a_row} steps in a row had non-finite values "
                    f"({', '.join(bad)}); stopping (train.max_nonfinite_steps)"
                )
            return StepResult(
                float("nan"),
                terms,
                self.stage_name,
                True,
                bad,
                moving_fraction,
                teacher_held,
                flat_prior=flat_prior,
                **scale,
            )
        self.nonfinite_in_a_row = 0
        if self.step < self.cfg.optim.warmup_steps:  # the ramp changes the rate every step
            self._set_lr(self.epoch)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if self.ema is not None:
            self.ema.update()
        self.step += 1
        self._last_maps = (batch, out) if self._wants_images() else None
        self._count_collapse(collapsed, scale["depth_median"])
        return StepResult(
            loss,
            terms,
            self.stage_name,
            False,
            [],
            moving_fraction,
            teacher_held,
            flat_prior=flat_prior,
            **scale,
        )

    def _count_collapse(self, collapsed: bool, median: float) -> None:
        """Counts the steps in a row with the depth at its minimum or maximum (collapse_steps).

        Warns once when the count reaches the limit, or stops (train.stop_on_collapse).
        Every rank takes the same decision: the flag it counts is all-reduced.
        """
        limit = self.cfg.train.collapse_steps
        self.collapsed_in_a_row = self.collapsed_in_a_row + 1 if collapsed else 0
        if limit == 0 or self.collapsed_in_a_row != limit:
            return
        m = self.cfg.model
        if median > math.sqrt(m.min_depth * m.max_depth):  # nearer the maximum: far
            where = (
                f"within {COLLAPSE_FACTOR - 1:.0%} of model.max_depth {m.max_depth} m for "
                f"{limit} steps in a row, where the disparity head has saturated and the run "
                "does not recover; from a scratch start without a metric anchor this is a "
                "pose net that ran too long (the step log's speed)"
            )
        else:
            where = (
                f"within {COLLAPSE_FACTOR - 1:.0%} of model.min_depth {m.min_depth} m for "
                f"{limit} steps in a row, where no loss has a gradient and the run does not "
                "recover; from a scratch start this is a pose net that began too short or "
                "backwards (the step log's speed)"
            )
        text = (
            f"step {self.step}: the student's depth has collapsed: the batch median depth "
            f"{median:.3f} m has been {where}: try another train.seed or model.initial_speed "
            '(README "When the depth collapses")'
        )
        if self.cfg.train.stop_on_collapse:
            raise TrainingError(f"{text}; stopping (train.stop_on_collapse)")
        warnings.warn(text, RuntimeWarning, stacklevel=3)

    # ------------------------------------------------------------------ the loop
    def _loader(self, dataset: Dataset, sampler: Sampler) -> DataLoader:
        workers = self.cfg.data.num_workers
        return DataLoader(
            # 8-bit frames travel as uint8 (exact, a quarter of the bytes; EightBitImages)
            SeededItems(EightBitImages(dataset), self.cfg.train.seed),
            batch_size=self.cfg.optim.batch_size,
            sampler=sampler,
            num_workers=workers,
            collate_fn=collate,
            pin_memory=self.device.type == "cuda",
            drop_last=True,
            persistent_workers=workers > 0,  # the sampler (main process) carries the epoch
        )

    def fit(self) -> dict[str, Any]:
        """Train to the end of the schedule (or ``train.max_steps``); returns the last summary."""
        cfg = self.cfg
        if len(self.train_set) < cfg.optim.batch_size * self.dist.world_size:
            raise TrainingError(
                f"the training set has {len(self.train_set)} samples, fewer than one batch "
                f"(optim.batch_size = {cfg.optim.batch_size} x {self.dist.world_size} processes)"
            )
        if self.main:
            self._open_logs()
            if cfg.train.precision == "auto":
                does = "computes" if self.precision == "bf16" else "does not compute"
                self._print(
                    f"train.precision auto: {self.precision} (the {self.device.type} {does} "
                    f"bfloat16 natively), "
                    f"{'channels-last' if self.channels_last else 'contiguous'} memory"
                )
            every = cfg.train.val_every_epochs
            if self.val_set is None or not every:
                self._print("no validation (no val split, or train.val_every_epochs 0): no best.pt")
            else:
                self._print(self._describe_selection())
        try:
            return self._epochs()
        finally:  # on an error too: the TensorBoard events and the log reach the disk
            if self.main:
                self._close_logs()

    def _epochs(self) -> dict[str, Any]:
        """The epochs left in the schedule; returns the last epoch's summary."""
        cfg = self.cfg
        total = cfg.schedule.total_epochs
        summary: dict[str, Any] = {}
        while self.epoch < total:
            if cfg.train.max_steps and self.step >= cfg.train.max_steps:
                break  # resumed at the step limit: nothing left to do
            self._enter_stage(self.epoch)
            self._set_lr(self.epoch)
            self.sampler.set_epoch(self.epoch, skip=self.epoch_step * cfg.optim.batch_size)
            if self._train_loader is None:
                self._train_loader = self._loader(self.train_set, self.sampler)
            loader = self._train_loader
            start = time.time()
            sums, count, stopped_early = self._train_epoch(loader)
            finished_epoch = not stopped_early
            means = {k: v / max(count, 1) for k, v in sums.items()}
            summary = {"epoch": self.epoch, "stage": self.stage_name, "steps": self.step, **means}
            summary["seconds"] = round(time.time() - start, 2)
            if finished_epoch:
                every = cfg.train.val_every_epochs
                if every and self.val_set is not None and (self.epoch + 1) % every == 0:
                    summary["val"] = self.validate()
                self.epoch += 1
                self.epoch_step = 0
            if self.main:
                self._epoch_end(summary)
            if cfg.train.max_steps and self.step >= cfg.train.max_steps:
                break
        return summary

    def _train_epoch(self, loader: DataLoader) -> tuple[dict[str, float], int, bool]:
        """Train on the batches left in this epoch.

        Returns:
            (sums of the loss and terms over the steps taken, steps taken, stopped at
            ``train.max_steps`` before the end of the epoch).
        """
        cfg = self.cfg
        sums: dict[str, float] = {}
        count = 0
        # closed on an error too (with leave=False that erases it): no bar above the message
        with tqdm(
            loader,
            desc=f"epoch {self.epoch} [{self.stage_name}]",
            disable=not self.dist.is_main,
            leave=False,
            dynamic_ncols=True,
        ) as bar:
            for batch in bar:
                result = self.train_step(batch)
                self.epoch_step += 1
                if not result.skipped:
                    count += 1
                    for k, v in {"loss": result.loss, **result.terms}.items():
                        sums[k] = sums.get(k, 0.0) + v
                    bar.set_postfix(loss=f"{result.loss:.4f}")
                self._log_step(result)
                every = cfg.train.checkpoint_every_steps
                if self.main and every and self.step % every == 0:
                    self.save(self.run_dir / "checkpoints" / "last.pt")
                if cfg.train.max_steps and self.step >= cfg.train.max_steps:
                    batches = len(loader) + self.sampler.skip // cfg.optim.batch_size
                    return sums, count, self.epoch_step < batches
        return sums, count, False

    # ------------------------------------------------------------------ validation
    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Validation L_mono and L_homo (:data:`SELECTION_STAGE`), depth metrics where GT exists.

        Every value is a mean over this job's validation samples. The reduction is one
        fixed-length (sum, count) tensor per key on the training device, all-reduced on every
        rank, also on a rank whose share of the data has no sources or no GT (or no sample):
        the ranks call the same collectives and get the same result. With
        ``optim.ema_decay`` the student and the pose net run with the weight average (what
        best.pt and evaluation ship), the trained weights coming back after.
        """
        assert self.val_set is not None
        with self.ema.swapped_in() if self.ema is not None else contextlib.nullcontext():
            return self._validate()

    def _validate(self) -> dict[str, float]:
        self.model.eval()
        sampler = EpochSampler(
            len(self.val_set), self.cfg.train.seed, False, self.dist.rank, self.dist.world_size
        )
        loader = DataLoader(
            SeededItems(self.val_set, self.cfg.train.seed),
            batch_size=self.cfg.optim.batch_size,
            sampler=sampler,
            num_workers=0,
            collate_fn=collate,
        )
        keys = VALIDATION_KEYS
        sums = np.zeros((len(keys), 2), dtype=np.float64)  # (sum, count) per key
        index = {k: i for i, k in enumerate(keys)}
        for batch in loader:
            batch = batch.to(self.device)
            n = batch.target.shape[0]
            teacher = None
            if batch.sources:
                measure = self.model.has_teacher and batch.depth_gt is not None
                out = self.model(batch, SELECTION_STAGE, teacher_depth=measure, homo_on_prior=True)
                for name in ("mono", "homo"):
                    sums[index[name]] += (float(out.terms[name]) * n, n)
                sums[index["mono_all"]] += (float(out.maps["mono_all"].mean()) * n, n)
                sums[index["mono_keep"]] += (float(out.maps["auto_mask"].float().mean()) * n, n)
                depth, teacher = out.depth, out.maps.get("teacher_depth")
            else:
                depth = self.model.predict_depth(batch.target_aug)[0]
            if batch.depth_gt is None:
                continue
            for i, (gt_i, depth_i) in enumerate(zip(batch.depth_gt, depth, strict=True)):
                pred_i = F.interpolate(
                    depth_i[None], size=gt_i.shape[-2:], mode="bilinear", align_corners=False
                )[0]
                valid = (gt_i > 1e-3) & (gt_i < 80)
                if valid.sum() < 10:
                    continue
                g, p = gt_i[valid].cpu().numpy(), pred_i[valid].cpu().numpy()
                for kind, median in (("metric", False), ("median", True)):
                    for k, v in compute_depth_metrics(g, p, median).items():
                        sums[index[f"{kind}/{k}"]] += (v, 1)
                if teacher is not None:
                    self._teacher_metrics(sums, index, teacher[i], gt_i, pred_i, valid)
        self.model.train()
        total = all_reduce_sum(torch.as_tensor(sums, device=self.device)).cpu().numpy()
        return {k: float(s / c) for k, (s, c) in zip(keys, total, strict=True) if c > 0}

    @staticmethod
    def _teacher_metrics(sums, index, teacher_i, gt_i, pred_i, valid) -> None:
        """Add one image's teacher-depth diagnosis (:data:`VALIDATION_KEYS` ``teacher/*``)."""
        sums[index["teacher/coverage"]] += (float((teacher_i > 0).float().mean()), 1)
        # nearest: 0 (no teacher depth) must not blend into its neighbours
        d_pp = F.interpolate(teacher_i[None], size=gt_i.shape[-2:], mode="nearest")[0]
        both = valid & (d_pp > 0)
        if both.sum() < 10:
            return
        g, t, p = (x[both].cpu().numpy() for x in (gt_i, d_pp, pred_i))
        sums[index["teacher/abs_rel"]] += (compute_depth_metrics(g, t, False)["abs_rel"], 1)
        sums[index["teacher/ratio"]] += (float(np.median(g) / np.median(t)), 1)
        student = compute_depth_metrics(g, p, False)["abs_rel"]
        sums[index["teacher/student_abs_rel"]] += (student, 1)

    def _road_normal_record(self, epoch: int) -> dict[str, Any] | None:
        """The learned road normal (model.road_normal learned), for the log and the run folder.

        ``pitch_deg`` / ``roll_deg`` apply the learned correction to the camera the data gave
        (``base_deg``: the pitch and roll of the last training batch's camera files, or
        data.camera_pitch_deg / camera_roll_deg for those without their own);
        ``correction_deg`` is the correction itself.
        """
        d = self.cfg.data
        plane = self.model.road_plane_deg()
        if plane is not None:
            return {"epoch": epoch, "pitch_deg": plane[0], "roll_deg": plane[1],
                    "source": "road plane of the predicted depth"}  # fmt: skip
        motion = self.model.road_pitch_deg()
        if motion is not None:
            base = self.model.road_base_deg() or (d.camera_pitch_deg, d.camera_roll_deg)
            roll = self.model.road_roll_deg() or 0.0
            return {"epoch": epoch, "pitch_deg": motion, "roll_deg": base[1] + roll,
                    "correction_deg": {"roll": roll},
                    "base_deg": {"pitch": base[0], "roll": base[1]},
                    "source": "direction of travel (pitch), L_homo (roll)"}  # fmt: skip
        correction = self.model.road_correction_deg()
        if correction is None:
            return None
        base = self.model.road_base_deg() or (d.camera_pitch_deg, d.camera_roll_deg)
        return {
            "epoch": epoch,
            "pitch_deg": base[0] + correction[0],
            "roll_deg": base[1] + correction[1],
            "correction_deg": {"pitch": correction[0], "roll": correction[1]},
            "base_deg": {"pitch": base[0], "roll": base[1]},
        }

    # ------------------------------------------------------------------ model selection
    def _selection_value(self, val: dict[str, float]) -> float | None:
        """The value best.pt minimises (None: this validation did not give it)."""
        if self.cfg.train.select_best == "val_abs_rel":
            return val.get("metric/abs_rel")
        if "mono" not in val:
            return None
        return val["mono"] + val["homo"]

    def _describe_selection(self) -> str:
        if self.cfg.train.select_best == "val_abs_rel":
            return "best.pt: the lowest validation metric AbsRel (uses ground truth)"
        return "best.pt: the lowest validation L_mono + L_homo (self-supervised, no ground truth)"

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly."""
        return {
            "config": config_to_dict(self.cfg),
            "model": self.model.state_dict(),
            "teacher_frozen": self.model.teacher_frozen,
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict(),
            # the weight average (optim.ema_decay): what evaluation reads, None when off
            "ema": self.ema.state_dict() if self.ema is not None else None,
            "epoch": self.epoch,
            "epoch_step": self.epoch_step,
            "step": self.step,
            "stage": self.stage_name,
            "best_score": self.best_score,
            "selection": self.selection,
            "nonfinite_in_a_row": self.nonfinite_in_a_row,
            "collapsed_in_a_row": self.collapsed_in_a_row,
            "log_lines": dict(self.log_lines),
            "rng": rng_state(self.device),  # host generators + this device's CUDA state
            "camera": self._training_camera(),  # what monopp.infer assumes without intrinsics
        }

    def _training_camera(self) -> dict[str, Any] | None:
        """The training set's one camera (:func:`monopp.deploy.camera.training_camera`), cached.

        K at the training size, the recorded frame size, camera height, pitch and roll of a
        ``folder`` training set's camera file; None for the other datasets.
        """
        if not hasattr(self, "_camera"):
            from monopp.deploy.camera import training_camera

            self._camera = training_camera(self.train_set)
        return self._camera

    def save(self, path: str | Path) -> Path:
        """Write a checkpoint atomically."""
        return save_checkpoint(self.state(), path)

    def load(
        self, path: str | Path, check_config: bool = True, state: dict[str, Any] | None = None
    ) -> None:
        """Restore a checkpoint written by :meth:`save` (to continue training exactly).

        Args:
            path: The checkpoint file.
            check_config: Refuse a checkpoint whose config differs from this run's in more
                than :data:`RESUMABLE_FIELDS`.
            state: The checkpoint's content when the caller has already read ``path``.

        Raises:
            TrainingError: when the checkpoint's config differs from this run's, naming the
                fields (``check_config``).
        """
        if state is None:
            state = load_checkpoint(path, map_location=self.device)
        saved = config_from_dict(state["config"])
        if check_config:
            diff = incompatible_fields(saved, self.cfg)
            if diff:
                raise TrainingError(
                    f"checkpoint '{path}' was trained with a different config: {', '.join(diff)}"
                )
        if state["teacher_frozen"] and not self.model.teacher_frozen:
            self.model.freeze_teacher()
        self.model.load_state_dict(state["model"])
        self.optimizer = self._make_optimizer()
        try:
            self.optimizer.load_state_dict(state["optimizer"])
        except ValueError as err:  # e.g. a checkpoint from before the road angles' own group
            raise TrainingError(
                f"checkpoint '{path}': its optimiser state does not fit this run's parameter "
                f"groups ({len(self.optimizer.param_groups)}: the networks"
                f"{', the road angles' if len(self.optimizer.param_groups) > 1 else ''}): {err}"
            ) from err
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        if self.ema is not None:
            if state.get("ema"):
                self.ema.load_state_dict(state["ema"])
            else:  # a checkpoint without an average: it starts from the loaded weights
                self.ema = WeightAverage(self.model, self.cfg.optim.ema_decay)
        self.ddp = self._wrap()
        self.epoch, self.epoch_step, self.step = state["epoch"], state["epoch_step"], state["step"]
        self.stage_name = state["stage"]
        self.best_score = state["best_score"]
        self.selection = state.get("selection")
        self.nonfinite_in_a_row = state["nonfinite_in_a_row"]
        self.collapsed_in_a_row = state.get("collapsed_in_a_row", 0)  # older checkpoints: 0
        # None = unknown (a checkpoint from before these counts): keep the logs as they are
        self.log_lines = dict(state.get("log_lines") or dict.fromkeys(self.log_lines))
        set_rng_state(state["rng"], self.device)  # CPU copies: a CUDA map_location is fine

    # ------------------------------------------------------------------ logging
    def _print(self, text: str) -> None:
        if self.dist.is_main:
            tqdm.write(text)

    def _wants_images(self) -> bool:
        every = self.cfg.train.image_log_every_steps
        return self.main and every > 0 and self.step % every == 0

    def _open_logs(self) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.yaml").write_text(dump_yaml(self.cfg))
        # A kill inside a checkpoint write leaves its partial temporary file: clear it.
        remove_stale_temporaries(self.run_dir / "checkpoints")
        # Resuming: drop what was logged after the checkpoint (those steps are redone).
        for name, keep in self.log_lines.items():
            self.log_lines[name] = _truncate_lines(self.run_dir / name, keep)
        self._writer = SummaryWriter(
            str(self.run_dir / "tensorboard"), purge_step=self.step or None
        )
        self._log_file = open(self.run_dir / "train_log.jsonl", "a")  # noqa: SIM115 - kept open for the run

    def _close_logs(self) -> None:
        if self._writer is not None:
            self._writer.close()
        if self._log_file is not None:
            self._log_file.close()
        self._writer = self._log_file = None

    def _log_step(self, result: StepResult) -> None:
        if not self.main or self._writer is None:
            return
        if result.skipped or self.step % self.cfg.train.log_every_steps == 0:
            lr = self.optimizer.param_groups[0]["lr"]
            record = {
                "step": self.step,
                "epoch": self.epoch,
                "stage": result.stage,
                "loss": None if result.skipped else result.loss,
                **{k: (v if math.isfinite(v) else None) for k, v in result.terms.items()},
                "lr": lr,
                "moving_fraction": result.moving_fraction,
                "teacher_held": result.teacher_held,
                "flat_prior": result.flat_prior if math.isfinite(result.flat_prior) else None,
                **{k: (v if math.isfinite(v := getattr(result, k)) else None) for k in SCALE_NAMES},
                "skipped": result.skipped,
            }
            self._log_file.write(json.dumps(record) + "\n")
            self._log_file.flush()
            self.log_lines["train_log.jsonl"] += 1
            if not result.skipped:
                self._writer.add_scalar("train/loss", result.loss, self.step)
                for k, v in result.terms.items():
                    self._writer.add_scalar(f"train/{k}", v, self.step)
                self._writer.add_scalar("train/lr", lr, self.step)
                if math.isfinite(result.flat_prior):
                    self._writer.add_scalar("train/flat_prior", result.flat_prior, self.step)
                for k in SCALE_NAMES:
                    if math.isfinite(getattr(result, k)):
                        self._writer.add_scalar(f"scale/{k}", getattr(result, k), self.step)
                self._writer.add_scalar(
                    "train/stage",
                    ["warmup", "homography", "distill"].index(result.stage),
                    self.step,
                )
        maps = getattr(self, "_last_maps", None)
        if maps is not None:
            self._log_images(*maps)
            self._last_maps = None

    def _log_images(self, batch: Batch, out) -> None:
        from monopp.utils.visualize import colorize

        w = self._writer
        w.add_image("image/input", batch.target[0].clamp(0, 1), self.step)
        w.add_image("image/disparity", colorize(out.disp[0, 0].detach()), self.step)
        for name, value in out.maps.items():
            image = (
                value[0, 0].float()
                if value.dim() == 4 and value.shape[1] == 1
                else value[0].float()
            )
            if image.dim() == 2:
                image = colorize(image) if name == "gamma" else image[None]
            w.add_image(f"image/{name}", image.clamp(0, 1) if name != "gamma" else image, self.step)

    def _epoch_end(self, summary: dict[str, Any]) -> None:
        val = summary.get("val", {})
        for k, v in val.items():
            self._writer.add_scalar(f"val/{k}", v, self.step)
        # Only a validated epoch can be the best one: a training loss (another stage's
        # terms, other data) is never compared with a validation value.
        value = self._selection_value(val) if val else None
        best = value is not None and math.isfinite(value) and value < self.best_score
        if best:
            self.best_score = value
            self.selection = {
                "criterion": self.cfg.train.select_best,
                "uses_ground_truth": self.cfg.train.select_best == "val_abs_rel",
                "epoch": summary["epoch"],
                "value": value,
            }
        self.log_lines["epochs.jsonl"] += 1  # the line below, counted in the checkpoint
        last = self.save(self.run_dir / "checkpoints" / "last.pt")
        if best:  # the same bytes: link instead of writing half a gigabyte twice
            link_or_copy(last, self.run_dir / "checkpoints" / "best.pt")
            _write_json(self.run_dir / "selection.json", self.selection)
        parts = [f"epoch {summary['epoch']} [{summary['stage']}]", f"step {summary['steps']}"]
        parts += [f"{k} {summary[k]:.4f}" for k in ("loss", "mono", "homo", "res") if k in summary]
        parts += [
            f"val {k} {v:.4f}"
            for k, v in val.items()
            if k in ("mono", "homo", "metric/abs_rel", "median/ratio")
        ]
        if best:
            parts.append("-> best.pt")
        parts.append(f"{summary['seconds']:.1f}s")
        summary = {**summary, "selection_value": value, "best": best}
        road = self._road_normal_record(summary["epoch"])
        if road is not None:
            summary["road_normal"] = road
            angles = f"road pitch {road['pitch_deg']:+.2f} roll {road['roll_deg']:+.2f} deg"
            parts.insert(-1, angles)
            _write_json(self.run_dir / "road_normal.json", road)
            for k in ("pitch_deg", "roll_deg"):
                self._writer.add_scalar(f"road/{k}", road[k], self.step)
        self._print(" | ".join(parts))
        with open(self.run_dir / "epochs.jsonl", "a") as f:
            f.write(json.dumps(summary) + "\n")


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def _truncate_lines(path: Path, keep: int | None) -> int:
    """Keep the first ``keep`` lines of a text file (None: all); returns the lines it has."""
    if not path.is_file():
        return 0
    lines = path.read_text().splitlines(keepends=True)
    if keep is None or len(lines) <= keep:
        return len(lines)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(lines[:keep]))
    tmp.replace(path)  # atomic: a kill now leaves the old or the new file, never half of one
    return keep
