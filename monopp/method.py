"""MonoPP as one module: the networks and the loss of one training step.

``MonoPP.forward(batch, stage)`` runs the pose net, the student, the planar-parallax teacher
and every loss term the stage switches on, and returns a :class:`StepOutput`. The trainer
owns optimisation, freezing, logging and checkpoints; this module owns the method.

Step (DESIGN.md):
 1. T_src_tgt[o] = pose_net(target, source[o]) for every source offset o.
 2. H[o] = road homography(K, T[o], N, h); I_w[o] = source[o] warped by H[o].
 3. student: disparity at 4 scales, upsampled to full resolution, to depth.
 4. teacher: m[o] = flowscale(mono features(target), warping encoder(I_w[o])) -> u_res, gamma,
    D_pp, M_cert (GEOMETRY.md, signed-flow form).
 5. masks: M_auto, M_flat (student depth, detached), M_static (when the stage asks).
 6. terms with a positive weight; loss = sum(weight * term).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from monopp.batch import Batch
from monopp.config import Config, StageConfig
from monopp.geometry import (
    camera_rays,
    epipolar_vector,
    flat_area_mask,
    gamma_to_depth,
    homography,
    pixel_grid,
    road_normal,
    sample,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    source_camera_centre,
    warp_with_depth,
    warp_with_homography,
)
from monopp.geometry.normals import camera_height_ransac, trapezoid_mask
from monopp.geometry.plane import V_MIN
from monopp.losses import (
    certainty_mask,
    coarse_mono_loss,
    consistency_loss,
    edge_aware_smoothness,
    homography_loss,
    mono_loss,
    photometric_error,
    pose_prior_loss,
    pp_loss,
    residual_loss,
    shared_target_statistics,
    static_mask,
)
from monopp.networks import DepthDecoder, FlowscaleDecoder, PoseNet, ResNetEncoder, disp_to_depth
from monopp.networks.precision import Float32

__all__ = ["MonoPP", "StepOutput", "TERM_NAMES"]

TERM_NAMES = ("mono", "res", "pp", "homo", "consist", "smooth_disp", "smooth_flow", "prior")


@dataclass
class TeacherPair:
    """The teacher's outputs for one source at one scale (full resolution).

    Only ``m`` is set at the scales whose geometry no term reads (see
    :attr:`MonoPP.skip_unused_teacher_geometry`); the other fields are None there.
    """

    m: Tensor  # [B,1,H,W] signed flow, pixels
    u_res: Tensor | None = None  # [B,2,H,W]
    gamma: Tensor | None = None  # [B,1,H,W]
    depth_pp: Tensor | None = None  # [B,1,H,W], 0 = invalid
    valid: Tensor | None = None  # [B,1,H,W] bool: gamma valid and the pair moves
    flow_valid: Tensor | None = None  # [B,1,H,W] bool: |v| >= v_min, pair moving (res_mask flow)
    cert: Tensor | None = None  # [B,1,H,W] bool M_cert


@dataclass
class StepOutput:
    """What one forward pass computed: the loss, its terms and the maps worth logging."""

    loss: Tensor
    terms: dict[str, Tensor]
    weights: dict[str, float]
    disp: Tensor  # [B,1,H,W] full-resolution student disparity
    depth: Tensor  # [B,1,H,W] metres
    poses: dict[int, Tensor]
    maps: dict[str, Tensor] = field(default_factory=dict)  # images for TensorBoard (detached)
    moving_fraction: Tensor | float = 0.0  # 0-d tensor: read with the terms, one sync a step
    # pixels (summed over scales and pairs) that the weighted teacher terms L_res and L_pp
    # read: 0 on a step where no pair moves or no flow implies a usable D_pp (0-d tensor)
    teacher_pixels: Tensor | float = 0.0
    # the fraction of the batch's images whose scale-0 M_flat fell back to the trapezoid prior
    # (loss.flat.prior_fallback); NaN on a step without L_homo (0-d tensor)
    flat_prior: Tensor | float = math.nan
    # the teacher's scale-0 outputs per source offset, when the caller asked for the teacher
    # depth (``teacher_depth``): for diagnosis (scripts/teacher_error.py), never for a loss
    teacher_pairs: dict[int, TeacherPair] | None = None


def _epipolar_norm(pixels: Tensor, K: Tensor, T_src_tgt: Tensor) -> Tensor:
    """|v| [B,1,H,W], v = T_z p - (K T)_xy: where the residual flow has a direction."""
    return epipolar_vector(pixels, K, T_src_tgt).norm(dim=1, keepdim=True)


def _upsample(x: Tensor, size: tuple[int, int]) -> Tensor:
    return (
        x
        if x.shape[-2:] == size
        else F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    )


@dataclass(frozen=True)
class _NetworkAutocast:
    """The autocast state of one device type, captured to re-enter it around the networks."""

    device_type: str
    dtype: torch.dtype | None  # None: autocast was off
    cache_enabled: bool = True

    @classmethod
    def ambient(cls, device_type: str) -> _NetworkAutocast:
        """The state active now."""
        if not torch.is_autocast_enabled(device_type):
            return cls(device_type, None)
        return cls(
            device_type, torch.get_autocast_dtype(device_type), torch.is_autocast_cache_enabled()
        )

    def context(self) -> contextlib.AbstractContextManager:
        """A context that turns this state back on (a no-op when autocast was off)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype, cache_enabled=self.cache_enabled)


class MonoPP(nn.Module):
    """The student, the pose net and (optionally) the planar-parallax teacher.

    Args:
        cfg: the resolved config (model and loss sections are read).

    Attributes:
        skip_unused_teacher_geometry: compute the teacher's planar-parallax geometry (u_res,
            gamma, D_pp, M_cert) at scales 1-3 only when L_res or L_pp reads it. Stage 3
            (both weights 0) then needs it at full resolution only, for M_static and
            L_consist; the flow maps of every scale are still computed (the flow smoothness
            term reads them while the teacher trains), so every term is the same either way.
            False computes all.
    """

    skip_unused_teacher_geometry: bool = True

    def __init__(self, cfg: Config):
        super().__init__()
        m = cfg.model
        self.cfg = cfg
        self.scales = tuple(range(m.num_scales))
        self.mono_encoder = ResNetEncoder(m.mono_encoder_layers, m.pretrained)
        self.depth_decoder = DepthDecoder(
            self.mono_encoder.num_ch_enc, self.scales, m.depth_slope_floor
        )
        if m.initial_depth > 0:
            self.depth_decoder.start_at_depth(m.initial_depth, m.min_depth, m.max_depth)
        self.pose_net = PoseNet(
            m.pose_encoder_layers, m.pretrained, m.pose_translation_scale, m.pose_rotation_scale
        )
        if m.initial_speed > 0:
            self.pose_net.start_at_speed(m.initial_speed)
        self.has_teacher = m.teacher
        if m.teacher:
            self.warp_encoder = ResNetEncoder(m.warp_encoder_layers, m.pretrained)
            self.flowscale = FlowscaleDecoder(
                self.mono_encoder.num_ch_enc,
                self.warp_encoder.num_ch_enc,
                m.flow_min,
                m.flow_max,
                self.scales,
            )
        self.frozen_mono_encoder: ResNetEncoder | None = None
        # model.road_normal "learned": a (pitch, roll) correction in radians of every
        # sample's road normal, trained with the rest (L_homo pins it: see road_normal_of)
        self.road_angles = nn.Parameter(torch.zeros(2)) if m.road_normal == "learned" else None
        # model.road_normal "motion": the camera pitch from the direction of travel (a
        # running estimate in radians, NaN until the first moving batch; see update_road_pitch)
        if m.road_normal == "motion":
            self.register_buffer("road_pitch", torch.full((1,), float("nan")))
            # the roll is not in the direction of travel: L_homo learns its correction (roll
            # does not trade off with the translation's length as the pitch does)
            self.road_roll = nn.Parameter(torch.zeros(1))
        else:
            self.road_pitch = None
            self.road_roll = None
        # model.road_normal "depth": the road normal of the plane in the student's depth (a
        # running estimate in the unmirrored camera frame, NaN until the first accepted fit)
        if m.road_normal == "depth":
            self.register_buffer("road_plane_normal", torch.full((3,), float("nan")))
        else:
            self.road_plane_normal = None

    # ----------------------------------------------------------------- the road normal
    def road_normal_of(self, batch: Batch) -> Tensor:
        """[B,3] road normal the step uses: the sample's, corrected by the learned angles.

        The correction adds to the pitch and roll of each sample's normal (N = (cos p sin r,
        cos p cos r, sin p), :func:`monopp.geometry.road_normal`); a mirrored sample has its
        roll mirrored, so its correction's roll changes sign too. L_homo's homography
        H = K (R - t N^T / h) K^-1 depends on N through t N^T / h, whose rows fix both the
        length of t and the direction of N: the normal is learnable from the road alone.
        """
        n = batch.normal
        pitch = torch.asin(n[:, 2].clamp(-1, 1))
        roll = torch.atan2(n[:, 0], n[:, 1])
        if self.road_angles is not None or self.road_pitch is not None:
            sign = 1.0 - 2.0 * batch.flipped.to(n.device, n.dtype)
            # what a learned correction is added to: the data's (unmirrored) pitch and roll,
            # mean of this batch (a camera file's own, which may differ from the config's;
            # kept as a tensor: no device sync in the step)
            self._base_angles = torch.stack([pitch.mean(), (sign * roll).mean()]).detach()
        if self.road_angles is not None:
            return road_normal(pitch + self.road_angles[0], roll + sign * self.road_angles[1])
        if self.road_pitch is not None:
            if not torch.isnan(self.road_pitch).item():  # else the data's until the first
                pitch = self.road_pitch.to(n.dtype).expand_as(pitch)
            return road_normal(pitch, roll + sign * self.road_roll.to(n.dtype))
        if self._plane_normal_ready():
            est = self.road_plane_normal.to(n.dtype).expand_as(n).clone()
            mirrored = batch.flipped.to(n.device)
            est[mirrored, 0] = -est[mirrored, 0]  # a mirrored sample sees the roll mirrored
            return est
        return n

    def _plane_normal_ready(self) -> bool:
        return (
            self.road_plane_normal is not None
            and not torch.isnan(self.road_plane_normal).any().item()
        )

    @torch.no_grad()
    def update_road_plane(
        self,
        depth: Tensor,
        batch: Batch,
        data_normal: Tensor,
        rate: float = 0.05,
        gate_deg: float = 10.0,
    ) -> None:
        """model.road_normal "depth": fold the road plane of one batch's depth into the normal.

        The plane is fitted (:func:`monopp.geometry.normals.camera_height_ransac`, a seeded
        RANSAC then least squares on its inliers) to the student's depth under the trapezoid
        prior of each image. A plane's normal does not change when the depth is scaled, so
        the estimate does not depend on the pose's metric length (which L_homo sets through
        this very normal: the pitch and the length trade off in L_homo, not here). Fits more
        than ``gate_deg`` from the data's normal ``data_normal`` [B,3] (an untrained
        student's fronto-parallel depth, a facade) are not used; mirrored samples are
        unmirrored first. The estimate is a running mean of unit normals (``rate`` per
        batch), a buffer: checkpointed, and broadcast from rank 0 under DDP.
        """
        B, _, H, W = depth.shape
        trapezoid = trapezoid_mask(H, W, tuple(self.cfg.loss.flat.trapezoid), depth.device)
        generator = torch.Generator(device="cpu").manual_seed(0)
        _, normals = camera_height_ransac(
            depth.float().cpu(),
            batch.intrinsics.K.float().cpu(),
            trapezoid.cpu().expand(B, -1, -1, -1),
            normal_prior=data_normal.float().cpu(),
            inlier_threshold=0.01,  # of the median depth: 0.15 m at 15 m, a sidewalk's rise
            generator=generator,
        )
        nominal = data_normal.float().cpu()
        cosine = (normals * nominal).sum(-1)
        keep = torch.isfinite(cosine) & (cosine > math.cos(math.radians(gate_deg)))
        if not bool(keep.any()):
            return
        unmirrored = normals.clone()
        flipped = batch.flipped.cpu()
        unmirrored[flipped, 0] = -unmirrored[flipped, 0]
        mean = unmirrored[keep].mean(0)
        mean = (mean / mean.norm()).to(self.road_plane_normal)
        if not self._plane_normal_ready():
            self.road_plane_normal.copy_(mean)
        else:
            updated = self.road_plane_normal + rate * (mean - self.road_plane_normal)
            self.road_plane_normal.copy_(updated / updated.norm())

    def road_plane_deg(self) -> tuple[float, float] | None:
        """(pitch, roll) in degrees of the depth-plane normal (None: no estimate yet)."""
        if not self._plane_normal_ready():
            return None
        n = self.road_plane_normal.double()
        pitch = math.degrees(math.asin(float(n[2].clamp(-1, 1))))
        roll = math.degrees(math.atan2(float(n[0]), float(n[1])))
        return pitch, roll

    @torch.no_grad()
    def update_road_pitch(self, poses: dict[int, Tensor], rate: float = 0.02) -> None:
        """model.road_normal "motion": fold one batch's direction of travel into the pitch.

        A car moves along its road, so the direction of travel lies in the road plane and the
        road normal is perpendicular to it: a camera pitched down by p sees that direction
        at (0, -sin p, cos p), so p = atan2(-d_y, d_z). d is the sum over the batch of the
        source camera centres (:func:`monopp.geometry.source_camera_centre`), each signed by
        its offset so that all point forwards; scale-free, and it uses only the direction of
        the pose, which L_mono learns without the road. ``poses`` is the pose net's, or the
        batch's two-view estimates (``Batch.pose_prior``, unit translations; rows without an
        estimate are NaN and left out) where the data has them. A batch moving less than
        ``loss.min_translation`` a pair, or whose direction is more than 10 deg off the
        optical axis (a pose net still finding its bearings: with 20 deg, a KITTI clip's
        early poses set the pitch to +18.6 deg), is not used. The estimate is
        a running mean (``rate`` per batch), a buffer: checkpointed, and broadcast from rank
        0 under DDP.
        """
        total, count = None, 0
        for o, T in poses.items():
            T = T.detach().float()
            T = T[torch.isfinite(T).flatten(1).all(1)]  # two-view rows without an estimate
            d = (source_camera_centre(T) * (1.0 if o > 0 else -1.0)).sum(0)
            total = d if total is None else total + d
            count += T.shape[0]
        if count == 0:
            return
        length = float(total.norm())
        if length / count < self.cfg.loss.min_translation:
            return
        if math.degrees(math.acos(max(-1.0, min(1.0, float(total[2]) / length)))) > 10.0:
            return
        pitch = torch.atan2(-total[1], total[2]).reshape(1).to(self.road_pitch)
        if torch.isnan(self.road_pitch).item():
            self.road_pitch.copy_(pitch)
        else:
            self.road_pitch.add_(rate * (pitch - self.road_pitch))

    def road_base_deg(self) -> tuple[float, float] | None:
        """(pitch, roll) in degrees the learned correction was last added to.

        model.road_normal learned or motion: the data's road normal of the last batch,
        unmirrored; None before one.
        """
        base = getattr(self, "_base_angles", None)
        if base is None:
            return None
        pitch, roll = torch.rad2deg(base.float()).tolist()
        return pitch, roll

    def road_correction_deg(self) -> tuple[float, float] | None:
        """The learned (pitch, roll) correction in degrees (None: not model.road_normal learned)."""
        if self.road_angles is None:
            return None
        pitch, roll = torch.rad2deg(self.road_angles.detach().float()).tolist()
        return pitch, roll

    def road_roll_deg(self) -> float | None:
        """The learned roll correction in degrees (model.road_normal motion), else None."""
        if self.road_roll is None:
            return None
        return math.degrees(float(self.road_roll.detach()))

    def road_pitch_deg(self) -> float | None:
        """The pitch from the direction of travel in degrees (None: no estimate).

        Only with model.road_normal "motion", after the first moving batch.
        """
        if self.road_pitch is None or torch.isnan(self.road_pitch).item():
            return None
        return math.degrees(float(self.road_pitch))

    # ----------------------------------------------------------------- the teacher freeze
    @property
    def teacher_frozen(self) -> bool:
        """Whether the teacher has been frozen (stage 3)."""
        return self.frozen_mono_encoder is not None

    def freeze_teacher(self) -> None:
        """Stop the teacher from changing (stage 3).

        No gradients, eval mode (BatchNorm statistics stay), and a frozen snapshot of the mono
        encoder whose features it consumes, so its outputs stop changing while the student's
        encoder keeps learning.
        """
        if not self.has_teacher or self.teacher_frozen:
            return
        self.__dict__.pop("_bf16_cache", None)
        self.frozen_mono_encoder = copy.deepcopy(self.mono_encoder)
        for module in (self.warp_encoder, self.flowscale, self.frozen_mono_encoder):
            module.requires_grad_(False)
            module.eval()

    def train(self, mode: bool = True) -> MonoPP:
        """Train/eval mode; the frozen teacher always stays in eval mode."""
        super().train(mode)
        if self.teacher_frozen:
            for module in (self.warp_encoder, self.flowscale, self.frozen_mono_encoder):
                module.eval()
        return self

    def student_parameters(self) -> list[nn.Parameter]:
        """Parameters trained in every stage (student + pose + a learned road normal)."""
        return [
            *self.mono_encoder.parameters(),
            *self.depth_decoder.parameters(),
            *self.pose_net.parameters(),
            *self.road_parameters(),
        ]

    def road_parameters(self) -> list[nn.Parameter]:
        """The learned road-normal angles (part of ``student_parameters``; may be empty)."""
        return [p for p in (self.road_angles, self.road_roll) if p is not None]

    def teacher_parameters(self) -> list[nn.Parameter]:
        """The teacher's own parameters (warping encoder + flowscale decoder)."""
        if not self.has_teacher:
            return []
        return [*self.warp_encoder.parameters(), *self.flowscale.parameters()]

    # ---------------------------------------------------------------------- inference
    def predict_depth(self, image: Tensor, all_scales: bool = False) -> list[Tensor]:
        """Student depth in metres (full resolution first; only it unless ``all_scales``)."""
        feats = self.mono_encoder(image)
        disps = self.depth_decoder(feats, None if all_scales else (0,))
        size = tuple(image.shape[-2:])
        m = self.cfg.model
        return [
            disp_to_depth(_upsample(d, size), m.min_depth, m.max_depth)
            for d in disps
            if d is not None
        ]

    # ------------------------------------------------------------------- training step
    def forward(
        self,
        batch: Batch,
        stage: StageConfig,
        teacher_depth: bool = False,
        homo_on_prior: bool = False,
    ) -> StepOutput:
        """One training step's forward pass and loss (see the module docstring).

        ``teacher_depth``: also run the teacher when the stage does not need it and return
        the depth M_static and L_consist read (D_pp of the best-fitting pair, 0 = none) as
        ``maps["teacher_depth"]``; the loss and its terms are unchanged (validation uses it
        to measure the teacher).

        ``homo_on_prior``: L_homo on the whole trapezoid prior instead of M_flat (the
        model-selection value: the same pixels in every epoch, never an empty mask).

        Mixed precision: the networks run under the caller's autocast (fp16/bf16) and their
        outputs are cast to float32; the planar-parallax geometry, the warps and the losses
        run in float32 with autocast off (half precision rounds pixel coordinates by pixels
        and overflows K X).
        """
        device_type = batch.target.device.type
        self.__dict__["_network_autocast"] = _NetworkAutocast.ambient(device_type)
        try:
            # every photometric error of the step compares with the one target: its SSIM
            # statistics are computed once (bitwise the same values)
            with torch.autocast(device_type, enabled=False), shared_target_statistics():
                return self._step(batch, stage, teacher_depth, homo_on_prior)
        finally:
            self.__dict__.pop("_network_autocast", None)

    def _networks(self) -> contextlib.AbstractContextManager:
        """The autocast context the networks run in (the one :meth:`forward` was called in)."""
        amp = self.__dict__.get("_network_autocast")
        return amp.context() if amp is not None else contextlib.nullcontext()

    def _step(  # noqa: C901 - the step reads top to bottom
        self,
        batch: Batch,
        stage: StageConfig,
        teacher_depth: bool = False,
        homo_on_prior: bool = False,
    ) -> StepOutput:
        """:meth:`forward` with autocast off (networks excepted)."""
        cfg_m, cfg_l = self.cfg.model, self.cfg.loss
        data_normal = batch.normal
        if self.road_angles is not None or self._plane_normal_ready():
            # every use of the normal below sees the learned / estimated one
            batch = dataclasses.replace(batch, normal=self.road_normal_of(batch))
        target, K = batch.target, batch.intrinsics.K
        normal, height = batch.normal, batch.camera_height
        B, _, H, W = target.shape
        size = (H, W)
        offsets = batch.offsets
        pixels = pixel_grid(H, W, target.device, target.dtype)
        alpha = cfg_l.ssim_alpha
        weights = {
            "mono": stage.mono,
            "res": stage.res,
            "pp": stage.pp,
            "homo": stage.homo,
            "consist": stage.consist,
            "smooth_disp": cfg_l.disp_smoothness,
            "smooth_flow": cfg_l.flow_smoothness,
            "prior": stage.prior,
        }
        use_teacher = self.has_teacher and (
            stage.res > 0
            or stage.pp > 0
            or stage.consist > 0
            or stage.static_mask
            or cfg_l.flow_smoothness > 0
            or teacher_depth
        )
        if not use_teacher or self.teacher_frozen:
            weights["smooth_flow"] = 0.0
        if not self.has_teacher:
            weights.update(res=0.0, pp=0.0, consist=0.0)

        # 1. poses
        # loss.homo_pose_grad "translation": the road homography trains the translation (its
        # metric length) but not the rotation, which L_mono fixes without the road (a
        # turning clip: from a zero pose L_homo prefers no rotation; README "Real video")
        pose_grad = stage.homo_pose_grad
        road_copy = (cfg_l.homo_pose_grad if pose_grad == "default" else pose_grad) == "translation"
        with self._networks():
            if cfg_m.stack_sources:  # one pass over all offsets' pairs
                sources = {o: batch.sources_aug[o] for o in offsets}
                both = self.pose_net.forward_stacked(batch.target_aug, sources, road_copy)
            else:
                args = {o: (batch.target_aug, batch.sources_aug[o], o) for o in offsets}
                both = {
                    o: self.pose_net(*a, road_copy=True) if road_copy else self.pose_net(*a)
                    for o, a in args.items()
                }
        poses = {o: (p[0] if road_copy else p).float() for o, p in both.items()}
        road_poses = {o: p[1].float() for o, p in both.items()} if road_copy else poses
        if self.road_pitch is not None:  # model.road_normal "motion"
            if self.training and torch.is_grad_enabled():
                # the two-view estimates' directions where the data has them (a measurement,
                # there before the pose net has learnt anything), else the pose net's
                self.update_road_pitch(poses if batch.pose_prior is None else batch.pose_prior)
            batch = dataclasses.replace(batch, normal=self.road_normal_of(batch))
            normal = batch.normal
        # Standstill pairs carry no parallax. |T| is metric only once L_homo acts on the pose;
        # before that (warm-up) only exactly-still pairs are dropped (v_min does the rest).
        threshold = cfg_l.min_translation if stage.homo > 0 else 1e-6
        moving = {
            o: (poses[o][:, :3, 3].norm(dim=-1) >= threshold).view(B, 1, 1, 1) for o in offsets
        }

        # 2. road homographies and the homography-warped sources
        homographies = {o: homography(K, road_poses[o], normal, height) for o in offsets}
        warped_h = {o: warp_with_homography(batch.sources[o], homographies[o]) for o in offsets}
        # loss.road_normal_grad "homo": a learned normal is trained by L_homo alone; the
        # teacher (its warped inputs, gamma, D_pp, L_res, M_static) reads it as a constant
        teacher_batch, homographies_t, warped_t = batch, homographies, warped_h
        if cfg_l.road_normal_grad == "homo" and normal.requires_grad:
            teacher_batch = dataclasses.replace(batch, normal=normal.detach())
            homographies_t = {
                o: homography(K, road_poses[o], teacher_batch.normal, height) for o in offsets
            }
            warped_t = {
                o: warp_with_homography(batch.sources[o], homographies_t[o]) for o in offsets
            }

        # 3. student
        with self._networks():
            feats = self.mono_encoder(batch.target_aug)
            disps_native = [d.float() for d in self.depth_decoder(feats) if d is not None]
        disps = [_upsample(d, size) for d in disps_native]
        depths = [disp_to_depth(d, cfg_m.min_depth, cfg_m.max_depth) for d in disps]
        if self.road_plane_normal is not None and self.training and torch.is_grad_enabled():
            # the estimate for the next steps (this one used the running estimate so far)
            self.update_road_plane(depths[0].detach(), batch, data_normal)

        # 4. teacher
        teacher: list[dict[int, TeacherPair]] = []
        if use_teacher:
            every_scale = weights["res"] > 0 or weights["pp"] > 0
            geometry = None if every_scale or not self.skip_unused_teacher_geometry else (0,)
            teacher = self._teacher(
                teacher_batch, feats, poses, homographies_t, moving, pixels, geometry
            )

        # 5-6. masks and terms, averaged over scales
        terms = {name: target.new_zeros(()) for name in TERM_NAMES}
        if weights["prior"] > 0:
            if batch.pose_prior is None:
                raise ValueError(
                    "this stage's prior weight is > 0 but the batch has no pose_prior: build "
                    "the dataset with two_view=monopp.data.loader.two_view_settings(cfg)"
                )
            terms["prior"] = pose_prior_loss(poses, batch.pose_prior)
        static = None
        if use_teacher and (stage.static_mask or stage.consist > 0 or teacher_depth):
            static, depth_pp_best = self._static_mask(
                teacher[0], depths[0].detach(), target, warped_t, alpha
            )
            # Where the teacher has no depth (standstill, epipole, invalid) it cannot call a
            # pixel dynamic: L_mono keeps it; L_consist uses only pixels with a teacher depth.
            keep_for_mono = static | (depth_pp_best <= 0)
        maps: dict[str, Tensor] = {}
        n_scales = len(depths)
        # Shared by every scale: the rays K^-1 p and the auto-mask's identity errors (the
        # unwarped sources do not depend on the depth). L_homo runs once, after the loop.
        rays = camera_rays(batch.intrinsics.inverse, H, W)
        identity = (
            [photometric_error(batch.sources[o], target, alpha) for o in offsets]
            if cfg_l.automask
            else None
        )
        mono_mask = keep_for_mono if (stage.static_mask and static is not None) else None
        flats = []
        flat_prior = target.new_full((), math.nan)
        teacher_pixels = target.new_zeros(())
        for s, depth_s in enumerate(depths):
            warps = [warp_with_depth(batch.sources[o], depth_s, poses[o], K, rays) for o in offsets]
            warped = [w for w, _ in warps]
            value, auto = mono_loss(
                target,
                warped,
                [batch.sources[o] for o in offsets],
                alpha,
                cfg_l.automask,
                mono_mask,
                identity,
                [v for _, v in warps] if cfg_l.mono_out_of_view == "mask" else None,
            )
            terms["mono"] = terms["mono"] + value / n_scales
            # loss.mono_coarse: once, from the full-size depth, at its own weight
            for f in cfg_l.mono_coarse if s == 0 else ():
                value_c = coarse_mono_loss(
                    target,
                    [batch.sources[o] for o in offsets],
                    depth_s,
                    [poses[o] for o in offsets],
                    batch.intrinsics,
                    f,
                    alpha,
                    cfg_l.automask,
                    mono_mask,
                    cfg_l.mono_out_of_view == "mask",
                )
                terms["mono"] = terms["mono"] + cfg_l.mono_coarse_weight * value_c
            image_s = F.interpolate(target, size=disps_native[s].shape[-2:], mode="area")
            terms["smooth_disp"] = (
                terms["smooth_disp"] + edge_aware_smoothness(disps_native[s], image_s) / 2**s
            )
            if weights["homo"] > 0:
                flat, fell_back = flat_area_mask(
                    depth_s.detach(),
                    K,
                    normal,
                    height,
                    n=cfg_l.flat.normal_offset,
                    max_angle_deg=cfg_l.flat.max_angle_deg,
                    max_gamma=cfg_l.flat.max_gamma,
                    trapezoid=cfg_l.flat.trapezoid,
                    rescale_to_height=cfg_l.flat.rescale_to_height,
                    prior_fallback=1.0 if homo_on_prior else cfg_l.flat.prior_fallback,
                    return_fallback=True,
                )
                flats.append(flat)
                if s == 0:
                    maps["flat_mask"] = flat
                    flat_prior = fell_back.float().mean()
            if use_teacher:
                pairs = teacher[s]
                if weights["res"] > 0:
                    synth, valid = [], []
                    by_flow = cfg_l.res_mask == "flow"
                    for o in offsets:
                        sampled, inside = sample(warped_t[o][0], pixels + pairs[o].u_res)
                        synth.append(sampled)
                        valid.append(inside & (pairs[o].flow_valid if by_flow else pairs[o].valid))
                    value_res, _, read = residual_loss(target, synth, valid, alpha)
                    terms["res"] = terms["res"] + value_res / n_scales
                    teacher_pixels = teacher_pixels + read.sum()
                if weights["pp"] > 0:
                    # loss.pp_automask "teacher": D_pp's own M_auto replaces the student's.
                    own_auto = cfg_l.pp_automask == "teacher" and identity is not None
                    warped_pp, valid_pp, masks_pp = [], [], []
                    for j in offsets:
                        ws, vs = [], []
                        for o in offsets:
                            w, v = warp_with_depth(
                                batch.sources[o], pairs[j].depth_pp, poses[o], K, rays
                            )
                            ws.append(w)
                            vs.append(v)
                        warped_pp.append(ws)
                        valid_pp.append(vs)
                        cert = pairs[j].cert if cfg_l.certainty_mask else pairs[j].valid
                        masks_pp.append((cert if own_auto else auto & cert) & pairs[j].valid)
                    own_identity = identity if own_auto else None
                    teacher_pixels = teacher_pixels + sum(mask.sum() for mask in masks_pp)
                    terms["pp"] = (
                        terms["pp"]
                        + pp_loss(target, warped_pp, valid_pp, masks_pp, alpha, own_identity)
                        / n_scales
                    )
            if use_teacher and weights["smooth_flow"] > 0:  # a frozen teacher's stays 0
                sig = [
                    (pairs[o].m / (W / 640.0) - cfg_m.flow_min) / (cfg_m.flow_max - cfg_m.flow_min)
                    for o in offsets
                ]
                terms["smooth_flow"] = terms["smooth_flow"] + sum(
                    edge_aware_smoothness(x, target, normalise=False) for x in sig
                ) / (len(offsets) * 2**s)
            if s == 0:
                maps["auto_mask"] = auto
                if not self.training:
                    # every pixel's min(best warped, best unwarped) error: Monodepth2's loss
                    # before its mask, which a better warp can only lower (validation only)
                    errors = [photometric_error(w, target, alpha) for w in warped]
                    errors += identity or [
                        photometric_error(batch.sources[o], target, alpha) for o in offsets
                    ]
                    maps["mono_all"] = torch.stack(errors).amin(dim=0).detach()
        if flats:  # one pass over the warped sources' errors for the flat masks of all scales
            terms["homo"] = homography_loss(
                target,
                [warped_h[o][0] for o in offsets],
                [warped_h[o][1] for o in offsets],
                flats,
                alpha,
            )
        if static is not None and weights["consist"] > 0:
            consist_mask = static if cfg_l.consist_static_mask else depth_pp_best > 0
            terms["consist"] = consistency_loss(
                depths[0], depth_pp_best.detach(), consist_mask, cfg_l.consist_form
            )

        loss = sum(weights[name] * terms[name] for name in TERM_NAMES if weights[name] > 0)
        if not isinstance(loss, Tensor):
            loss = target.new_zeros((), requires_grad=True)
        o0 = offsets[0]
        maps.update(warped_source=warped_h[o0][0].detach())
        if teacher_depth and static is not None:
            maps["teacher_depth"] = depth_pp_best.detach()
        if use_teacher:
            maps.update(gamma=teacher[0][o0].gamma.detach(), cert_mask=teacher[0][o0].cert)
        if static is not None:
            maps["static_mask"] = static
        moving_fraction = torch.stack([moving[o].float().mean() for o in offsets]).mean()
        return StepOutput(
            loss=loss,
            terms=terms,
            weights=weights,
            disp=disps[0],
            depth=depths[0],
            poses=poses,
            maps=maps,
            moving_fraction=moving_fraction,
            teacher_pixels=teacher_pixels,
            flat_prior=flat_prior,
            teacher_pairs=teacher[0] if teacher_depth and teacher else None,
        )

    def _teacher(
        self, batch, feats, poses, homographies, moving, pixels, geometry_scales=None
    ) -> list[dict[int, TeacherPair]]:
        """Planar-parallax outputs per scale and source (full resolution).

        ``geometry_scales``: the scales that get u_res, gamma, D_pp and M_cert (None = all);
        the others carry the flow map ``m`` only.
        """
        cfg_l = self.cfg.loss
        K, normal, height = batch.intrinsics.K, batch.normal, batch.camera_height
        H, W = batch.target.shape[-2:]
        eps = cfg_l.cert_eps_px * W / 640.0
        per_offset = self._teacher_flow(batch, feats, homographies)
        out: list[dict[int, TeacherPair]] = []
        for s in self.scales:
            pairs = {}
            for o in batch.offsets:
                m = _upsample(per_offset[o][s], (H, W))
                if geometry_scales is not None and s not in geometry_scales:
                    pairs[o] = TeacherPair(m=m)
                    continue
                u_res = signed_flow_to_residual_flow(m, pixels, K, poses[o])
                gamma, valid = signed_flow_to_gamma(m, pixels, K, poses[o], normal, height)
                depth_pp, positive = gamma_to_depth(
                    gamma, pixels, K, normal, height, return_valid=True
                )
                ok = valid & positive & moving[o]
                flow_ok = (  # only loss.res_mask "flow" reads it: no extra work by default
                    _epipolar_norm(pixels, K, poses[o]).ge(V_MIN) & moving[o]
                    if cfg_l.res_mask == "flow"
                    else None
                )
                depth_pp = torch.where(
                    ok, depth_pp.clamp(self.cfg.model.min_depth, self.cfg.model.max_depth), 0
                )
                with torch.no_grad():  # a boolean mask: no graph through its geometry
                    cert = certainty_mask(
                        u_res, depth_pp, pixels, K, poses[o], homographies[o], eps, valid=ok,
                        normal=normal, height=height, flow_px=cfg_l.cert_flow_px * W / 640.0,
                        delta=cfg_l.cert_delta,
                    )  # fmt: skip
                pairs[o] = TeacherPair(
                    m=m, u_res=u_res, gamma=gamma, depth_pp=depth_pp, valid=ok, cert=cert,
                    flow_valid=flow_ok,
                )  # fmt: skip
            out.append(pairs)
        return out

    def _teacher_flow(self, batch, feats, homographies) -> dict[int, list[Tensor | None]]:
        """The teacher's signed flow magnitude per source and decoder scale.

        Training teacher: one warping-encoder pass per source (one over all sources stacked
        along the batch with ``model.stack_sources``), on the student's mono features
        (shared, with gradients unless ``model.teacher_mono_grad`` is off). Frozen teacher
        (stage 3): no gradients, and one pass over all sources stacked along the batch; with
        eval-mode BatchNorm every sample is independent of the others, so this equals the
        per-source passes and runs fewer, larger kernels.
        ``model.frozen_teacher_precision = "bf16"`` runs that pass under bfloat16 autocast.
        """
        W = batch.target.shape[-1]
        warped = {
            o: warp_with_homography(batch.sources_aug[o], homographies[o])[0] for o in batch.offsets
        }
        if not self.teacher_frozen:
            if not self.cfg.model.teacher_mono_grad:  # the teacher's losses leave the student
                feats = [f.detach() for f in feats]
            if not self.cfg.model.stack_sources:
                with self._networks():
                    flows = {
                        o: self.flowscale(feats, self.warp_encoder(warped[o]), W)
                        for o in batch.offsets
                    }
                return {
                    o: [None if f is None else f.float() for f in fs] for o, fs in flows.items()
                }
        n, B = len(batch.offsets), batch.target.shape[0]
        if not self.teacher_frozen:  # model.stack_sources: one pass over all sources
            with self._networks():
                stacked = self.warp_encoder(torch.cat([warped[o] for o in batch.offsets]))
                flows = self.flowscale([f.repeat(n, 1, 1, 1) for f in feats], stacked, W)
            return {
                o: [None if f is None else f[i * B : (i + 1) * B].float() for f in flows]
                for i, o in enumerate(batch.offsets)
            }
        device = batch.target.device
        if self.cfg.model.frozen_teacher_precision == "bf16":
            mono_encoder, warp_encoder, flowscale = self._bf16_teacher(device)
            autocast = torch.autocast(device.type, dtype=torch.bfloat16, cache_enabled=False)
        else:
            mono_encoder, warp_encoder, flowscale = (
                self.frozen_mono_encoder,
                self.warp_encoder,
                self.flowscale,
            )
            autocast = self._networks()
        with torch.no_grad(), autocast:
            mono = mono_encoder(batch.target_aug)
            stacked = torch.cat([warped[o] for o in batch.offsets])
            flows = flowscale([f.repeat(n, 1, 1, 1) for f in mono], warp_encoder(stacked), W)
        return {
            o: [None if f is None else f[i * B : (i + 1) * B].float() for f in flows]
            for i, o in enumerate(batch.offsets)
        }

    def _bf16_teacher(self, device: torch.device) -> tuple[nn.Module, nn.Module, nn.Module]:
        """bfloat16 copies of the frozen teacher's networks (built once per device).

        The weights are cast once (autocast alone would cast them at every call); the flow
        heads stay float32, since the signed flow f_min + (f_max - f_min) * sigmoid is a small
        difference of large numbers that a bf16 logit would round by pixels. The copies are not
        submodules: checkpoints keep the float32 teacher, and :meth:`load_state_dict` and
        :meth:`freeze_teacher` drop them.
        """
        cached = self.__dict__.get("_bf16_cache")
        if cached is not None and cached[0] == device:
            return cached[1]
        mono = copy.deepcopy(self.frozen_mono_encoder).to(device=device, dtype=torch.bfloat16)
        warp = copy.deepcopy(self.warp_encoder).to(device=device, dtype=torch.bfloat16)
        flow = copy.deepcopy(self.flowscale).to(device=device)
        heads = flow.decoder.heads
        for key in list(heads.keys()):
            heads[key] = Float32(heads[key])
        for name, module in flow.decoder.named_children():
            if name != "heads":
                module.to(dtype=torch.bfloat16)
        nets = (mono.eval(), warp.eval(), flow.eval())
        self.__dict__["_bf16_cache"] = (device, nets)
        return nets

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As :meth:`torch.nn.Module.load_state_dict`, dropping the bf16 teacher copies."""
        self.__dict__.pop("_bf16_cache", None)
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def _static_mask(self, pairs, depth_mono, target, warped_h, alpha):
        """M_static from the pair whose residual synthesis fits best, per pixel (scale 0)."""
        H, W = target.shape[-2:]
        pixels = pixel_grid(H, W, target.device, target.dtype)
        errors, candidates = [], []
        for o, pair in pairs.items():
            sampled, inside = sample(warped_h[o][0], pixels + pair.u_res)
            ok = inside & pair.valid
            if self.cfg.loss.certainty_mask:
                ok = ok & pair.cert
            errors.append(
                torch.where(
                    ok,
                    photometric_error(sampled, target, alpha),
                    torch.full_like(ok, 1e3, dtype=target.dtype),
                )
            )
            candidates.append(torch.where(ok, pair.depth_pp, torch.zeros_like(pair.depth_pp)))
        index = torch.cat(errors, dim=1).argmin(dim=1, keepdim=True)
        depth_pp = torch.cat(candidates, dim=1).gather(1, index)
        return static_mask(depth_mono, depth_pp, self.cfg.loss.static_delta), depth_pp


def load_monopp(path, device: str | torch.device = "cpu") -> tuple[MonoPP, Config]:
    """The whole MonoPP of a checkpoint (student, pose net, frozen teacher), in eval mode.

    The weights are those evaluation and inference read (the run's weight average where it
    kept one); the teacher is frozen, as in the distillation stage, whichever stage the
    checkpoint was written in. Diagnosis and reports use it (scripts/demo_report.py,
    scripts/teacher_error.py); training resumes through :meth:`monopp.trainer.Trainer.load`.

    Raises:
        CheckpointError: the file is not a readable monopp checkpoint, or its weights do not
            fit its own config.
    """
    from monopp.config import config_from_dict
    from monopp.utils.checkpoint import CheckpointError, checkpoint_weights, load_checkpoint

    state = load_checkpoint(path, map_location="cpu")
    try:
        cfg = config_from_dict(state["config"])
        weights, _ = checkpoint_weights(state, path)
    except (KeyError, ValueError) as error:
        raise CheckpointError(f"checkpoint '{path}': {error}") from None
    # The weights come from the checkpoint: never fetch pretrained ones to build the nets.
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, pretrained="none"))
    model = MonoPP(cfg)
    if state.get("teacher_frozen"):
        model.freeze_teacher()
    try:
        model.load_state_dict(weights)
    except (KeyError, RuntimeError) as error:  # weights of another config
        first = str(error).strip().splitlines()[-1].strip()
        raise CheckpointError(
            f"checkpoint '{path}' does not match its own config: {first}"
        ) from None
    model.freeze_teacher()  # the distillation stage reads the teacher's frozen encoder copy
    return model.to(device).eval(), cfg
