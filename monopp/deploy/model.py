"""The deployed student: :class:`DepthModel` and :func:`load_depth_model`.

Evaluation, inference and ONNX export all go through :func:`load_depth_model`, so the model
settings (encoder depth, size, depth range) always come from the checkpoint itself, and so does
the camera the student was trained with (``model.training_camera``, see
:mod:`monopp.deploy.camera`). How the student is run (precision, memory format) is
:mod:`monopp.deploy.paths`.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from monopp.config import Config, config_from_dict
from monopp.networks import DepthDecoder, ResNetEncoder, disp_to_depth
from monopp.utils.checkpoint import CheckpointError, checkpoint_weights, load_checkpoint

__all__ = ["DepthModel", "load_depth_model"]


class DepthModel(nn.Module):
    """ResNet encoder + depth decoder: an RGB image in [0, 1] to depth in metres.

    Only the full-resolution output is computed (the training-time scales 1-3 are skipped).

    Args:
        num_layers: ResNet depth of the encoder.
        min_depth: depth at disparity 1 (metres).
        max_depth: depth at disparity 0 (metres).
        height: the input height the model was trained at.
        width: the input width the model was trained at.
        num_scales: decoder heads the checkpoint has (only scale 0 is evaluated).
    """

    def __init__(
        self,
        num_layers: int,
        min_depth: float,
        max_depth: float,
        height: int,
        width: int,
        num_scales: int = 4,
    ):
        super().__init__()
        self.mono_encoder = ResNetEncoder(num_layers, "none")
        self.depth_decoder = DepthDecoder(
            self.mono_encoder.num_ch_enc, scales=tuple(range(num_scales))
        )
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.height, self.width = int(height), int(width)

    def disparity(self, image: Tensor) -> Tensor:
        """[B,3,H,W] -> sigmoid disparity [B,1,H,W] at the input size."""
        disp = self.depth_decoder(self.mono_encoder(image), scales=(0,))[0]
        if disp.shape[-2:] != image.shape[-2:]:
            disp = F.interpolate(disp, size=image.shape[-2:], mode="bilinear", align_corners=False)
        return disp

    def forward(self, image: Tensor) -> Tensor:
        """[B,3,H,W] RGB in [0, 1] -> depth [B,1,H,W] in metres."""
        return disp_to_depth(self.disparity(image), self.min_depth, self.max_depth)


def load_depth_model(
    path: str | Path, device: str | torch.device = "cpu", weights: str = "auto"
) -> tuple[DepthModel, Config]:
    """The student of a monopp checkpoint, in eval mode, and the run's config.

    ``weights`` (:data:`monopp.utils.checkpoint.WEIGHTS_CHOICES`): ``auto`` takes the run's
    weight average where it kept one (``optim.ema_decay``), ``ema`` / ``raw`` choose.
    The model also carries ``checkpoint_info`` (epoch, step, how best.pt was selected, which
    weights) and ``training_camera`` (the camera the checkpoint stores, see
    :func:`monopp.deploy.camera.training_camera`; None for most datasets).

    Raises:
        CheckpointError: the file is not a readable monopp checkpoint or lacks the student.
    """
    state = load_checkpoint(path, map_location="cpu")
    try:
        cfg = config_from_dict(state["config"])
    except Exception as exc:  # noqa: BLE001 - any config problem means the same here
        raise CheckpointError(f"checkpoint '{path}' holds an unreadable config: {exc}") from None
    m = cfg.model
    model = DepthModel(
        m.mono_encoder_layers,
        m.min_depth,
        m.max_depth,
        cfg.data.height,
        cfg.data.width,
        num_scales=m.num_scales,
    )
    tensors, which = checkpoint_weights(state, path, weights)
    student = {
        k: v for k, v in tensors.items() if k.startswith(("mono_encoder.", "depth_decoder."))
    }
    try:
        missing, unexpected = model.load_state_dict(student, strict=False)
    except RuntimeError as exc:  # tensors of the wrong shape: weights of another config
        first = str(exc).strip().splitlines()[-1].strip()
        raise CheckpointError(
            f"checkpoint '{path}' does not match its config's {m.mono_encoder_layers}-layer "
            f"student (model.mono_encoder_layers, model.num_scales): {first}"
        ) from None
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint '{path}' does not match a {m.mono_encoder_layers}-layer student "
            f"(missing {len(missing)} tensors, e.g. {missing[:2]})"
        )
    # which training state this is, and how it was chosen (best.pt: trainer's selection record)
    model.checkpoint_info = {
        "epoch": state.get("epoch"),
        "epoch_step": state.get("epoch_step"),
        "step": state.get("step"),
        "selection": state.get("selection"),
        "weights": which,
    }
    # the camera of a folder-trained checkpoint (monopp.deploy.camera.training_camera), or None
    camera = state.get("camera")
    model.training_camera = camera if isinstance(camera, dict) else None
    return model.to(device).eval(), cfg
