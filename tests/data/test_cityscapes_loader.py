import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from monopp.config import DataConfig
from monopp.data.cityscapes import (
    CityscapesEvalDataset,
    CityscapesPreprocessedDataset,
    depth_from_disparity,
    read_cam_txt,
)
from monopp.data.images import DataError
from monopp.data.loader import build_dataset

# the two calibration variants (PROTOCOL F.2), full resolution 2048 x 1024
VARIANT_A = dict(
    fx=2262.52, fy=2265.30, u0=1096.98, v0=513.137, z=1.22, pitch=0.038, baseline=0.209313
)
VARIANT_B = dict(
    fx=2268.36, fy=2225.54, u0=1048.64, v0=519.277, z=1.18, pitch=0.05, baseline=0.222126
)


def closed_form_normal(pitch, roll=0.0):
    """PROTOCOL F.3: the downward road normal (cos p sin r, cos p cos r, sin p)."""
    return torch.tensor(
        [math.cos(pitch) * math.sin(roll), math.cos(pitch) * math.cos(roll), math.sin(pitch)]
    )


def camera_json(path, fx, fy, u0, v0, z, pitch, baseline=0.2, roll=0.0):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        json.dumps(
            {
                "extrinsic": {
                    "baseline": baseline,
                    "pitch": pitch,
                    "roll": roll,
                    "yaw": -0.0195,
                    "x": 1.7,
                    "y": 0.1,
                    "z": z,
                },
                "intrinsic": {"fx": fx, "fy": fy, "u0": u0, "v0": v0},
            }
        )
    )


def write_triplet(root, city, stem, width=64, height=24, K=None):
    """Frames coloured by position: -1 red, 0 green, +1 blue (plus a gradient)."""
    folder = root / city
    folder.mkdir(parents=True, exist_ok=True)
    image = np.zeros((height, 3 * width, 3), np.uint8)
    ramp = np.linspace(0, 100, width).astype(np.uint8)
    for k in range(3):
        image[:, k * width : (k + 1) * width, k] = 200
        image[:, k * width : (k + 1) * width, (k + 1) % 3] = ramp
    Image.fromarray(image).save(folder / f"{stem}.jpg", quality=98)
    K = K if K is not None else [50.0, 0, 31.5, 0, 48.0, 11.5, 0, 0, 1]
    (folder / f"{stem}_cam.txt").write_text(",".join(f"{v:f}" for v in K) + "\n")


def beside(root, city, stem, variant, roll=0.0):
    """The camera json that prepare_cityscapes.py writes beside a triplet."""
    camera_json(root / city / f"{stem}_camera.json", **variant, roll=roll)


@pytest.fixture
def preprocessed(tmp_path):
    """Triplets of a variant-A city (ulm) and a variant-B city (bochum), jsons beside them."""
    write_triplet(tmp_path, "ulm", "ulm_000002_000025")
    write_triplet(tmp_path, "bochum", "bochum_000000_000313")
    beside(tmp_path, "ulm", "ulm_000002_000025", VARIANT_A)
    beside(tmp_path, "bochum", "bochum_000000_000313", VARIANT_B)
    split = tmp_path / "train_files.txt"
    split.write_text("ulm ulm_000002_000025\nbochum bochum_000000_000313\n")
    return tmp_path, split


def test_triplet_thirds_k_and_camera_from_json(preprocessed):
    root, split = preprocessed
    ds = CityscapesPreprocessedDataset(
        root, split, height=12, width=32, flip_prob=0, color_jitter_prob=0
    )
    s = ds[0]
    assert s.target.shape == (3, 12, 32) and set(s.sources) == {-1, 1}
    # the middle third is the target (green), the left the previous frame (red)
    means = {o: img.mean(dim=(1, 2)) for o, img in [(0, s.target), *s.sources.items()]}
    assert means[-1].argmax() == 0 and means[0].argmax() == 1 and means[1].argmax() == 2
    # K in pixels of the 64x24 frame, scaled to 32x12: f/2, (c + 0.5)/2 - 0.5
    assert torch.allclose(s.K, torch.tensor([[25.0, 0, 15.5], [0, 24.0, 5.5], [0, 0, 1]]))


def test_both_variants_load_their_own_height_and_pitch(preprocessed):
    root, split = preprocessed
    ds = CityscapesPreprocessedDataset(root, split, 12, 32, flip_prob=0, color_jitter_prob=0)
    a, b = ds[0], ds[1]
    # variant A: 1.22 m at 0.038 rad, n = (0, cos p, sin p) = (0, 0.999278, 0.037991)
    assert a.camera_height == pytest.approx(1.22, abs=1e-6)
    assert torch.allclose(a.normal, closed_form_normal(0.038), atol=1e-6)
    assert torch.allclose(a.normal, torch.tensor([0.0, 0.999278, 0.037991]), atol=1e-6)
    # variant B: 1.18 m at 0.05 rad, n = (0, 0.998750, 0.049979)
    assert b.camera_height == pytest.approx(1.18, abs=1e-6)
    assert torch.allclose(b.normal, closed_form_normal(0.05), atol=1e-6)
    assert torch.allclose(b.normal, torch.tensor([0.0, 0.998750, 0.049979]), atol=1e-6)
    # the configured camera (the dataset default 1.22 m, 2.18 deg) is used for neither
    assert (a.normal - closed_form_normal(math.radians(2.18))).abs().max() > 1e-5


def test_a_missing_camera_file_is_an_error_naming_it(preprocessed):
    root, split = preprocessed
    (root / "bochum" / "bochum_000000_000313_camera.json").unlink()
    # a json for another frame of the sequence (the raw camera package) is not taken either
    camera_json(
        root / "camera_trainvaltest/camera/train/bochum/bochum_000000_000019_camera.json",
        **VARIANT_B,
    )
    ds = CityscapesPreprocessedDataset(root, split, 12, 32, flip_prob=0, color_jitter_prob=0)
    assert ds[0].camera_height == pytest.approx(1.22)
    missing = root / "bochum" / "bochum_000000_000313_camera.json"
    with pytest.raises(DataError, match="missing camera file") as error:
        ds[1]
    assert str(missing) in str(error.value) and "train_files.txt:2" in str(error.value)
    assert "data.cityscapes_camera" in str(error.value)
    assert ("camera", missing) in ds.required_files(1)


def test_a_camera_file_without_pitch_or_roll_is_an_error(preprocessed):
    root, split = preprocessed
    path = root / "ulm" / "ulm_000002_000025_camera.json"
    data = json.loads(path.read_text())
    del data["extrinsic"]["pitch"], data["extrinsic"]["roll"]
    path.write_text(json.dumps(data))
    ds = CityscapesPreprocessedDataset(root, split, 12, 32)
    with pytest.raises(DataError, match=r"ulm_000002_000025_camera.json has no extrinsic pitch "
                                        r"or roll"):
        ds[0]


def test_stem_json_in_the_camera_folders_is_read(tmp_path):
    # the synthetic layout: camera_trainvaltest/camera/train/<city>/<stem>_camera.json
    write_triplet(tmp_path, "bochum", "bochum_000000_000313")
    camera_json(
        tmp_path / "camera_trainvaltest/camera/train/bochum/bochum_000000_000313_camera.json",
        **VARIANT_B,
    )
    (tmp_path / "s.txt").write_text("bochum bochum_000000_000313\n")
    s = CityscapesPreprocessedDataset(tmp_path, tmp_path / "s.txt", 12, 32, flip_prob=0)[0]
    assert s.camera_height == pytest.approx(1.18)
    assert torch.allclose(s.normal, closed_form_normal(0.05), atol=1e-6)


def test_config_key_uses_the_configured_camera_for_every_image(preprocessed):
    root, split = preprocessed
    (root / "bochum" / "bochum_000000_000313_camera.json").unlink()  # not needed then
    cfg = DataConfig(
        dataset="cityscapes",
        data_path=str(root),
        height=12,
        width=32,
        camera_height=1.5,
        camera_pitch_deg=1.0,
        camera_roll_deg=0.5,
        flip_prob=0.0,
        color_jitter_prob=0.0,
    )
    assert cfg.cityscapes_camera == "per_image"  # the default
    with pytest.raises(DataError, match="bochum_000000_000313_camera.json"):
        build_dataset(cfg, split, "val")[1]
    configured = DataConfig(**{**cfg.__dict__, "cityscapes_camera": "config"})
    ds = build_dataset(configured, split, "val")
    assert isinstance(ds, CityscapesPreprocessedDataset)
    expected = closed_form_normal(math.radians(1.0), math.radians(0.5))
    for s in (ds[0], ds[1]):  # variant A json present, variant B absent: both configured
        assert s.camera_height == pytest.approx(1.5)
        assert torch.allclose(s.normal, expected, atol=1e-6)
    assert [role for role, _ in ds.required_files(1)] == ["triplet", "intrinsics"]
    with pytest.raises(ValueError, match="camera_source must be one of .*'per_image'"):
        CityscapesPreprocessedDataset(root, split, camera_source="json")


def test_flip_mirrors_the_off_centre_principal_point_and_the_roll(tmp_path):
    write_triplet(tmp_path, "bochum", "bochum_000000_000313")
    beside(tmp_path, "bochum", "bochum_000000_000313", VARIANT_B, roll=0.01)
    split = tmp_path / "s.txt"
    split.write_text("bochum bochum_000000_000313\n")
    plain = CityscapesPreprocessedDataset(tmp_path, split, 12, 32, flip_prob=0,
                                          color_jitter_prob=0)[0]
    flipped = CityscapesPreprocessedDataset(tmp_path, split, 12, 32, flip_prob=1,
                                            color_jitter_prob=0)[0]
    # n = (cos p sin r, cos p cos r, sin p) = (0.009987, 0.998700, 0.049979) with r = 0.01
    assert torch.allclose(plain.normal, closed_form_normal(0.05, 0.01), atol=1e-6)
    assert torch.allclose(flipped.normal, closed_form_normal(0.05, -0.01), atol=1e-6)
    assert plain.normal[0].item() == pytest.approx(0.009987, abs=1e-6)
    assert flipped.K[0, 2].item() == pytest.approx(31 - plain.K[0, 2].item())
    assert (flipped.target - plain.target.flip(-1)).abs().max() <= 1 / 255 + 1e-6


def test_variant_a_k_at_512x192(tmp_path):
    # preprocessing scales K by 1024/2048 and 512/1024; the loader by 512/1024 and 192/384
    fx, fy, u0, v0 = (VARIANT_A[k] for k in ("fx", "fy", "u0", "v0"))
    write_triplet(
        tmp_path,
        "aachen",
        "aachen_000000_000019",
        width=1024,
        height=384,
        K=[fx / 2, 0, u0 / 2, 0, fy / 2, v0 / 2, 0, 0, 1],
    )
    beside(tmp_path, "aachen", "aachen_000000_000019", VARIANT_A)
    (tmp_path / "s.txt").write_text("aachen aachen_000000_000019\n")
    s = CityscapesPreprocessedDataset(tmp_path, tmp_path / "s.txt", 192, 512, flip_prob=0)[0]
    assert s.K[0, 0].item() == pytest.approx(565.63, abs=1e-2)
    assert s.K[1, 1].item() == pytest.approx(566.325, abs=1e-2)
    assert s.K[0, 2].item() == pytest.approx((u0 / 2 + 0.5) / 2 - 0.5, abs=1e-3)  # 273.995
    assert s.K[1, 2].item() == pytest.approx((v0 / 2 + 0.5) / 2 - 0.5, abs=1e-3)  # 128.034


def test_preprocessed_errors(preprocessed, tmp_path):
    root, split = preprocessed
    with pytest.raises(ValueError, match="offsets -1 and \\+1 only"):
        CityscapesPreprocessedDataset(root, split, source_frames=(-2, 2))
    (root / "bochum" / "bochum_000000_000313_cam.txt").write_text("1,2,3\n")
    ds = CityscapesPreprocessedDataset(root, split, 12, 32)
    with pytest.raises(
        DataError, match=r"_cam.txt .needed by .*train_files.txt:2.* must hold 9 numbers, got 3"
    ):
        ds[1]
    (root / "ulm" / "ulm_000002_000025.jpg").unlink()
    with pytest.raises(DataError, match=r"missing image .*ulm_000002_000025\.jpg.*:1"):
        ds[0]
    with pytest.raises(DataError, match="missing intrinsics"):
        read_cam_txt(tmp_path / "none_cam.txt")


def test_eval_dataset_crop_k_camera_and_gt(tmp_path):
    # a 64 x 32 "full resolution" test image: rows 24.. are the ego car (cut away)
    city, stem = "bonn", "bonn_000001_000019"
    folder = tmp_path / "leftImg8bit" / "test" / city
    folder.mkdir(parents=True)
    image = np.zeros((32, 64, 3), np.uint8)
    image[:24] = 90
    image[24:] = 250
    Image.fromarray(image).save(folder / f"{stem}_leftImg8bit.png")
    camera_json(
        tmp_path / "camera_trainvaltest/camera/test" / city / f"{stem}_camera.json",
        70.0,
        71.0,
        33.0,
        15.0,
        z=1.22,
        pitch=0.038,
    )
    split = tmp_path / "cityscapes" / "test_files.txt"
    split.parent.mkdir()
    split.write_text(f"{city} {stem}\n")
    gt = np.arange(32 * 64, dtype=np.float32).reshape(32, 64)
    (split.parent / "gt_depths").mkdir()
    np.save(split.parent / "gt_depths" / "000_depth.npy", gt)

    s = CityscapesEvalDataset(tmp_path, split, height=12, width=32)[0]
    assert s.sources == {} and s.target.shape == (3, 12, 32)
    assert (s.target - 90 / 255).abs().max() < 2 / 255  # only the top 3/4 (rows 0..23)
    # K cropped to 64 x 24 (unchanged: top-left crop), scaled by 1/2
    assert torch.allclose(s.K, torch.tensor([[35.0, 0, 16.25], [0, 35.5, 7.25], [0, 0, 1]]))
    assert s.camera_height == pytest.approx(1.22)
    assert torch.allclose(s.normal, torch.tensor([0.0, 0.999278, 0.037991]), atol=1e-6)
    assert s.depth_gt.shape == (1, 24, 64) and torch.equal(s.depth_gt[0], torch.from_numpy(gt[:24]))
    (tmp_path / "camera_trainvaltest/camera/test" / city / f"{stem}_camera.json").unlink()
    with pytest.raises(DataError, match=r"missing camera file .*bonn_000001_000019_camera.json"):
        CityscapesEvalDataset(tmp_path, split, 12, 32)[0]


def test_eval_dataset_variant_b_and_the_config_key(tmp_path):
    city, stem = "bochum", "bochum_000000_000313"
    folder = tmp_path / "leftImg8bit" / "test" / city
    folder.mkdir(parents=True)
    Image.fromarray(np.full((32, 64, 3), 90, np.uint8)).save(folder / f"{stem}_leftImg8bit.png")
    json_path = tmp_path / "camera_trainvaltest/camera/test" / city / f"{stem}_camera.json"
    camera_json(json_path, 70.0, 71.0, 33.0, 15.0, z=1.18, pitch=0.05)
    split = tmp_path / "test_files.txt"
    split.write_text(f"{city} {stem}\n")

    s = CityscapesEvalDataset(tmp_path, split, 12, 32)[0]
    assert s.camera_height == pytest.approx(1.18, abs=1e-6)
    assert torch.allclose(s.normal, torch.tensor([0.0, 0.998750, 0.049979]), atol=1e-6)
    cfg = DataConfig(dataset="cityscapes", data_path=str(tmp_path), height=64, width=128,
                     camera_height=1.5, camera_pitch_deg=1.0, cityscapes_camera="config")
    t = build_dataset(cfg, split, "test")[0]
    assert isinstance(build_dataset(cfg, split, "test"), CityscapesEvalDataset)
    assert t.camera_height == pytest.approx(1.5)
    assert torch.allclose(t.normal, closed_form_normal(math.radians(1.0)), atol=1e-6)
    # K still comes from the json: fx 70 at the 64 px wide crop, x 2 at 128 px
    assert t.K[0, 0].item() == pytest.approx(140.0)
    # per image, a json without roll is refused; the configured camera does not need it
    data = json.loads(json_path.read_text())
    del data["extrinsic"]["roll"]
    json_path.write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"bochum_000000_000313_camera.json has no extrinsic roll"):
        CityscapesEvalDataset(tmp_path, split, 12, 32)[0]
    assert build_dataset(cfg, split, "test")[0].camera_height == pytest.approx(1.5)
    json_path.unlink()
    with pytest.raises(DataError, match=r"missing camera file .*bochum_000000_000313_camera.json"):
        build_dataset(cfg, split, "test")[0]


def test_depth_from_disparity(tmp_path):
    # p = 0 invalid; p = 1 -> d = 0 invalid; p = 257 -> d = 1; p = 513 -> d = 2
    p = np.array([[0, 1, 257, 513]], dtype=np.uint16)
    Image.fromarray(p).save(tmp_path / "d.png")
    depth = depth_from_disparity(tmp_path / "d.png", fx=2262.52, baseline=0.209313)
    fb = 2262.52 * 0.209313
    assert depth.dtype == np.float32
    assert np.allclose(depth, [[0.0, 0.0, fb, fb / 2]], rtol=1e-6)
    with pytest.raises(DataError, match="missing disparity"):
        depth_from_disparity(tmp_path / "none.png", 1.0, 1.0)
