"""The invariants of a config that its types alone do not express, one check per rule."""

from collections.abc import Iterable
from typing import Any

from monopp.config.build import _closest
from monopp.config.problems import ConfigProblem
from monopp.config.schema import Config


def _lookup(cfg: Config, path: str) -> Any:
    value: Any = cfg
    for key in path.split("."):
        value = getattr(value, key)
    return value


def _validate(cfg: Config, rejected: Iterable[str] = ()) -> list[ConfigProblem]:
    """The invariants that the types alone do not express, one check per rule.

    Args:
        cfg: The config to check.
        rejected: Paths whose value was rejected (and replaced by its default) while building;
            checks that read them are skipped, so that a problem is not reported twice.

    Returns:
        The problems, empty if the config is valid.
    """
    problems: list[ConfigProblem] = []
    skip = set(rejected)

    def check(ok: bool, path: str, expected: str, suggestion: str | None = None,
              reads: tuple[str, ...] = ()) -> None:
        if not ok and skip.isdisjoint((path, *reads)):
            value = _lookup(cfg, path)
            value = list(value) if isinstance(value, tuple) else value  # as written in yaml
            problems.append(ConfigProblem(path, value, expected, suggestion))

    def in_range(path: str, low: float, high: float, closed: str = "[]") -> None:
        value = _lookup(cfg, path)
        ok_low = value >= low if closed[0] == "[" else value > low
        ok_high = value <= high if closed[1] == "]" else value < high
        check(ok_low and ok_high, path, f"a value in {closed[0]}{low}, {high}{closed[1]}")

    d, m, lo, o, t = cfg.data, cfg.model, cfg.loss, cfg.optim, cfg.train
    for name in ("height", "width"):
        size = getattr(d, name)
        check(size >= 64 and size % 32 == 0, f"data.{name}", "a multiple of 32, at least 64")
    check(len(d.source_frames) > 0, "data.source_frames", "at least one source frame offset")
    check(len(set(d.source_frames)) == len(d.source_frames), "data.source_frames",
          "unique frame offsets")
    check(0 not in d.source_frames, "data.source_frames",
          "non-zero frame offsets (0 is the target frame)")
    check(d.camera_height > 0, "data.camera_height", "a positive height in metres")
    in_range("data.camera_pitch_deg", -30, 30, "()")
    in_range("data.camera_roll_deg", -30, 30, "()")
    check(d.num_workers >= 0, "data.num_workers", "a non-negative number of workers")
    in_range("data.flip_prob", 0, 1)
    in_range("data.color_jitter_prob", 0, 1)
    for name in ("brightness", "contrast", "saturation"):
        in_range(f"data.{name}", 0, 1, "[)")
    in_range("data.hue", 0, 0.5)
    sy = d.synthetic
    check(sy.frames >= 3, "data.synthetic.frames", "at least 3 frames per sequence")
    check(sy.val_sequences >= 0 and sy.test_sequences >= 0, "data.synthetic.val_sequences",
          "non-negative numbers of held-out sequences")
    check(sy.sequences > sy.val_sequences + sy.test_sequences, "data.synthetic.sequences",
          f"more than the {sy.val_sequences} + {sy.test_sequences} held-out sequences")
    check(sy.moving_objects >= 0, "data.synthetic.moving_objects", "a non-negative count")
    for name in ("lead_car_fraction", "standstill_fraction", "creep_fraction"):
        in_range(f"data.synthetic.{name}", 0, 1)
    check(1 <= sy.supersample <= 4, "data.synthetic.supersample", "1 to 4 rays a pixel side")

    check(m.pretrained in ("none", "imagenet") or m.pretrained.endswith(".pth"),
          "model.pretrained", "'none', 'imagenet' or a path ending in .pth",
          _closest(m.pretrained, ["none", "imagenet"]))
    check(m.min_depth > 0, "model.min_depth", "a positive depth in metres")
    check(m.min_depth < m.max_depth, "model.max_depth",
          f"more than model.min_depth ({m.min_depth})", reads=("model.min_depth",))
    check(m.flow_min < 0, "model.flow_min", "a negative flow in pixels")
    check(m.flow_max > 0, "model.flow_max", "a positive flow in pixels")
    in_range("model.num_scales", 1, 4)
    check(0 <= m.depth_slope_floor < 0.25, "model.depth_slope_floor",
          "a slope in [0, 0.25) (the sigmoid's largest slope is 0.25; 0 = the plain sigmoid)")
    check(m.initial_depth == 0 or m.min_depth < m.initial_depth < m.max_depth,
          "model.initial_depth", "0 or a depth between model.min_depth and model.max_depth",
          reads=("model.min_depth", "model.max_depth"))
    check(m.initial_speed >= 0, "model.initial_speed", "0 (no motion) or a speed in metres "
          "per frame")
    check(m.pose_translation_scale > 0, "model.pose_translation_scale", "a positive factor")
    check(m.pose_rotation_scale > 0, "model.pose_rotation_scale", "a positive factor")

    in_range("loss.ssim_alpha", 0, 1)
    check(lo.disp_smoothness >= 0, "loss.disp_smoothness", "a non-negative weight")
    check(lo.flow_smoothness >= 0, "loss.flow_smoothness", "a non-negative weight")
    check(all(f >= 2 and f & (f - 1) == 0 and d.height % f == 0 and d.width % f == 0
              for f in lo.mono_coarse), "loss.mono_coarse",
          f"powers of two >= 2 that divide the image size {d.height}x{d.width}",
          reads=("data.height", "data.width"))
    check(len(set(lo.mono_coarse)) == len(lo.mono_coarse), "loss.mono_coarse",
          "unique factors")
    check(lo.mono_coarse_weight >= 0, "loss.mono_coarse_weight", "a non-negative weight")
    check(lo.cert_eps_px > 0, "loss.cert_eps_px", "a positive distance in pixels")
    check(lo.cert_flow_px >= 0, "loss.cert_flow_px", "0 (off) or a positive flow in pixels")
    check(lo.cert_delta > 0, "loss.cert_delta", "a positive relative depth change")
    check(lo.static_delta > 0, "loss.static_delta", "a positive threshold")
    check(lo.min_translation >= 0, "loss.min_translation", "a non-negative distance in metres")
    in_range("loss.flat.max_angle_deg", 0, 90, "()")
    check(lo.flat.max_gamma > 0, "loss.flat.max_gamma", "a positive threshold")
    check(lo.flat.normal_offset >= 1, "loss.flat.normal_offset", "an offset of at least 1 pixel")
    check(0 <= lo.flat.prior_fallback <= 1, "loss.flat.prior_fallback", "a fraction in [0, 1]")
    trap = lo.flat.trapezoid
    check(len(trap) == 6, "loss.flat.trapezoid", "6 values (y_top, x_top_left, x_top_right, "
          "y_bottom, x_bottom_left, x_bottom_right)")
    check(all(0 <= v <= 1 for v in trap), "loss.flat.trapezoid", "values in [0, 1]")
    if len(trap) == 6:
        y_top, x_top_left, x_top_right, y_bottom, x_bottom_left, x_bottom_right = trap
        check(y_top < y_bottom, "loss.flat.trapezoid", "y_top < y_bottom")
        check(x_top_left < x_top_right, "loss.flat.trapezoid", "x_top_left < x_top_right")
        check(x_bottom_left < x_bottom_right, "loss.flat.trapezoid",
              "x_bottom_left < x_bottom_right")

    tv = lo.two_view
    check(tv.features >= 100, "loss.two_view.features", "at least 100 features")
    check(0 < tv.ratio <= 1, "loss.two_view.ratio", "a ratio in (0, 1]")
    check(tv.min_inliers >= 8, "loss.two_view.min_inliers", "at least 8 inliers")
    check(tv.min_parallax_px >= 0, "loss.two_view.min_parallax_px", "a non-negative distance")
    check(tv.ransac_px > 0, "loss.two_view.ransac_px", "a positive distance in pixels")
    if any(stage.prior > 0 for _, stage in cfg.schedule.stages):
        check(cfg.data.dataset in ("folder", "kitti", "synthetic"), "data.dataset",
              "'folder', 'kitti' or 'synthetic' when a stage's prior weight is > 0 (the "
              "two-view estimate is read by those datasets, not by the Cityscapes one)")

    for name, stage in cfg.schedule.stages:
        check(stage.epochs >= 0, f"schedule.{name}.epochs", "a non-negative number of epochs")
        for weight in ("mono", "res", "pp", "homo", "consist", "prior"):
            check(getattr(stage, weight) >= 0, f"schedule.{name}.{weight}",
                  "a non-negative loss weight")

    check(o.batch_size >= 1, "optim.batch_size", "a batch size of at least 1")
    check(o.learning_rate > 0, "optim.learning_rate", "a positive learning rate")
    check(o.weight_decay >= 0, "optim.weight_decay", "a non-negative weight decay")
    check(all(e >= 0 for e in o.lr_milestones) and list(o.lr_milestones) ==
          sorted(set(o.lr_milestones)), "optim.lr_milestones", "increasing epochs >= 0")
    in_range("optim.lr_gamma", 0, 1, "(]")
    check(o.grad_clip >= 0, "optim.grad_clip", "0 (off) or a positive gradient norm")
    check(o.road_angle_lr_factor > 0, "optim.road_angle_lr_factor",
          "a positive factor of the learning rate")
    check(o.warmup_steps >= 0, "optim.warmup_steps", "0 (off) or a number of steps")
    check(0 <= o.ema_decay < 1, "optim.ema_decay", "0 (off) or a decay in (0, 1), e.g. 0.99")

    check(0 <= t.seed < 2**32, "train.seed", "a seed in [0, 2**32)")
    check(t.log_every_steps >= 1, "train.log_every_steps", "an interval of at least 1 step")
    for name in ("image_log_every_steps", "checkpoint_every_steps", "max_steps",
                 "val_every_epochs"):
        check(getattr(t, name) >= 0, f"train.{name}", "a non-negative number (0 = off)")
    check(t.max_nonfinite_steps >= 1, "train.max_nonfinite_steps", "a count of at least 1")
    check(t.collapse_steps >= 0, "train.collapse_steps", "0 (never checked) or a count of steps")
    check(t.ddp_timeout_s >= 1, "train.ddp_timeout_s", "at least 1 second")
    return problems
