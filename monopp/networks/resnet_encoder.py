"""ResNet feature encoder (torchvision backbone) returning five feature maps."""

from __future__ import annotations

from pathlib import Path

import torch
import torchvision
from torch import Tensor, nn

__all__ = ["ResNetEncoder", "RESNET_CHANNELS"]

RESNET_CHANNELS = {
    18: (64, 64, 128, 256, 512),
    34: (64, 64, 128, 256, 512),
    50: (64, 256, 512, 1024, 2048),
    101: (64, 256, 512, 1024, 2048),
    152: (64, 256, 512, 1024, 2048),
}
_BUILDERS = {
    18: (torchvision.models.resnet18, "ResNet18_Weights"),
    34: (torchvision.models.resnet34, "ResNet34_Weights"),
    50: (torchvision.models.resnet50, "ResNet50_Weights"),
    101: (torchvision.models.resnet101, "ResNet101_Weights"),
    152: (torchvision.models.resnet152, "ResNet152_Weights"),
}
# Input normalisation used by every monopp encoder: (x - 0.45) / 0.225.
MEAN, STD = 0.45, 0.225


def _load_weights(num_layers: int, pretrained: str) -> dict[str, Tensor] | None:
    """ImageNet weights from torchvision, a state dict from a .pth file, or None."""
    if pretrained == "none":
        return None
    if pretrained == "imagenet":
        weights = getattr(torchvision.models, _BUILDERS[num_layers][1]).IMAGENET1K_V1
        return weights.get_state_dict(progress=True)
    path = Path(pretrained)
    if not path.is_file():
        raise FileNotFoundError(f"model.pretrained: weights file '{path}' does not exist")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise ValueError(f"model.pretrained: '{path}' does not hold a state dict")
    return state.get("state_dict", state)


class ResNetEncoder(nn.Module):
    """ResNet-18/34/50/101/152 trunk; ``num_images`` stacked RGB frames as input.

    The forward pass normalises its [0, 1] input as (x - 0.45) / 0.225 and returns the
    features after the stem (stride 2) and after each of the four stages (strides 4-32).
    For several input images the first convolution starts from the 3-channel weights
    repeated and divided by the number of images (when pretrained).

    Args:
        num_layers: 18, 34, 50, 101 or 152.
        pretrained: "none", "imagenet" (torchvision's weights) or a path to a .pth state dict.
        num_images: number of RGB frames concatenated along channels.
    """

    def __init__(self, num_layers: int = 18, pretrained: str = "none", num_images: int = 1):
        super().__init__()
        if num_layers not in _BUILDERS:
            raise ValueError(f"num_layers must be one of {sorted(_BUILDERS)}, got {num_layers}")
        self.num_ch_enc = RESNET_CHANNELS[num_layers]
        self.num_images = num_images
        net = _BUILDERS[num_layers][0](weights=None)
        state = _load_weights(num_layers, pretrained)
        if state is not None:
            net.load_state_dict(state)
        if num_images > 1:
            conv = nn.Conv2d(3 * num_images, 64, kernel_size=7, stride=2, padding=3, bias=False)
            with torch.no_grad():
                conv.weight.copy_(torch.cat([net.conv1.weight] * num_images, dim=1) / num_images)
            net.conv1 = conv
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu)
        self.pool = net.maxpool
        self.layers = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4])

    def forward(self, x: Tensor) -> list[Tensor]:
        """[B, 3 * num_images, H, W] in [0, 1] -> five feature maps (strides 2, 4, 8, 16, 32)."""
        if x.dim() != 4 or x.shape[1] != 3 * self.num_images:
            raise ValueError(
                f"encoder input must be [B,{3 * self.num_images},H,W], got {tuple(x.shape)}"
            )
        features = [self.stem((x - MEAN) / STD)]
        out = self.pool(features[0])
        for layer in self.layers:
            out = layer(out)
            features.append(out)
        return features
