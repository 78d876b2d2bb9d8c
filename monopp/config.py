"""The configuration schema: nested frozen dataclasses, loading, validation and printing.

A run is described by one :class:`Config`. It is built from a chain of partial yaml files (merged
left to right: nested mappings merge key by key, lists and scalars replace) and trailing
``a.b=value`` override strings, then checked. Every problem found - unknown keys (with a "did
you mean"), wrong types and broken invariants - is collected and raised at once in a single
:class:`ConfigError`, one line per problem, each naming its dotted path.

Units: lengths in metres, angles in degrees, flows in pixels at 640 px image width, sizes in
pixels. Configs are immutable; derive a new one with ``dataclasses.replace``.
"""

import dataclasses
import difflib
import math
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

ResNetLayers = Literal[18, 34, 50, 101, 152]


@dataclass(frozen=True)
class SyntheticDataConfig:
    """How the synthetic world is generated when ``data.dataset`` is "synthetic".

    The dataset is written to ``data.data_path`` at first use (in the KITTI raw layout, at
    the training size, with ``data.camera_height`` / pitch / roll) and reused afterwards.

    Attributes:
        sequences: Number of sequences (drives) in total, validation and test included.
        frames: Frames per sequence (>= 3).
        val_sequences: Sequences held out for validation.
        test_sequences: Sequences held out for testing.
        moving_objects: Cars driving in the other lanes per sequence.
        lead_car_fraction: Fraction of sequences with a car ahead at exactly the ego speed.
        standstill_fraction: Fraction of frame steps standing still (|T| = 0).
        creep_fraction: Fraction of frame steps creeping slowly.
        seed: Generator seed (independent of ``train.seed``).
    """

    sequences: int = 12
    frames: int = 40
    val_sequences: int = 1
    test_sequences: int = 1
    moving_objects: int = 2
    lead_car_fraction: float = 0.25
    standstill_fraction: float = 0.05
    creep_fraction: float = 0.05
    seed: int = 0


@dataclass(frozen=True)
class DataConfig:
    """Which images are read and how they are augmented.

    Attributes:
        dataset: Dataset reader: "kitti", "cityscapes", "folder" (images + K + height) or
            "synthetic" (rendered scenes with exact ground truth).
        data_path: Root folder of the dataset.
        splits_dir: Folder holding the split lists, one sub-folder per split.
        split: Name of the training split (a sub-folder of ``splits_dir``).
        height: Network input height in pixels; a multiple of 32, at least 64 (the
            encoder halves it five times and the decoder pads the 2-pixel result).
        width: Network input width in pixels; a multiple of 32, at least 64.
        source_frames: Temporal offsets of the source frames relative to the target frame
            (non-empty, unique, 0 excluded: 0 is the target itself).
        image_ext: File extension of the images.
        camera_height: Height of the camera above the road in metres (> 0); fixes the metric
            scale.
        camera_pitch_deg: Camera pitch in degrees, positive = the camera looks down; (-30, 30).
        camera_roll_deg: Camera roll in degrees; (-30, 30).
        cityscapes_camera: Where the Cityscapes readers take each image's camera height,
            pitch and roll from: "per_image" = its camera json (a missing one is an error
            naming the file); "config" = ``camera_height`` / ``camera_pitch_deg`` /
            ``camera_roll_deg`` for every image.
        intrinsics: "fixed" = the KITTI normalised K for every image; "calib" = the
            per-recording calibration file.
        num_workers: Data loader worker processes (0 = load in the main process).
        flip_prob: Probability of a horizontal flip, in [0, 1].
        color_jitter_prob: Probability of applying colour jitter, in [0, 1].
        brightness: Colour jitter brightness strength, in [0, 1).
        contrast: Colour jitter contrast strength, in [0, 1).
        saturation: Colour jitter saturation strength, in [0, 1).
        hue: Colour jitter hue strength, in [0, 0.5].
        synthetic: Generation settings of the synthetic world (dataset "synthetic").
    """

    dataset: Literal["kitti", "cityscapes", "folder", "synthetic"] = "kitti"
    data_path: str = "data/kitti"
    splits_dir: str = "splits"
    split: str = "eigen_zhou"
    height: int = 192
    width: int = 640
    source_frames: tuple[int, ...] = (-1, 1)
    image_ext: Literal["png", "jpg"] = "png"
    camera_height: float = 1.65
    camera_pitch_deg: float = 0.0
    camera_roll_deg: float = 0.0
    # Cityscapes: "per_image" reads <stem>_camera.json (never a silent default); "config" uses
    # the three camera_* values above for every image.
    cityscapes_camera: Literal["per_image", "config"] = "per_image"
    intrinsics: Literal["fixed", "calib"] = "fixed"
    num_workers: int = 4
    flip_prob: float = 0.5
    color_jitter_prob: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1
    synthetic: SyntheticDataConfig = field(default_factory=SyntheticDataConfig)


@dataclass(frozen=True)
class ModelConfig:
    """The networks.

    Attributes:
        mono_encoder_layers: ResNet depth of the student's (mono) encoder.
        warp_encoder_layers: ResNet depth of the teacher's warping encoder.
        pose_encoder_layers: ResNet depth of the pose network's encoder.
        pretrained: Encoder initialisation: "none", "imagenet" or a path to a ``.pth`` file.
        teacher: Whether the planar-parallax teacher exists (False = a plain Monodepth2-style
            student + pose model).
        min_depth: Smallest depth the student can predict, in metres (0 < min_depth).
        max_depth: Largest depth the student can predict, in metres (> min_depth).
        flow_min: Lower bound of the teacher's residual flow, in pixels at 640 px width (< 0).
        flow_max: Upper bound of the teacher's residual flow, in pixels at 640 px width (> 0).
        num_scales: Number of decoder output scales used by the losses, 1 to 4.
        initial_depth: Depth in metres the student predicts everywhere before training (its
            disparity heads start there); 0 = the plain sigmoid start (about 0.2 m with the
            default range), which suits scale-less training but is far from metres.
        pose_translation_scale: Multiplier of the pose head's translation output (metres per
            unit); Monodepth2 uses 0.01 for rotation and translation alike.
        pose_rotation_scale: Multiplier of the pose head's axis-angle output (radians per
            unit; Monodepth2: 0.01). A turn of 2.5 deg a frame needs 4.4 units at 0.01.
        road_normal: "given": the road normal comes from the data's pitch and roll.
            "learned": a (pitch, roll) correction of it is trained with the networks (L_homo
            fixes it). "motion": the pitch is the one that puts the pose net's direction of
            travel in the road plane (a running estimate; the roll stays the data's). "depth":
            pitch and roll from the plane the student's predicted depth puts under the
            trapezoid prior (RANSAC, scale-free, so independent of the pose's length; a
            running estimate once the fitted plane is within 10 deg of the data's normal).
            For a camera whose pitch is unknown; logged per epoch and written to the run
            folder (road_normal.json).
        frozen_teacher_precision: "fp32" or "bf16": precision of the frozen teacher's network
            pass in stage 3 (no gradients; its outputs only feed M_static and L_consist).
            "bf16" runs it under bfloat16 autocast (CPUs with AMX/AVX512-BF16, CUDA).
    """

    mono_encoder_layers: ResNetLayers = 50
    warp_encoder_layers: ResNetLayers = 50
    pose_encoder_layers: ResNetLayers = 18
    pretrained: str = "none"
    teacher: bool = True
    min_depth: float = 0.1
    max_depth: float = 100.0
    flow_min: float = -100.0
    flow_max: float = 100.0
    num_scales: int = 4
    initial_depth: float = 0.0
    pose_translation_scale: float = 0.01
    pose_rotation_scale: float = 0.01
    road_normal: Literal["given", "learned", "motion", "depth"] = "given"
    frozen_teacher_precision: Literal["fp32", "bf16"] = "fp32"


@dataclass(frozen=True)
class FlatMaskConfig:
    """The flat-area (road) mask M_flat on which the homography loss is computed.

    Attributes:
        max_angle_deg: Largest angle in degrees between a pixel's surface normal and the road
            normal for the pixel to count as flat; (0, 90).
        max_gamma: Largest |gamma| (= height / depth residual, unitless) for a flat pixel (> 0).
        normal_offset: Pixel offset of the finite differences that give the normals (>= 1).
        rescale_to_height: Rescale the student depth so the road lies at ``camera_height``
            before computing the mask.
        trapezoid: Region where the road may be, as (y_top, x_top_left, x_top_right, y_bottom,
            x_bottom_left, x_bottom_right) in normalised image coordinates [0, 1].
        prior_fallback: In [0, 1]. An image in which fewer than this fraction of the
            trapezoid's pixels pass the flat tests (an untrained student's depth has no road
            structure yet) uses the whole trapezoid as M_flat. 0 = never (the paper).
    """

    max_angle_deg: float = 3.0
    max_gamma: float = 0.05
    normal_offset: int = 1
    rescale_to_height: bool = True
    trapezoid: tuple[float, ...] = (0.55, 0.35, 0.65, 1.0, 0.0, 1.0)
    prior_fallback: float = 0.0


@dataclass(frozen=True)
class LossConfig:
    """Loss hyper-parameters; which terms are on, and their weights, are per stage.

    Attributes:
        ssim_alpha: Weight of the SSIM part of the photometric error, in [0, 1].
        automask: Monodepth2 auto-masking of pixels that the unwarped source explains better.
        certainty_mask: Mask L_pp, and the teacher depths M_static and L_consist read, by
            M_cert (docs/masks.md).
        pp_automask: Which auto-mask masks L_pp: "student" (the student's M_auto of L_mono)
            or "teacher" (D_pp's own reprojection against the unwarped sources, the paper
            appendix's reading). "student" measured better (docs/masks.md).
        consist_static_mask: Restrict L_consist to M_static pixels (False: every pixel with a
            teacher depth, the paper's "L_consist without M_static").
        consist_form: How L_consist normalises the two depths: "mean" (each by its masked
            mean, the paper) or "log_median" (log depths minus their masked medians).
        disp_smoothness: Weight of the edge-aware smoothness of the normalised disparity (>= 0).
        flow_smoothness: Weight of the edge-aware smoothness of the teacher's flow (>= 0).
        cert_eps_px: Reprojection agreement in pixels at 640 px width below which a teacher
            pixel is certain (M_cert) (> 0).
        cert_flow_px: Flow error in pixels at 640 px width that M_cert's parallax test
            assumes: a pixel is certain only if D_pp moves by less than ``cert_delta`` when
            the teacher's flow moves by +- this much, which removes the pixels around the
            epipole (>= 0; 0 = the agreement test alone, GEOMETRY.md's M_cert).
        cert_delta: Largest relative change of D_pp under that flow error (> 0); 0.2 matches
            M_static's delta, the tolerance the teacher depth is used with.
        homo_pose_grad: What the road homography's loss and warps train in the pose: "full"
            (rotation and translation, the paper) or "translation" (the rotation is left to
            L_mono; on a turning clip L_homo from a zero pose prefers no rotation at all).
        static_delta: Relative depth disagreement below which a pixel is static (M_static) (> 0).
        min_translation: Pose translation in metres below which a pair contributes nothing to
            the teacher losses (>= 0).
        flat: The flat-area mask.
    """

    ssim_alpha: float = 0.85
    automask: bool = True
    certainty_mask: bool = True
    pp_automask: Literal["student", "teacher"] = "student"
    consist_static_mask: bool = True
    consist_form: Literal["mean", "log_median"] = "mean"
    disp_smoothness: float = 1e-3
    flow_smoothness: float = 1e-3
    cert_eps_px: float = 5.0
    cert_flow_px: float = 0.5
    cert_delta: float = 0.2
    homo_pose_grad: Literal["full", "translation"] = "full"
    static_delta: float = 0.2
    min_translation: float = 0.1
    flat: FlatMaskConfig = field(default_factory=FlatMaskConfig)


@dataclass(frozen=True)
class StageConfig:
    """One training stage. The field defaults describe an empty stage; see ScheduleConfig.

    Attributes:
        epochs: Length of the stage in epochs (>= 0; 0 skips it).
        train_teacher: Whether the teacher is trained (False = frozen, in eval mode).
        mono: Weight of L_mono, the student's min reprojection loss (>= 0).
        res: Weight of L_res, the teacher's residual-flow synthesis loss (>= 0).
        pp: Weight of L_pp, the reprojection loss of the teacher's depth D_pp (>= 0).
        homo: Weight of L_homo, the homography loss on flat pixels (>= 0).
        consist: Weight of L_consist, student-teacher depth consistency (>= 0).
        static_mask: Whether L_mono is masked by M_static.
    """

    epochs: int = 0
    train_teacher: bool = True
    mono: float = 1.0
    res: float = 0.0
    pp: float = 0.0
    homo: float = 0.0
    consist: float = 0.0
    static_mask: bool = False


def _stage(**values: Any) -> Any:
    """A dataclass field whose default is ``StageConfig(**values)``."""
    return field(default_factory=lambda: StageConfig(**values))


@dataclass(frozen=True)
class ScheduleConfig:
    """The three training stages of the paper (Sec. 3.3), run in this order.

    Attributes:
        warmup: Stage 1: student, teacher and pose with L_mono + L_res + L_pp.
        homography: Stage 2: adds L_homo, which makes the pose metric.
        distill: Stage 3: teacher frozen; L_mono masked by M_static + L_homo + L_consist.
    """

    warmup: StageConfig = _stage(epochs=5, train_teacher=True, mono=1.0, res=1.0, pp=1.0,
                                 homo=0.0, consist=0.0, static_mask=False)
    homography: StageConfig = _stage(epochs=15, train_teacher=True, mono=1.0, res=1.0, pp=1.0,
                                     homo=1.0, consist=0.0, static_mask=False)
    distill: StageConfig = _stage(epochs=5, train_teacher=False, mono=1.0, res=0.0, pp=0.0,
                                  homo=1.0, consist=1.0, static_mask=True)

    @property
    def stages(self) -> tuple[tuple[str, StageConfig], ...]:
        """The (name, stage) pairs in training order."""
        return tuple((f.name, getattr(self, f.name)) for f in fields(self))

    @property
    def total_epochs(self) -> int:
        """The number of epochs of all stages together."""
        return sum(stage.epochs for _, stage in self.stages)


@dataclass(frozen=True)
class OptimConfig:
    """The optimiser (Adam).

    Attributes:
        batch_size: Training samples per step (>= 1).
        learning_rate: Adam learning rate (> 0); the paper uses a constant 1e-4.
        weight_decay: L2 weight decay (>= 0).
        lr_milestones: Epochs (increasing, >= 0) at which the learning rate is multiplied by
            ``lr_gamma``; empty = constant.
        lr_gamma: Learning-rate factor at each milestone, in (0, 1].
        grad_clip: Largest gradient norm (0 = no clipping, else > 0).
        keep_state_at_freeze: At the teacher freeze the optimiser is rebuilt over the
            networks that still train; True carries their Adam moments over (False: they
            start afresh, whose first steps are about ``learning_rate`` in every weight).
    """

    batch_size: int = 12
    learning_rate: float = 1e-4
    weight_decay: float = 0.0
    lr_milestones: tuple[int, ...] = ()
    lr_gamma: float = 0.1
    grad_clip: float = 0.0
    keep_state_at_freeze: bool = False


@dataclass(frozen=True)
class TrainConfig:
    """The training run.

    Attributes:
        seed: Random seed of python, numpy and torch, in [0, 2**32).
        device: "auto" (cuda when available), "cpu" or "cuda".
        run_dir: Folder of the run: config.yaml, checkpoints/, tensorboard events, results.
        log_every_steps: Scalar logging interval in steps (>= 1).
        image_log_every_steps: Image logging interval in steps (0 = never).
        checkpoint_every_steps: Checkpoint interval in steps (0 = only at epoch ends).
        max_steps: Stop after this many steps (0 = no limit).
        val_every_epochs: Validation interval in epochs (0 = never).
        precision: Autocast precision: fp32 (off), bf16 (CPU or CUDA) or fp16 (CUDA only,
            with a gradient scaler).
        memory_format: Memory layout of the networks' weights and activations: "auto"
            (channels_last on CUDA under bf16/fp16, where tensor-core convolutions want it;
            contiguous otherwise), "contiguous" or "channels_last". The geometry and losses
            do not depend on it (they read any layout).
        sync_batchnorm: Convert BatchNorm layers to SyncBatchNorm under multi-GPU training.
        ddp_timeout_s: Seconds a distributed collective may wait before the run fails.
        max_nonfinite_steps: Abort after this many consecutive steps with a non-finite loss
            (>= 1).
        select_best: How checkpoints/best.pt is chosen among the validated epochs.
            "self_supervised" (default): the lowest validation L_mono + L_homo, both computed
            the same way in every epoch (no M_static, the configured flat mask), so no ground
            truth is used. "val_abs_rel": the lowest metric AbsRel against the validation
            ground truth (uses GT; said in the console, selection.json and best.pt).
    """

    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    run_dir: str = "runs/monopp"
    log_every_steps: int = 250
    image_log_every_steps: int = 1000
    checkpoint_every_steps: int = 1000
    max_steps: int = 0
    val_every_epochs: int = 1
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"
    memory_format: Literal["auto", "contiguous", "channels_last"] = "auto"
    sync_batchnorm: bool = False
    ddp_timeout_s: int = 600
    max_nonfinite_steps: int = 10
    select_best: Literal["self_supervised", "val_abs_rel"] = "self_supervised"


@dataclass(frozen=True)
class Config:
    """The whole configuration of a run.

    Attributes:
        data: Images, camera and augmentation.
        model: The networks.
        loss: Loss hyper-parameters and the flat mask.
        schedule: The training stages with their loss weights.
        optim: The optimiser.
        train: Seed, device, run folder, logging and checkpointing.
    """

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


# ----------------------------------------------------------------------------------------------
# Problems


class _NoValue:
    def __repr__(self) -> str:
        return "<no value>"


NO_VALUE: Any = _NoValue()
"""The ``value`` of a problem that is not about a value (unknown key, missing file)."""


@dataclass(frozen=True)
class ConfigProblem:
    """One thing wrong with a configuration.

    Attributes:
        path: Dotted path of the key (``data.height``), or the file / token at fault.
        value: The offending value, or NO_VALUE when the problem is not about a value.
        expected: What was expected (printed after "expected"), or, without a value, the
            problem itself (``unknown key``).
        suggestion: A close valid alternative ("did you mean"), if any.
    """

    path: str
    value: Any
    expected: str
    suggestion: str | None = None

    def __str__(self) -> str:
        if self.value is NO_VALUE:
            line = f"{self.path}: {self.expected}"
        else:
            shown = repr(self.value)
            shown = shown if len(shown) <= 80 else shown[:77] + "..."
            line = f"{self.path} = {shown}: expected {self.expected}"
        if self.suggestion is not None:
            line += f" (did you mean {self.suggestion!r}?)"
        return line


class ConfigError(ValueError):
    """Raised with every problem of a configuration at once; ``str()`` gives one per line.

    Attributes:
        problems: The problems, in the order they were found.
    """

    def __init__(self, problems: Iterable[ConfigProblem]):
        self.problems: list[ConfigProblem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.problems,)


# ----------------------------------------------------------------------------------------------
# Building a config from a nested mapping, checking types


_INVALID: Any = object()  # returned by _convert for a value that was rejected
_UNION_TYPES = (Union, types.UnionType)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _closest(word: str, candidates: Iterable[str]) -> str | None:
    matches = difflib.get_close_matches(word, list(candidates), n=1)
    return matches[0] if matches else None


def _leaf_paths(cls: type, path: str = "") -> list[str]:
    """Every dotted field path of a config dataclass."""
    out = []
    for name, tp in get_type_hints(cls).items():
        sub = _join(path, name)
        out.extend(_leaf_paths(tp, sub) if is_dataclass(tp) else [sub])
    return out


def _unknown_key(cls: type, path: str, key: str) -> ConfigProblem:
    """An unknown key, with a sibling of a similar name or a field of that name elsewhere."""
    sibling = _closest(key, [f.name for f in fields(cls)])
    if sibling is not None:
        suggestion = _join(path, sibling)
    else:
        elsewhere = [p for p in _leaf_paths(Config) if p.rsplit(".", 1)[-1] == key]
        suggestion = elsewhere[0] if elsewhere else None
    return ConfigProblem(_join(path, key), NO_VALUE, "unknown key", suggestion)


def _describe(tp: Any) -> str:
    """The type ``tp`` in words, as it follows "expected"."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        return f"a list of {_describe(args[0])}"
    if origin in _UNION_TYPES:
        return " or ".join("null" if a is type(None) else _describe(a) for a in args)
    if is_dataclass(tp):
        return "a mapping"
    return {bool: "bool (true or false)"}.get(tp, tp.__name__)


def _build(base: Any, data: Any, path: str, problems: list[ConfigProblem]) -> Any:
    """Overlay the mapping ``data`` onto the config dataclass instance ``base``.

    Keys absent from ``data`` keep the value of ``base``; rejected values too (after their
    problem is recorded), so that building always completes and every problem is found.
    """
    cls = type(base)
    if not isinstance(data, Mapping):
        problems.append(ConfigProblem(path or "config", data, "a mapping"))
        return base
    hints = get_type_hints(cls)
    for key in data:
        if key not in hints:
            problems.append(_unknown_key(cls, path, str(key)))
    changes = {}
    for name, tp in hints.items():
        if name in data:
            value = _convert(data[name], tp, _join(path, name), problems, getattr(base, name))
            if value is not _INVALID:
                changes[name] = value
    return dataclasses.replace(base, **changes)


def _convert(value: Any, tp: Any, path: str, problems: list[ConfigProblem],
             current: Any = None) -> Any:
    """Check ``value`` against the type ``tp``; the converted value, or _INVALID."""
    origin, args = get_origin(tp), get_args(tp)

    def reject(expected: str = _describe(tp), suggestion: str | None = None) -> Any:
        problems.append(ConfigProblem(path, value, expected, suggestion))
        return _INVALID

    if is_dataclass(tp):
        return _build(current if isinstance(current, tp) else tp(), value, path, problems)
    if origin in _UNION_TYPES:  # X | None
        if value is None:
            return None if type(None) in args else reject()
        (inner,) = [a for a in args if a is not type(None)]
        inner_problems: list[ConfigProblem] = []
        result = _convert(value, inner, path, inner_problems, current)
        problems.extend(dataclasses.replace(p, expected=f"{p.expected} or null")
                        if p.path == path else p for p in inner_problems)
        return result
    if origin is Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return value
        words = [a for a in args if isinstance(a, str)]
        return reject(suggestion=_closest(value, words) if isinstance(value, str) else None)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return reject()
        items = [_convert(v, args[0], f"{path}[{i}]", problems) for i, v in enumerate(value)]
        return _INVALID if any(item is _INVALID for item in items) else tuple(items)
    if tp is bool:
        return value if isinstance(value, bool) else reject()
    if tp is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else reject()
    if tp is str:
        return value if isinstance(value, str) else reject()
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            return reject()
        try:
            number = float(value)  # strings too: yaml reads 1e-4 (no dot) as a string
        except ValueError:
            return reject()
        return number if math.isfinite(number) else reject("a finite float")
    raise TypeError(f"config field {path} has an unsupported type {tp!r}")


# ----------------------------------------------------------------------------------------------
# Invariants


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

    check(m.pretrained in ("none", "imagenet") or m.pretrained.endswith(".pth"),
          "model.pretrained", "'none', 'imagenet' or a path ending in .pth",
          _closest(m.pretrained, ["none", "imagenet"]))
    check(m.min_depth > 0, "model.min_depth", "a positive depth in metres")
    check(m.min_depth < m.max_depth, "model.max_depth",
          f"more than model.min_depth ({m.min_depth})", reads=("model.min_depth",))
    check(m.flow_min < 0, "model.flow_min", "a negative flow in pixels")
    check(m.flow_max > 0, "model.flow_max", "a positive flow in pixels")
    in_range("model.num_scales", 1, 4)
    check(m.initial_depth == 0 or m.min_depth < m.initial_depth < m.max_depth,
          "model.initial_depth", "0 or a depth between model.min_depth and model.max_depth",
          reads=("model.min_depth", "model.max_depth"))
    check(m.pose_translation_scale > 0, "model.pose_translation_scale", "a positive factor")
    check(m.pose_rotation_scale > 0, "model.pose_rotation_scale", "a positive factor")

    in_range("loss.ssim_alpha", 0, 1)
    check(lo.disp_smoothness >= 0, "loss.disp_smoothness", "a non-negative weight")
    check(lo.flow_smoothness >= 0, "loss.flow_smoothness", "a non-negative weight")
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

    for name, stage in cfg.schedule.stages:
        check(stage.epochs >= 0, f"schedule.{name}.epochs", "a non-negative number of epochs")
        for weight in ("mono", "res", "pp", "homo", "consist"):
            check(getattr(stage, weight) >= 0, f"schedule.{name}.{weight}",
                  "a non-negative loss weight")

    check(o.batch_size >= 1, "optim.batch_size", "a batch size of at least 1")
    check(o.learning_rate > 0, "optim.learning_rate", "a positive learning rate")
    check(o.weight_decay >= 0, "optim.weight_decay", "a non-negative weight decay")
    check(all(e >= 0 for e in o.lr_milestones) and list(o.lr_milestones) ==
          sorted(set(o.lr_milestones)), "optim.lr_milestones", "increasing epochs >= 0")
    in_range("optim.lr_gamma", 0, 1, "(]")
    check(o.grad_clip >= 0, "optim.grad_clip", "0 (off) or a positive gradient norm")

    check(0 <= t.seed < 2**32, "train.seed", "a seed in [0, 2**32)")
    check(t.log_every_steps >= 1, "train.log_every_steps", "an interval of at least 1 step")
    for name in ("image_log_every_steps", "checkpoint_every_steps", "max_steps",
                 "val_every_epochs"):
        check(getattr(t, name) >= 0, f"train.{name}", "a non-negative number (0 = off)")
    check(t.max_nonfinite_steps >= 1, "train.max_nonfinite_steps", "a count of at least 1")
    check(t.ddp_timeout_s >= 1, "train.ddp_timeout_s", "at least 1 second")
    return problems


# ----------------------------------------------------------------------------------------------
# Public API


def _finish(tree: Any, problems: list[ConfigProblem]) -> Config:
    """Build and validate; raise every problem (earlier ones first) if there are any."""
    cfg = _build(Config(), tree, "", problems)
    problems.extend(_validate(cfg, rejected={p.path for p in problems}))
    if problems:
        raise ConfigError(problems)
    return cfg


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Build a config from a (partial) nested mapping, e.g. the one stored in a checkpoint.

    Args:
        data: Nested mapping of plain values; missing keys take the defaults.

    Returns:
        The validated config.

    Raises:
        ConfigError: With every problem found.
    """
    return _finish(data, [])


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: nested mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_yaml(path: Path, problems: list[ConfigProblem]) -> Mapping[str, Any]:
    """The mapping in one yaml file; {} (with a problem recorded) when it cannot be used."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        problems.append(ConfigProblem(str(path), NO_VALUE, "config file not found"))
        return {}
    except OSError as error:
        problems.append(ConfigProblem(str(path), NO_VALUE, f"cannot read ({error.strerror})"))
        return {}
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else str(path)
        reason = getattr(error, "problem", None) or str(error)
        problems.append(ConfigProblem(where, NO_VALUE, f"invalid yaml ({reason})"))
        return {}
    if data is None:  # an empty file
        return {}
    if not isinstance(data, Mapping):
        problems.append(ConfigProblem(
            str(path), NO_VALUE, f"the top level must be a mapping, not {type(data).__name__}"))
        return {}
    return data


def _parse_override(token: str, problems: list[ConfigProblem]) -> dict[str, Any]:
    """``a.b=value`` as the nested mapping {a: {b: value}}; {} for a malformed token."""
    key, sep, text = token.partition("=")
    keys = key.strip().split(".")
    if not sep or not all(keys):
        problems.append(ConfigProblem("override", token, "key.path=value with a non-empty key"))
        return {}
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        problems.append(ConfigProblem(key.strip(), text, "a yaml value"))
        return {}
    for name in reversed(keys):
        value = {name: value}
    return value


def load_config(paths: Iterable[str | Path] = (), overrides: Iterable[str] = ()) -> Config:
    """Load yaml files (merged left to right), apply ``a.b=value`` overrides, validate.

    Args:
        paths: Yaml files, each a partial nested mapping; later files win.
        overrides: Tokens ``dotted.key=value``, applied last and in order; each value is parsed
            as yaml (``1e-4``, ``[1, 2]``, ``true``, ``null``).

    Returns:
        The validated config.

    Raises:
        ConfigError: With every problem found (files, overrides, keys, types, invariants).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if isinstance(overrides, str):
        overrides = [overrides]
    problems: list[ConfigProblem] = []
    tree: dict[str, Any] = {}
    for path in paths:
        tree = _merge(tree, _read_yaml(Path(path), problems))
    for token in overrides:
        tree = _merge(tree, _parse_override(token, problems))
    return _finish(tree, problems)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A config (or any part of it) as nested plain python values, tuples as lists.

    Args:
        cfg: A config dataclass instance.

    Returns:
        The nested dict; ``config_from_dict`` of it gives ``cfg`` back.
    """
    out: dict[str, Any] = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            value = config_to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


class _Dumper(yaml.SafeDumper):
    """Block-style mappings with the lists on one line (``source_frames: [-1, 1]``)."""


_Dumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data,
                                                         flow_style=True))


def dump_yaml(cfg: Config) -> str:
    """The config as yaml text that ``load_config`` reads back to an equal config.

    Args:
        cfg: The config.

    Returns:
        Yaml text, keys in schema order.
    """
    return yaml.dump(config_to_dict(cfg), Dumper=_Dumper, sort_keys=False)


def _flatten(data: Mapping[str, Any], path: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        sub = _join(path, key)
        out.update(_flatten(value, sub) if isinstance(value, Mapping) else {sub: value})
    return out


def config_diff(a: Config, b: Config) -> list[str]:
    """The dotted paths of the fields whose values differ between two configs.

    Args:
        a: One config.
        b: The other config.

    Returns:
        The sorted dotted paths.
    """
    flat_a, flat_b = _flatten(config_to_dict(a)), _flatten(config_to_dict(b))
    return sorted(k for k in flat_a.keys() | flat_b.keys() if flat_a.get(k) != flat_b.get(k))
