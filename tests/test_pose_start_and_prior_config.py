"""model.initial_speed (the pose net starts moving straight ahead) and the pose prior's config."""

import pytest
import torch

from monopp.config import ConfigError, load_config
from monopp.method import MonoPP
from monopp.networks import PoseNet
from tests.conftest import TINY_CONFIG


@pytest.mark.parametrize("scale", [0.01, 1.0])
def test_start_at_speed_moves_forwards_with_no_rotation(scale):
    torch.manual_seed(0)
    net = PoseNet(18, "none", translation_scale=scale, rotation_scale=0.1)
    with torch.no_grad():  # a zero last layer: the output is the bias alone
        net.decoder[-1].weight.zero_()
    net.start_at_speed(1.3)
    a, b = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    later = net(a, b, +1)  # T_src_tgt, the source one frame later: points come 1.3 m closer
    earlier = net(a, b, -1)  # the source one frame earlier: 1.3 m further
    for T, tz in ((later, -1.3), (earlier, 1.3)):
        assert torch.allclose(T[:, :3, :3], torch.eye(3).expand(2, 3, 3), atol=1e-6)
        assert torch.allclose(T[:, :3, 3], torch.tensor([0.0, 0.0, tz]).expand(2, 3), atol=1e-5)


def test_the_config_key_reaches_the_pose_net_and_is_checked():
    cfg = load_config([TINY_CONFIG], ["model.initial_speed=0.8", "model.pose_translation_scale=1"])
    bias = MonoPP(cfg).pose_net.decoder[-1].bias
    assert torch.allclose(bias, torch.tensor([0.0, 0, 0, 0, 0, -0.8]))
    # without it the layer keeps PyTorch's default (random) bias
    assert MonoPP(load_config([TINY_CONFIG], [])).pose_net.decoder[-1].bias[:5].abs().sum() > 0
    with pytest.raises(ConfigError, match="model.initial_speed"):
        load_config([TINY_CONFIG], ["model.initial_speed=-1"])
    with pytest.raises(ConfigError, match="schedule.warmup.prior"):
        load_config([TINY_CONFIG], ["schedule.warmup.prior=-0.5"])
    with pytest.raises(ConfigError, match="loss.two_view.ratio"):
        load_config([TINY_CONFIG], ["loss.two_view.ratio=1.5"])


def test_the_pose_prior_settings_come_from_the_config():
    from monopp.data.loader import two_view_settings

    assert two_view_settings(load_config([TINY_CONFIG], [])) is None  # no stage uses it
    cfg = load_config(
        [TINY_CONFIG], ["schedule.homography.prior=0.5", "loss.two_view.features=1500"]
    )
    settings = two_view_settings(cfg)
    assert settings.features == 1500 and settings.ratio == 0.75 and settings.ransac_px == 0.5
    assert settings.detector == "orb"
    sift = two_view_settings(
        load_config([TINY_CONFIG], ["schedule.warmup.prior=1", "loss.two_view.detector=sift"])
    )
    assert sift.detector == "sift"
    with pytest.raises(ConfigError, match="loss.two_view.detector"):
        load_config([TINY_CONFIG], ["loss.two_view.detector=surf"])
    # the Cityscapes reader does not compute the estimates: refused at load, by name
    with pytest.raises(ConfigError, match="data.dataset"):
        load_config([TINY_CONFIG], ["schedule.warmup.prior=1", "data.dataset=cityscapes"])
