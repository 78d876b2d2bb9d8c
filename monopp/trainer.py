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
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from monopp.batch import Batch, collate
from monopp.config import Config, config_diff, config_from_dict, config_to_dict, dump_yaml
from monopp.evaluation.metrics import METRIC_NAMES, compute_depth_metrics
from monopp.method import TERM_NAMES, MonoPP
from monopp.schedule import stage_at
from monopp.utils.checkpoint import (
    link_or_copy,
    load_checkpoint,
    remove_stale_temporaries,
    save_checkpoint,
)
from monopp.utils.distributed import DistInfo, all_reduce_mean
from monopp.utils.seed import item_seed, rng_state, seed_everything, set_rng_state

__all__ = ["RESUMABLE_FIELDS", "Trainer", "TrainingError", "StepResult", "incompatible_fields"]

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
)
"""Config fields that may differ between a checkpoint and the run that resumes it: where the
data and the run live, how long to train, how often to log and checkpoint. Any other
difference changes what is trained, and resuming refuses it."""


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
        state = rng_state()
        try:
            seed_everything(item_seed(self.seed, epoch, index))
            return self.dataset[index]
        finally:
            set_rng_state(state)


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
        self.device = _resolve_device(cfg.train.device)
        if self.dist.enabled and self.device.type == "cuda":
            self.device = torch.device("cuda", self.dist.local_rank)
        seed_everything(cfg.train.seed)
        self.model = MonoPP(cfg).to(self.device)
        if self.dist.enabled and cfg.train.sync_batchnorm and self.device.type == "cuda":
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.train_set, self.val_set = train_set, val_set
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.epoch = 0  # the epoch being trained (0-based)
        self.epoch_step = 0  # batches of this rank done in the current epoch
        self.step = 0  # optimiser steps done in total
        self.stage_name = ""
        self.nonfinite_in_a_row = 0
        self.best_score = math.inf
        # lines this run has written to train_log.jsonl / epochs.jsonl (what a resume keeps)
        self.log_lines = {"train_log.jsonl": 0, "epochs.jsonl": 0}
        self.optimizer = self._make_optimizer()
        fp16 = cfg.train.precision == "fp16" and self.device.type == "cuda"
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
        o = self.cfg.optim
        return torch.optim.Adam(
            self._trainable(), lr=self._lr_at(self.epoch), weight_decay=o.weight_decay
        )

    def _lr_at(self, epoch: int) -> float:
        o = self.cfg.optim
        return o.learning_rate * o.lr_gamma ** sum(epoch >= m for m in o.lr_milestones)

    def _wrap(self):
        if not self.dist.enabled:
            return self.model
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        return DistributedDataParallel(self.model, device_ids=ids, find_unused_parameters=True)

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
            self.optimizer = self._make_optimizer()  # over the networks that still train
            self.ddp = self._wrap()
            self._print(
                f"epoch {epoch}: entering stage '{name}', teacher frozen, optimiser rebuilt"
            )
        else:
            self._print(f"epoch {epoch}: entering stage '{name}'")

    # ------------------------------------------------------------------ one step
    def _autocast(self):
        precision = self.cfg.train.precision
        if precision == "fp32":
            return torch.autocast(self.device.type, enabled=False)
        if precision == "fp16" and self.device.type != "cuda":
            raise TrainingError("train.precision = 'fp16' needs CUDA; use 'bf16' on CPU")
        dtype = torch.bfloat16 if precision == "bf16" else torch.float16
        return torch.autocast(self.device.type, dtype=dtype)

    def train_step(self, batch: Batch) -> StepResult:
        """One optimisation step on ``batch`` (skipped, and named, when anything is non-finite)."""
        _, stage = stage_at(self.cfg.schedule, self.epoch)
        batch = batch.to(self.device, non_blocking=True)
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        with self._autocast():
            out = self.ddp(batch, stage)
        terms = {k: float(v.detach()) for k, v in out.terms.items()}
        bad = [k for k in TERM_NAMES if out.weights[k] > 0 and not math.isfinite(terms[k])]
        if not math.isfinite(float(out.loss.detach())) and not bad:
            bad = ["loss"]
        if not bad:
            self.scaler.scale(out.loss).backward()
            self.scaler.unscale_(self.optimizer)
            # With fp16 the gradient scaler itself skips steps whose scaled gradients
            # overflow (it then lowers the scale): that is calibration, not a failure.
            if not self.scaler.is_enabled() and any(
                p.grad is not None and not torch.isfinite(p.grad).all() for p in self._trainable()
            ):
                bad = ["gradients"]
        if bad:
            self.optimizer.zero_grad(set_to_none=True)
            if self.scaler.is_enabled():
                self.scaler.update()  # close the unscale_ of this step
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
            return StepResult(float("nan"), terms, self.stage_name, True, bad, out.moving_fraction)
        self.nonfinite_in_a_row = 0
        if self.cfg.optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self._trainable(), self.cfg.optim.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step += 1
        self._last_maps = (batch, out) if self._wants_images() else None
        return StepResult(
            float(out.loss.detach()), terms, self.stage_name, False, [], out.moving_fraction
        )

    # ------------------------------------------------------------------ the loop
    def _loader(self, dataset: Dataset, sampler: Sampler) -> DataLoader:
        workers = self.cfg.data.num_workers
        return DataLoader(
            SeededItems(dataset, self.cfg.train.seed),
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
            for group in self.optimizer.param_groups:
                group["lr"] = self._lr_at(self.epoch)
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
        """Mean photometric L_mono on the validation set, and depth metrics where GT exists."""
        assert self.val_set is not None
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
        _, stage = stage_at(self.cfg.schedule, self.epoch)
        losses, metrics = (
            [],
            {("metric", k): [] for k in METRIC_NAMES} | {("median", k): [] for k in METRIC_NAMES},
        )
        for batch in loader:
            batch = batch.to(self.device)
            if batch.sources:
                out = self.model(batch, stage)
                losses.append(float(out.terms["mono"]))
                depth = out.depth
            else:
                depth = self.model.predict_depth(batch.target_aug)[0]
            if batch.depth_gt is not None:
                for gt_i, depth_i in zip(batch.depth_gt, depth, strict=True):
                    pred_i = F.interpolate(
                        depth_i[None], size=gt_i.shape[-2:], mode="bilinear", align_corners=False
                    )[0]
                    valid = (gt_i > 1e-3) & (gt_i < 80)
                    if valid.sum() < 10:
                        continue
                    g, p = gt_i[valid].cpu().numpy(), pred_i[valid].cpu().numpy()
                    for kind, median in (("metric", False), ("median", True)):
                        values = compute_depth_metrics(g, p, median)
                        for k, v in values.items():
                            metrics.setdefault((kind, k), []).append(v)
        self.model.train()
        out: dict[str, float] = {}
        if losses:
            out["mono"] = float(all_reduce_mean(torch.tensor(np.mean(losses))))
        for (kind, k), values in metrics.items():
            if values:
                out[f"{kind}/{k}"] = float(all_reduce_mean(torch.tensor(np.mean(values))))
        return out

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly."""
        return {
            "config": config_to_dict(self.cfg),
            "model": self.model.state_dict(),
            "teacher_frozen": self.model.teacher_frozen,
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict(),
            "epoch": self.epoch,
            "epoch_step": self.epoch_step,
            "step": self.step,
            "stage": self.stage_name,
            "best_score": self.best_score,
            "nonfinite_in_a_row": self.nonfinite_in_a_row,
            "log_lines": dict(self.log_lines),
            "rng": rng_state(),
        }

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
        self.optimizer.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.ddp = self._wrap()
        self.epoch, self.epoch_step, self.step = state["epoch"], state["epoch_step"], state["step"]
        self.stage_name = state["stage"]
        self.best_score = state["best_score"]
        self.nonfinite_in_a_row = state["nonfinite_in_a_row"]
        # None = unknown (a checkpoint from before these counts): keep the logs as they are
        self.log_lines = dict(state.get("log_lines") or dict.fromkeys(self.log_lines))
        set_rng_state(state["rng"])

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
        score = val.get("metric/abs_rel", val.get("mono", summary.get("loss", math.inf)))
        if score < self.best_score:
            self.best_score = score
            best = True
        else:
            best = False
        self.log_lines["epochs.jsonl"] += 1  # the line below, counted in the checkpoint
        last = self.save(self.run_dir / "checkpoints" / "last.pt")
        if best:  # the same bytes: link instead of writing half a gigabyte twice
            link_or_copy(last, self.run_dir / "checkpoints" / "best.pt")
        parts = [f"epoch {summary['epoch']} [{summary['stage']}]", f"step {summary['steps']}"]
        parts += [f"{k} {summary[k]:.4f}" for k in ("loss", "mono", "homo", "res") if k in summary]
        parts += [
            f"val {k} {v:.4f}"
            for k, v in val.items()
            if k in ("mono", "metric/abs_rel", "median/ratio")
        ]
        parts.append(f"{summary['seconds']:.1f}s")
        self._print(" | ".join(parts))
        with open(self.run_dir / "epochs.jsonl", "a") as f:
            f.write(json.dumps(summary) + "\n")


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
