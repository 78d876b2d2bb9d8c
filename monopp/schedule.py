"""The stage schedule as a pure function of the epoch."""

from __future__ import annotations

from monopp.config import ScheduleConfig, StageConfig

__all__ = ["STAGE_NAMES", "stage_at"]

STAGE_NAMES = ("warmup", "homography", "distill")


def stage_at(schedule: ScheduleConfig, epoch: int) -> tuple[str, StageConfig]:
    """The stage that trains epoch ``epoch`` (0-based).

    Stages follow each other in the order warmup, homography, distill, each lasting its
    ``epochs``; stages of 0 epochs are skipped; epochs past the end stay in the last stage
    that has any epochs (a run extended beyond the schedule keeps distilling).

    Raises:
        ValueError: for a negative epoch or a schedule of 0 epochs in total.
    """
    if epoch < 0:
        raise ValueError(f"epoch must be >= 0, got {epoch}")
    start = 0
    last = None
    for name in STAGE_NAMES:
        stage = getattr(schedule, name)
        if stage.epochs == 0:
            continue
        last = (name, stage)
        if epoch < start + stage.epochs:
            return last
        start += stage.epochs
    if last is None:
        raise ValueError("the schedule has 0 epochs in total")
    return last
