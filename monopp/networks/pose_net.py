"""Relative pose from two frames: a 6-channel ResNet encoder and a small pose decoder."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from monopp.geometry import axis_angle_to_matrix, invert_pose, make_pose
from monopp.networks.resnet_encoder import ResNetEncoder

__all__ = ["PoseNet"]

# Output scaling that keeps the initial motion small (the Monodepth2 convention).
POSE_SCALE = 0.01


class PoseNet(nn.Module):
    """Predict T_src_tgt for a (target, source) pair.

    The frames are fed in temporal order (earlier, later) and the network predicts the motion
    T_later_earlier as axis-angle + translation; for a source before the target that is
    T_tgt_src and it is inverted in closed form, so the output is always T_src_tgt (the
    transform that maps target points into the source frame, GEOMETRY.md).

    Args:
        num_layers: ResNet depth of the encoder (paper: 18).
        pretrained: "none", "imagenet" or a .pth path (see :class:`ResNetEncoder`).
        translation_scale: metres per unit of the translation output.
        rotation_scale: radians per unit of the axis-angle output.
    """

    def __init__(
        self,
        num_layers: int = 18,
        pretrained: str = "none",
        translation_scale: float = POSE_SCALE,
        rotation_scale: float = POSE_SCALE,
    ):
        super().__init__()
        self.translation_scale = float(translation_scale)
        self.rotation_scale = float(rotation_scale)
        self.encoder = ResNetEncoder(num_layers, pretrained, num_images=2)
        ch = self.encoder.num_ch_enc[-1]
        self.decoder = nn.Sequential(
            nn.Conv2d(ch, 256, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(256, 6, 1),
        )

    def start_at_speed(self, speed: float) -> None:
        """Start at ``speed`` metres per frame straight ahead (the output layer's bias).

        Forward motion brings points closer: T_later_earlier has t_z = -speed. The other five
        outputs get a zero bias (no rotation, no sideways or vertical motion).
        """
        with torch.no_grad():
            self.decoder[-1].bias.zero_()
            self.decoder[-1].bias[5] = -float(speed) / self.translation_scale

    def motion(self, earlier: Tensor, later: Tensor) -> tuple[Tensor, Tensor]:
        """Axis-angle [B,3] and translation [B,3] of T_later_earlier."""
        features = self.encoder(torch.cat([earlier, later], dim=1))
        out = self.decoder(features[-1]).mean(dim=(2, 3))
        return self.rotation_scale * out[:, :3], self.translation_scale * out[:, 3:]

    def forward(
        self, target: Tensor, source: Tensor, offset: int, road_copy: bool = False
    ) -> Tensor | tuple[Tensor, Tensor]:
        """T_src_tgt [B,4,4] for the source at temporal ``offset`` (non-zero) from the target.

        ``road_copy``: also return the same pose built from a detached rotation, (T, T_road):
        T_road's gradient reaches the translation output only (for a source before the
        target the inverted translation -R^T t mixes both, so detaching after the inversion
        would not do). One network pass either way.
        """
        if offset == 0:
            raise ValueError("offset must be non-zero: 0 is the target frame itself")
        earlier, later = (source, target) if offset < 0 else (target, source)
        axis_angle, translation = self.motion(earlier, later)

        def pose(rotation: Tensor) -> Tensor:
            T_later_earlier = make_pose(axis_angle_to_matrix(rotation), translation)
            return invert_pose(T_later_earlier) if offset < 0 else T_later_earlier

        if not road_copy:
            return pose(axis_angle)
        return pose(axis_angle), pose(axis_angle.detach())

    def forward_stacked(
        self, target: Tensor, sources: dict[int, Tensor], road_copy: bool = False
    ) -> dict[int, Tensor | tuple[Tensor, Tensor]]:
        """:meth:`forward` for every offset of ``sources`` in one network pass.

        The pairs of all offsets (each in temporal order) are stacked along the batch, so the
        encoder runs once on n x B samples. In eval mode the result equals the per-offset
        calls; in train mode BatchNorm normalises over all pairs together.
        """
        if not sources or 0 in sources:
            raise ValueError(f"offsets must be non-zero and at least one, got {sorted(sources)}")
        offsets = list(sources)
        pairs = [(sources[o], target) if o < 0 else (target, sources[o]) for o in offsets]
        axis_angle, translation = self.motion(
            torch.cat([e for e, _ in pairs]), torch.cat([lt for _, lt in pairs])
        )
        B = target.shape[0]
        out: dict[int, Tensor | tuple[Tensor, Tensor]] = {}
        for i, o in enumerate(offsets):
            aa, t = axis_angle[i * B : (i + 1) * B], translation[i * B : (i + 1) * B]

            def pose(rotation: Tensor, t: Tensor = t, o: int = o) -> Tensor:
                T_later_earlier = make_pose(axis_angle_to_matrix(rotation), t)
                return invert_pose(T_later_earlier) if o < 0 else T_later_earlier

            out[o] = (pose(aa), pose(aa.detach())) if road_copy else pose(aa)
        return out
