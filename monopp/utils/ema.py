"""An exponential moving average of the shipped networks' weights (``optim.ema_decay``).

The student (mono encoder + depth decoder) and the pose net are what a checkpoint ships:
evaluation, inference and export read them. :class:`WeightAverage` keeps a shadow copy of
those three networks, updated after every optimiser step with
:class:`torch.optim.swa_utils.AveragedModel`; training itself never reads it. The teacher is
not averaged: it is frozen at the end of stage 2 and consumed as it was trained.

The decay warms up, ``d_n = min(decay, (1 + n) / (10 + n))`` after ``n`` updates, so the
average does not carry the random initialisation for its first hundreds of steps.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel

__all__ = ["EMA_NETWORKS", "WeightAverage", "warm_decay"]

#: The networks averaged: the MonoPP submodules a checkpoint ships (their state-dict prefixes).
EMA_NETWORKS = ("mono_encoder", "depth_decoder", "pose_net")


def warm_decay(decay: float, updates: int) -> float:
    """The decay of the update after ``updates`` earlier ones: ``min(decay, (1+n)/(10+n))``."""
    return min(decay, (1.0 + updates) / (10.0 + updates))


class WeightAverage:
    """The EMA of ``model``'s :data:`EMA_NETWORKS` (params and buffers, e.g. BN statistics).

    Args:
        model: The live MonoPP (any module with the :data:`EMA_NETWORKS` submodules).
        decay: ``optim.ema_decay`` in (0, 1).
    """

    def __init__(self, model: nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"optim.ema_decay must be in (0, 1), got {decay}")
        self.decay = decay
        # counted on the host: the decay of each update needs no device sync
        self._updates = 0
        self.live = nn.ModuleDict({name: getattr(model, name) for name in EMA_NETWORKS})
        self.average = AveragedModel(self.live, multi_avg_fn=self._lerp, use_buffers=True)
        self.average.requires_grad_(False)

    @torch.no_grad()
    def _lerp(self, averaged: list[torch.Tensor], current: list[torch.Tensor], _n) -> None:
        """AveragedModel's ``multi_avg_fn`` (one dtype group): lerp floats, copy counters."""
        if averaged[0].is_floating_point():
            torch._foreach_lerp_(averaged, current, 1.0 - warm_decay(self.decay, self._updates))
        else:  # BatchNorm's num_batches_tracked: the count, not an average
            for a, c in zip(averaged, current, strict=True):
                a.copy_(c)

    @property
    def updates(self) -> int:
        """Optimiser steps averaged so far."""
        return self._updates

    def update(self) -> None:
        """Average the live weights in (after an optimiser step; the first one copies)."""
        self.average.update_parameters(self.live)
        self._updates += 1

    def weights(self) -> dict[str, torch.Tensor]:
        """The averaged tensors under the model's own state-dict keys (``mono_encoder.*``...)."""
        return {k: v.detach() for k, v in self.average.module.state_dict().items()}

    def state_dict(self) -> dict[str, Any]:
        """The decay, the update count and the averaged weights (a checkpoint's ``ema``)."""
        return {"decay": self.decay, "updates": self.updates, "weights": self.weights()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` (the weights and the update count)."""
        self.average.module.load_state_dict(state["weights"])
        self._updates = int(state["updates"])
        self.average.n_averaged.fill_(self._updates)

    @contextlib.contextmanager
    def swapped_in(self) -> Iterator[None]:
        """Run the live networks with the averaged weights; the trained ones come back after.

        For validation: the copies are in place (the parameters keep their identity, memory
        format and optimiser state) and under no_grad.
        """
        with torch.no_grad():
            trained = {k: v.clone() for k, v in self.live.state_dict().items()}
            self.live.load_state_dict(self.average.module.state_dict())
        try:
            yield
        finally:
            with torch.no_grad():
                self.live.load_state_dict(trained)
