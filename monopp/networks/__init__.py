"""The networks: ResNet encoders, the depth and flowscale decoders, the pose net."""

from monopp.networks.conv_grad import GemmGradConv2d, use_gemm_weight_grad
from monopp.networks.depth_decoder import DepthDecoder, disp_to_depth
from monopp.networks.flowscale_decoder import FlowscaleDecoder
from monopp.networks.pose_net import PoseNet
from monopp.networks.resnet_encoder import ResNetEncoder

__all__ = [
    "DepthDecoder",
    "FlowscaleDecoder",
    "GemmGradConv2d",
    "PoseNet",
    "ResNetEncoder",
    "disp_to_depth",
    "use_gemm_weight_grad",
]
