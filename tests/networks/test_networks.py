import pytest
import torch
import torchvision

from monopp.geometry import invert_pose
from monopp.networks import DepthDecoder, FlowscaleDecoder, PoseNet, ResNetEncoder, disp_to_depth


@pytest.mark.parametrize(
    "layers, channels", [(18, (64, 64, 128, 256, 512)), (50, (64, 256, 512, 1024, 2048))]
)
def test_encoder_features_and_decoder_scales(layers, channels):
    torch.manual_seed(0)
    enc = ResNetEncoder(layers).eval()
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        feats = enc(x)
    assert enc.num_ch_enc == channels
    assert [f.shape[1] for f in feats] == list(channels)
    assert [f.shape[-2:] for f in feats] == [(64 // s, 96 // s) for s in (2, 4, 8, 16, 32)]
    dec = DepthDecoder(enc.num_ch_enc).eval()
    with torch.no_grad():
        disps = dec(feats)
        only_full = dec(feats, scales=(0,))
    assert [d.shape for d in disps] == [(2, 1, 64 // 2**s, 96 // 2**s) for s in range(4)]
    assert all(((d > 0) & (d < 1)).all() for d in disps)
    assert torch.equal(only_full[0], disps[0]) and only_full[1:] == [None, None, None]


def test_encoder_normalises_input_and_checks_shape():
    enc = ResNetEncoder(18).eval()
    plain = torchvision.models.resnet18(weights=None)
    plain.load_state_dict(_trunk_state(enc), strict=False)
    plain.eval()
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        ours = enc(x)[0]
        ref = plain.relu(plain.bn1(plain.conv1((x - 0.45) / 0.225)))
    assert torch.allclose(ours, ref, atol=1e-6)
    with pytest.raises(ValueError, match=r"\[B,3,H,W\]"):
        enc(torch.rand(1, 6, 32, 32))


def _trunk_state(enc):
    mapping = {"stem.0": "conv1", "stem.1": "bn1"}
    out = {}
    for k, v in enc.state_dict().items():
        for a, b in mapping.items():
            if k.startswith(a + "."):
                out[b + k[len(a) :]] = v
        if k.startswith("layers."):
            i = int(k.split(".")[1])
            out[f"layer{i + 1}" + k[len(f"layers.{i}") :]] = v
    return out


def test_pretrained_path_and_six_channel_first_conv(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(ref.state_dict(), path)
    enc = ResNetEncoder(18, pretrained=str(path), num_images=2)
    w = enc.stem[0].weight
    assert w.shape == (64, 6, 7, 7)
    assert torch.allclose(w[:, :3], ref.conv1.weight / 2) and torch.allclose(
        w[:, 3:], ref.conv1.weight / 2
    )
    assert torch.equal(enc.layers[3][1].conv2.weight, ref.layer4[1].conv2.weight)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ResNetEncoder(18, pretrained=str(tmp_path / "missing.pth"))


def test_disp_to_depth_range():
    disp = torch.tensor([0.0, 1.0, 0.5])
    depth = disp_to_depth(disp, 0.1, 100.0)
    assert depth[0].item() == pytest.approx(100.0) and depth[1].item() == pytest.approx(0.1)
    assert (1 / depth[2]).item() == pytest.approx((1 / 0.1 + 1 / 100) / 2)
    with pytest.raises(ValueError):
        disp_to_depth(disp, 1.0, 1.0)


def test_flowscale_starts_at_the_road_plane_and_scales_with_width():
    enc = ResNetEncoder(18)
    dec = FlowscaleDecoder(enc.num_ch_enc, enc.num_ch_enc, -100, 100)
    feats = enc(torch.rand(1, 3, 64, 128))
    m = dec(feats, [f.detach() for f in feats], image_width=128)
    assert all(torch.equal(x, torch.zeros_like(x)) for x in m)
    # Range: sigmoid 0 and 1 map to f_min and f_max pixels at 640 px, scaled by W / 640.
    with torch.no_grad():
        dec.decoder.heads["0"].bias.fill_(50.0)
    m = dec(feats, feats, image_width=320)
    assert torch.allclose(m[0], torch.full_like(m[0], 50.0))
    # The head still receives gradient at the zero initialisation.
    dec.decoder.heads["0"].bias.data.zero_()
    dec(feats, feats, image_width=128)[0].sum().backward()
    assert dec.decoder.heads["0"].weight.grad.abs().sum() > 0


def test_pose_net_offset_convention():
    torch.manual_seed(0)
    net = PoseNet(18).eval()
    for p in net.decoder[-1].parameters():  # make the motion large enough to compare
        p.data.mul_(50)
    a, b = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        T_next = net(target=a, source=b, offset=1)  # b later than a: T_b_a
        T_prev = net(target=b, source=a, offset=-1)  # a earlier than b: T_a_b
    assert T_next.shape == (1, 4, 4)
    assert torch.allclose(T_prev, invert_pose(T_next), atol=1e-6)
    assert (T_next[0, :3, 3].abs() > 0).any()
    with pytest.raises(ValueError, match="non-zero"):
        net(a, b, 0)


def test_depth_decoder_can_start_at_a_metric_depth():
    enc = ResNetEncoder(18).eval()
    dec = DepthDecoder(enc.num_ch_enc).eval()
    dec.start_at_depth(10.0, 0.1, 100.0)
    with torch.no_grad():
        depth = disp_to_depth(dec(enc(torch.rand(2, 3, 64, 96)))[0], 0.1, 100.0)
    assert depth.median().item() == pytest.approx(10.0, rel=0.1)


def test_pose_translation_scale_multiplies_only_the_translation():
    torch.manual_seed(0)
    a, b = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    small = PoseNet(18).eval()
    big = PoseNet(18, translation_scale=1.0).eval()
    big.load_state_dict(small.state_dict())
    with torch.no_grad():
        rot_s, t_s = small.motion(a, b)
        rot_b, t_b = big.motion(a, b)
    assert torch.allclose(rot_s, rot_b) and torch.allclose(t_b, 100 * t_s, rtol=1e-5)


def test_live_sigmoid_forward_is_the_sigmoid_and_a_saturated_head_still_learns():
    from monopp.networks.depth_decoder import live_sigmoid

    LIVE_SLOPE = 1e-6
    x = torch.tensor([-200.0, -30.0, -13.0, -4.0, 0.0, 3.0, 16.0, 40.0], requires_grad=True)
    s = live_sigmoid(x, LIVE_SLOPE)
    assert torch.equal(s, torch.sigmoid(x.detach()))
    s.sum().backward()
    slope = torch.sigmoid(x.detach()) * (1 - torch.sigmoid(x.detach()))
    # unchanged where the sigmoid has a slope, the floor where float32 has none left
    inside = slope >= LIVE_SLOPE
    assert torch.equal(x.grad[inside], slope[inside])
    assert torch.equal(x.grad[~inside], torch.full_like(x.grad[~inside], LIVE_SLOPE))
    assert slope[0] == 0 and slope[-1] == 0 and (x.grad > 0).all()
    # without grad mode it is plain torch.sigmoid (inference and export see no custom op)
    with torch.no_grad():
        assert torch.equal(live_sigmoid(x, LIVE_SLOPE), torch.sigmoid(x))
    # a depth decoder whose heads saturated (every pixel at the maximum depth) learns its way
    # back under Adam towards a nearer target; with the plain sigmoid it stays at the bound
    torch.manual_seed(0)
    enc = ResNetEncoder(18).eval()
    with torch.no_grad():
        feats = [f.detach() for f in enc(torch.rand(1, 3, 64, 64))]
    medians = {}
    for name, floor in (("live", LIVE_SLOPE), ("plain", 0.0)):
        torch.manual_seed(1)
        dec = DepthDecoder(enc.num_ch_enc, scales=(0,), slope_floor=floor)
        with torch.no_grad():
            dec.heads["0"].bias.fill_(-40.0)
        assert (disp_to_depth(dec(feats)[0], 0.1, 100.0) > 99.99).all()
        opt = torch.optim.Adam(dec.parameters(), lr=0.5)
        for _ in range(120):
            depth = disp_to_depth(dec(feats, scales=(0,))[0], 0.1, 100.0)
            loss = (torch.log(depth) - torch.log(torch.tensor(10.0))).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        medians[name] = disp_to_depth(dec(feats, scales=(0,))[0], 0.1, 100.0).median().item()
    assert medians["plain"] > 99.99  # dead: the gradient is below Adam's epsilon
    assert medians["live"] < 50.0
    with pytest.raises(ValueError, match="slope_floor"):
        DepthDecoder(enc.num_ch_enc, slope_floor=0.3)
