"""The configuration schema: the nested frozen dataclasses, each field typed and documented.

The ``Attributes`` of each class are the documentation of its keys (units: lengths in metres,
angles in degrees, flows in pixels at 640 px image width, sizes in pixels). The types are
checked when a config is built (:mod:`monopp.config.build`), the invariants between values
afterwards (:mod:`monopp.config.validate`).
"""

from dataclasses import dataclass, field, fields
from typing import Any, Literal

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
        supersample: s x s colour rays per pixel, in [1, 4] (anti-aliasing; the depth stays
            the pixel centre's). A render at the training size with one ray a pixel aliases
            every edge and texture, which the photometric losses then fit.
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
    supersample: int = 1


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
        depth_slope_floor: Smallest slope s (1 - s) of the disparity sigmoid that the
            backward pass uses (0 <= floor < 0.25; the forward is unchanged). 0 = the plain
            sigmoid, whose gradient is exactly 0 once a head saturates (every pixel at
            max_depth or min_depth: measured after large early steps at high learning rates),
            after which the student never moves again; 1e-6 keeps it learning and touches
            only depths within 0.1% of the bounds (docs/experiments.md).
        initial_speed: Metres per frame straight ahead that the pose net predicts before
            training (its translation bias); 0 = no motion (Monodepth2). On a short clip
            L_homo is flat in the length below about half the true one, so a pose net that
            starts at zero can stay there (README "Real video").
        pose_translation_scale: Multiplier of the pose head's translation output (metres per
            unit); Monodepth2 uses 0.01 for rotation and translation alike.
        pose_rotation_scale: Multiplier of the pose head's axis-angle output (radians per
            unit; Monodepth2: 0.01). A turn of 2.5 deg a frame needs 4.4 units at 0.01.
        road_normal: "given": the road normal comes from the data's pitch and roll.
            "learned": a (pitch, roll) correction of it is trained with the networks (L_homo
            fixes it). "motion": the pitch is the one that puts the direction of travel in
            the road plane (a running estimate, scale-free): the two-view estimates'
            directions (``loss.two_view``; KITTI-layout and folder data), else the pose
            net's; the roll, which the direction of travel does not see, is a learned
            correction of the data's (L_homo; roll does not trade off with the length). "depth":
            pitch and roll from the plane the student's predicted depth puts under the
            trapezoid prior (RANSAC, scale-free, so independent of the pose's length; a
            running estimate once the fitted plane is within 10 deg of the data's normal).
            For a camera whose pitch is unknown; logged per epoch and written to the run
            folder (road_normal.json).
        frozen_teacher_precision: "fp32" or "bf16": precision of the frozen teacher's network
            pass in stage 3 (no gradients; its outputs only feed M_static and L_consist).
            "bf16" runs it under bfloat16 autocast (CPUs with AMX/AVX512-BF16, CUDA).
        teacher_mono_grad: Whether the training teacher's losses (L_res, L_pp, the flow
            smoothness) train the mono encoder whose features it shares (True, the joint
            training); False detaches those features, so only L_mono and L_homo's pose path
            train the student in stages 1-2 and the teacher adapts its own networks.
        stack_sources: Whether the pose net and the training teacher's warping encoder run
            once over all source offsets stacked along the batch (one pass of 2B samples for
            two offsets) instead of once per offset. The same networks and losses; in train
            mode BatchNorm then normalises over the pairs of all offsets together (in eval
            mode the outputs equal the per-offset passes). Fewer, larger kernels: faster on
            a CPU (docs/experiments.md "Fewer, larger passes and a cheaper weight gradient").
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
    depth_slope_floor: float = 0.0
    initial_speed: float = 0.0
    pose_translation_scale: float = 0.01
    pose_rotation_scale: float = 0.01
    road_normal: Literal["given", "learned", "motion", "depth"] = "given"
    frozen_teacher_precision: Literal["fp32", "bf16"] = "fp32"
    teacher_mono_grad: bool = True
    stack_sources: bool = False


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
class TwoViewConfig:
    """The two-view pose estimate behind ``schedule.<stage>.prior``.

    :mod:`monopp.geometry.two_view`: feature matches, essential matrix, rotation and direction.

    Attributes:
        detector: "orb" or "sift" (about 6x slower to detect, 3x more accurate in the
            direction of travel on KITTI: :class:`monopp.geometry.two_view.TwoViewSettings`).
        features: Features detected per native frame (>= 100).
        ratio: Lowe's ratio test of the matches, in (0, 1].
        min_inliers: Fewest RANSAC inliers of an accepted estimate (>= 8).
        min_parallax_px: Smallest median displacement of the inliers in native pixels (>= 0):
            below it the frames barely moved and the direction of travel is undetermined.
        ransac_px: RANSAC threshold of the epipolar error in native pixels (> 0).
    """

    detector: Literal["orb", "sift"] = "orb"
    features: int = 3000
    ratio: float = 0.75
    min_inliers: int = 50
    min_parallax_px: float = 1.0
    ransac_px: float = 0.5


@dataclass(frozen=True)
class LossConfig:
    """Loss hyper-parameters; which terms are on, and their weights, are per stage.

    Attributes:
        ssim_alpha: Weight of the SSIM part of the photometric error, in [0, 1].
        automask: Monodepth2 auto-masking of pixels that the unwarped source explains better.
        mono_out_of_view: What L_mono does with a target pixel that the student's depth and
            pose project outside a source image: "border" (it takes the source's border
            value, as in Monodepth2) or "mask" (that source is not a candidate of the
            pixel's minimum; a pixel outside every source is left out).
        mono_coarse: Downsampling factors (powers of two, each dividing the image size) at
            which L_mono is computed once more and added to it, each at weight
            ``mono_coarse_weight``: the target and the sources area-averaged by the factor,
            the student's full-size depth through its inverse (exact for a plane), the
            intrinsics scaled, the auto-mask of that size; computed once per step whatever
            ``model.num_scales``. A coarse pixel's error trains the depth of all the pixels
            it averages, so a surface whose depth is off by more than its texture's reach (a
            near, plain car body: README "A coarse L_mono") still gets a gradient (empty:
            off, Monodepth2).
        mono_coarse_weight: Weight of each coarse L_mono relative to the full-size one (>= 0).
        certainty_mask: Mask L_pp, and the teacher depths M_static and L_consist read, by
            M_cert (docs/masks.md).
        pp_automask: Which auto-mask masks L_pp: "student" (the student's M_auto of L_mono)
            or "teacher" (D_pp's own reprojection against the unwarped sources, the paper
            appendix's reading). "student" measured better (docs/masks.md).
        res_mask: Which pixels L_res reads: "depth" (the flow implies a valid D_pp: |v| >=
            v_min, 1 + S > 0, D_pp > 0) or "flow" (the flow is defined: |v| >= v_min, the
            pair moving, the sample inside; the paper's L_res over every pixel). Under "depth"
            a pixel whose flow leaves the valid range gets no gradient back, and a flow head
            pushed there everywhere in its first steps never recovers (README "The teacher
            and the distillation, measured").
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
        road_normal_grad: What trains a learned road normal (``model.road_normal`` learned's
            angles, motion's roll): "all" (every term that reads the normal: L_homo, and the
            teacher's homography-warped inputs, gamma and D_pp through L_res / L_pp) or
            "homo" (L_homo alone: the road's own alignment; the teacher sees the normal as a
            constant). No effect with a given normal.
        static_delta: Relative depth disagreement below which a pixel is static (M_static) (> 0).
        min_translation: Pose translation in metres below which a pair contributes nothing to
            the teacher losses (>= 0).
        flat: The flat-area mask.
        two_view: The two-view pose estimate of the pose prior (read only when a stage's
            ``prior`` weight is > 0).
    """

    ssim_alpha: float = 0.85
    automask: bool = True
    mono_out_of_view: Literal["border", "mask"] = "border"
    mono_coarse: tuple[int, ...] = ()
    mono_coarse_weight: float = 1.0
    certainty_mask: bool = True
    pp_automask: Literal["student", "teacher"] = "student"
    res_mask: Literal["depth", "flow"] = "depth"
    consist_static_mask: bool = True
    consist_form: Literal["mean", "log_median"] = "mean"
    disp_smoothness: float = 1e-3
    flow_smoothness: float = 1e-3
    cert_eps_px: float = 5.0
    cert_flow_px: float = 0.5
    cert_delta: float = 0.2
    homo_pose_grad: Literal["full", "translation"] = "full"
    road_normal_grad: Literal["all", "homo"] = "all"
    static_delta: float = 0.2
    min_translation: float = 0.1
    flat: FlatMaskConfig = field(default_factory=FlatMaskConfig)
    two_view: TwoViewConfig = field(default_factory=TwoViewConfig)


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
        prior: Weight of the pose prior (>= 0; not in the paper): the pose net's rotation and
            direction of travel against the classical two-view estimate of each pair
            (``loss.two_view``), never its length, which stays L_homo's: a from-scratch pose
            net on a short turning clip does not find the turn (README "Real video").
        homo_pose_grad: ``loss.homo_pose_grad`` for this stage ("full" or "translation");
            "default" takes the loss's. E.g. "translation" in the warm-up and "full" after
            it (from a zero pose the road loss prefers no rotation, from the true translation
            it pulls the rotation to the true turn); on KITTI_sequence_2 that collapsed or
            reversed the pose on two seeds (docs/experiments.md), so no config uses it.
    """

    epochs: int = 0
    train_teacher: bool = True
    mono: float = 1.0
    res: float = 0.0
    pp: float = 0.0
    homo: float = 0.0
    consist: float = 0.0
    static_mask: bool = False
    homo_pose_grad: Literal["default", "full", "translation"] = "default"
    prior: float = 0.0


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
        road_angle_lr_factor: The learned road normal's angles (``model.road_normal``
            learned: pitch and roll; motion: roll) train at ``learning_rate`` times this
            (> 0). They are two radians among millions of weights: at factor 1 Adam moves
            them ~0.02 deg a step, and on a real clip the pitch was still rising when the
            learning rate decayed (README "Real video").
        warmup_steps: The rate rises linearly over the run's first this many optimiser steps
            (step k, 0-based, trains at ``(k + 1) / warmup_steps`` of the scheduled rate;
            0 = off). Adam's first steps move every weight by about the rate whatever its
            gradient; from scratch at a high rate that can throw the depth head's logits to
            where the sigmoid saturates (README "A depth head that saturated"). Counted in
            steps over the whole run, not restarted at the teacher freeze.
        ema_decay: Keep an exponential moving average of the student's and the pose net's
            weights (0 = off, else in (0, 1)): after every optimiser step
            ``ema = d * ema + (1 - d) * w`` with ``d = min(ema_decay, (1 + n) / (10 + n))``
            after ``n`` updates (the average forgets its first steps quickly). Training itself
            is unchanged (the average is a shadow copy); validation, ``best.pt``, evaluation,
            inference and export use the averaged weights (``--weights raw`` for the trained
            ones); a checkpoint keeps both, so a resume continues exactly.
        hold_idle_teacher: On a step where the teacher's terms (L_res, L_pp) read no pixel
            (no pair moves by ``loss.min_translation``, or no flow implies a usable D_pp),
            leave the teacher's networks (warping encoder, flowscale decoder) and their Adam
            moments untouched instead of stepping them on a zero gradient: Adam's momentum
            alone then moves every weight by about the rate per step, in the direction of
            the last real gradients, and from scratch that ran the flow head's logits to
            where the sigmoid saturates, a teacher that never recovers (README "The teacher
            and the distillation, measured").
    """

    batch_size: int = 12
    learning_rate: float = 1e-4
    weight_decay: float = 0.0
    lr_milestones: tuple[int, ...] = ()
    lr_gamma: float = 0.1
    grad_clip: float = 0.0
    keep_state_at_freeze: bool = False
    road_angle_lr_factor: float = 1.0
    warmup_steps: int = 0
    ema_decay: float = 0.0
    hold_idle_teacher: bool = False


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
        precision: Autocast precision: fp32 (off), bf16 (CPU or CUDA), fp16 (CUDA only,
            with a gradient scaler) or auto: bf16 where the device computes it natively (a
            CUDA GPU with bf16; a CPU with AVX512-BF16 or AMX), fp32 elsewhere (an emulated
            bf16 is several times slower than fp32). The console says what auto chose.
        memory_format: Memory layout of the networks' weights and activations: "auto"
            (channels_last under bf16/fp16, where tensor-core and bf16 CPU convolutions want
            it; contiguous in fp32), "contiguous" or "channels_last". The geometry and losses
            do not depend on it (they read any layout).
        sync_batchnorm: Convert BatchNorm layers to SyncBatchNorm under multi-GPU training.
        ddp_timeout_s: Seconds a distributed collective may wait before the run fails.
        max_nonfinite_steps: Abort after this many consecutive steps with a non-finite loss
            (>= 1).
        collapse_steps: After this many consecutive optimiser steps whose batch median depth
            is within 10% of model.min_depth (on every rank), the student's depth has
            collapsed: every source sample then falls outside the image, no loss has a
            gradient and the run does not recover (README "When the depth collapses"); the
            same at model.max_depth / 1.1 and above (a saturated disparity head). The
            trainer warns once per collapse, or stops (stop_on_collapse). 0 = never checked.
        stop_on_collapse: Stop with an error at a collapse instead of warning: a dead run
            ends in minutes instead of at its last epoch.
        select_best: How checkpoints/best.pt is chosen among the validated epochs.
            "self_supervised" (default): the lowest validation L_mono + L_homo, both computed
            the same way in every epoch (no M_static, the configured flat mask), so no ground
            truth is used. "val_abs_rel": the lowest metric AbsRel against the validation
            ground truth (uses GT; said in the console, selection.json and best.pt).
        conv_weight_grad: "native": every convolution's backward is PyTorch's. "gemm": on
            the CPU in float32 (no autocast), a convolution whose output has at most 16
            positions (a ResNet's last stage at small inputs: 2x6 at 192x64) computes its
            weight gradient as one matrix product with the unfolded input
            (:mod:`monopp.networks.conv_grad`); the same gradient up to float32 round-off,
            several times faster there than oneDNN's. No effect on CUDA, under bf16, or
            outside training.
        keep_freed_memory: On Linux with glibc, malloc keeps freed blocks of up to 32 MiB
            for reuse instead of returning them to the kernel
            (:func:`monopp.utils.host_memory.keep_freed_memory`), so a CPU step reuses its
            buffers instead of page-faulting fresh ones every step (about 15 000 faults a
            step at the demo size). The process keeps its peak memory; the numbers do not
            change. Process-wide, applied when the trainer is built. No effect elsewhere.
    """

    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    run_dir: str = "runs/monopp"
    log_every_steps: int = 250
    image_log_every_steps: int = 1000
    checkpoint_every_steps: int = 1000
    max_steps: int = 0
    val_every_epochs: int = 1
    precision: Literal["fp32", "bf16", "fp16", "auto"] = "fp32"
    memory_format: Literal["auto", "contiguous", "channels_last"] = "auto"
    sync_batchnorm: bool = False
    ddp_timeout_s: int = 600
    max_nonfinite_steps: int = 10
    collapse_steps: int = 20
    stop_on_collapse: bool = False
    select_best: Literal["self_supervised", "val_abs_rel"] = "self_supervised"
    conv_weight_grad: Literal["native", "gemm"] = "native"
    keep_freed_memory: bool = True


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
