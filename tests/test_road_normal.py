"""model.road_normal learned: L_homo alone recovers a camera's unknown pitch and roll."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from monopp.batch import collate
from monopp.config import load_config
from monopp.data.synthetic import make_scene
from monopp.geometry import homography, road_normal, warp_with_homography
from monopp.losses import homography_loss
from monopp.method import MonoPP

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "synthetic_tiny.yaml")
PITCH, ROLL = 2.0, 1.0  # degrees: the true camera, which the data below does not tell


@pytest.fixture(scope="module")
def scene():
    # 3 frames of a camera pitched 2 deg down and rolled 1 deg; road = label 1. At 256x96
    # the photometric minimum sits up to 0.3 deg from the truth (seeds 3-5: pitch 1.70-1.81,
    # roll 0.97-1.47); at 512x160 within 0.12 deg.
    return make_scene(width=512, height=160, num_frames=3, seed=3, pitch_deg=PITCH, roll_deg=ROLL)


def _model():
    cfg = load_config([TINY], ["model.num_scales=1", "model.road_normal=learned"])
    return MonoPP(cfg)


def _batch(scene, flipped=False):
    from monopp.batch import Sample

    def img(k):
        return torch.as_tensor(scene.images[k]).permute(2, 0, 1).float()

    sample = Sample(
        target=img(1),
        sources={-1: img(0), 1: img(2)},
        target_aug=img(1),
        sources_aug={-1: img(0), 1: img(2)},
        K=torch.as_tensor(scene.K).float(),
        camera_height=float(scene.height),
        normal=road_normal(0.0, 0.0)[0],  # "unknown": the level camera's normal
        flipped=flipped,
    )
    return collate([sample])


def test_the_learned_correction_is_added_to_pitch_and_roll_and_mirrors_with_a_flip(scene):
    model = _model()
    with torch.no_grad():
        model.road_angles.copy_(torch.deg2rad(torch.tensor([PITCH, ROLL])))
    n = model.road_normal_of(_batch(scene))
    pitch, roll = torch.deg2rad(torch.tensor([[PITCH], [ROLL]]))
    expected = road_normal(pitch, roll)
    assert torch.allclose(n, expected, atol=1e-6)
    assert torch.allclose(n, torch.as_tensor(scene.normals[1]).float()[None], atol=1e-5)
    mirrored = model.road_normal_of(_batch(scene, flipped=True))
    assert torch.allclose(mirrored, expected * torch.tensor([-1.0, 1.0, 1.0]), atol=1e-6)
    assert model.road_correction_deg() == pytest.approx((PITCH, ROLL), abs=1e-4)
    assert model.road_angles is not None and any(
        p is model.road_angles for p in model.student_parameters()
    )


def test_the_pitch_from_the_two_view_directions_of_a_pitched_camera():
    """model.road_normal motion with Batch.pose_prior: the measured directions, not the net's."""
    from monopp.geometry.two_view import relative_pose

    rows = {-1: [], 1: []}
    for seed in (5, 6):
        s = make_scene(width=640, height=192, num_frames=6, seed=seed, pitch_deg=PITCH,
                       roll_deg=ROLL, moving_objects=0)  # fmt: skip
        images = (np.clip(s.images, 0, 1) * 255).astype(np.uint8)
        for t in range(1, 5):
            for o in (-1, 1):
                T = relative_pose(images[t], images[t + o], s.K)
                rows[o].append(np.full((4, 4), np.nan) if T is None else T)
    rows[1][0] = np.full((4, 4), np.nan)  # a pair without an estimate is left out
    prior = {o: torch.as_tensor(np.stack(v)).float() for o, v in rows.items()}
    cfg = load_config([TINY], ["model.num_scales=1", "model.road_normal=motion"])
    model = MonoPP(cfg)
    model.update_road_pitch(prior)
    # measured: 1.95 deg from 15 ORB estimates at 640x192 (each within about 1 deg)
    assert model.road_pitch_deg() == pytest.approx(PITCH, abs=0.3)
    # no estimate at all: nothing changes
    before = model.road_pitch_deg()
    model.update_road_pitch({o: torch.full((2, 4, 4), float("nan")) for o in (-1, 1)})
    assert model.road_pitch_deg() == before


def test_motion_reads_the_two_view_estimates_where_the_data_has_them(tmp_path):
    from monopp.data.loader import two_view_settings

    assert two_view_settings(load_config([TINY], [])) is None
    motion = load_config([TINY], ["model.road_normal=motion", "data.dataset=kitti"])
    assert two_view_settings(motion) is not None
    folder = load_config([TINY], ["model.road_normal=motion", "data.dataset=folder"])
    assert two_view_settings(folder) is not None
    # Cityscapes has no estimates: "motion" falls back to the pose net's directions there
    city = ["model.road_normal=motion", "data.dataset=cityscapes", f"data.data_path={tmp_path}"]
    city = load_config([TINY], city)
    assert two_view_settings(city) is None


def test_the_base_the_correction_is_added_to_is_the_data_s_own_camera(scene):
    # a camera file with its own pitch / roll (here 0.5 / -0.3 deg): the run folder's
    # road_normal.json reports base + correction, the base unmirrored
    model = _model()
    assert model.road_base_deg() is None  # before any batch
    own = road_normal(torch.tensor([0.5]).deg2rad(), torch.tensor([-0.3]).deg2rad())[0]
    for flipped in (False, True):
        batch = _batch(scene, flipped=flipped)
        mirror = torch.tensor([-1.0, 1.0, 1.0]) if flipped else torch.ones(3)
        batch = dataclasses.replace(batch, normal=(own * mirror)[None])
        model.road_normal_of(batch)
        assert model.road_base_deg() == pytest.approx((0.5, -0.3), abs=1e-4)


def _scaled(T, s):
    """T with its translation multiplied by s (differentiable in s)."""
    column = torch.cat([T[:, :3, 3:] * s, T[:, 3:, 3:]], dim=1)
    return torch.cat([T[:, :, :3], column], dim=2)


def _fit(scene, free_scale: bool, steps: int = 150, motion_pitch: float | None = None):
    """Minimise L_homo on the GT road over the angles (and the translation's length).

    ``motion_pitch``: model.road_normal motion with this pitch estimate (degrees): only the
    roll correction is trained.
    """
    if motion_pitch is None:
        model = _model()
        angles = model.road_angles
    else:
        model = MonoPP(load_config([TINY], ["model.num_scales=1", "model.road_normal=motion"]))
        model.road_pitch.fill_(math.radians(motion_pitch))
        angles = model.road_roll
    batch = _batch(scene)
    road = torch.as_tensor(scene.labels[1] == 1)[None, None]
    poses = {o: torch.as_tensor(scene.relative_pose(1 + o, 1)).float()[None] for o in (-1, 1)}
    log_scale = torch.zeros(1, requires_grad=True)
    params = [angles, *([log_scale] if free_scale else [])]
    optimiser = torch.optim.Adam(params, lr=2e-3)
    for _ in range(steps):
        optimiser.zero_grad()
        normal = model.road_normal_of(batch)
        warped, valid = [], []
        for o, T in poses.items():
            T = _scaled(T, log_scale.exp())
            H = homography(batch.intrinsics.K, T, normal, batch.camera_height)
            w, v = warp_with_homography(batch.sources[o], H)
            warped.append(w)
            valid.append(v)
        loss = homography_loss(batch.target, warped, valid, [road], 0.85)
        loss.backward()
        optimiser.step()
    if motion_pitch is not None:
        return (model.road_pitch_deg(), model.road_roll_deg()), float(log_scale.detach().exp())
    return model.road_correction_deg(), float(log_scale.detach().exp())


def test_motion_learns_the_roll_that_the_direction_of_travel_does_not_see(scene):
    model = MonoPP(load_config([TINY], ["model.num_scales=1", "model.road_normal=motion"]))
    assert any(p is model.road_roll for p in model.student_parameters())
    assert "road_roll" in model.state_dict()
    # the pitch from the direction of travel, the data's roll (level): L_homo on the road at
    # the true pose moves the roll correction to the camera's 1 deg (measured: 1.09)
    (pitch, roll), _ = _fit(scene, free_scale=False, motion_pitch=PITCH)
    assert pitch == pytest.approx(PITCH)
    assert roll == pytest.approx(ROLL, abs=0.3)


def test_l_homo_recovers_pitch_and_roll_with_the_true_pose(scene):
    (pitch, roll), _ = _fit(scene, free_scale=False)
    assert pitch == pytest.approx(PITCH, abs=0.3)
    assert roll == pytest.approx(ROLL, abs=0.3)


@pytest.mark.slow
def test_l_homo_recovers_the_angles_and_the_translation_length_together(scene):
    # pitch and the translation's length trade off along the road's flow (measured: pitch
    # 1.68 deg with the length free, 1.88 with it fixed): a looser bound than the angles alone
    (pitch, roll), scale = _fit(scene, free_scale=True, steps=250)
    assert pitch == pytest.approx(PITCH, abs=0.4)
    assert roll == pytest.approx(ROLL, abs=0.3)
    assert scale == pytest.approx(1.0, abs=0.05)


def test_the_pitch_from_the_direction_of_travel_on_a_pitched_camera():
    """model.road_normal motion: the true poses of a 2 deg pitched, 1 deg rolled camera."""
    scene = make_scene(width=128, height=64, num_frames=6, seed=5, pitch_deg=PITCH, roll_deg=ROLL)
    cfg = load_config([TINY], ["model.num_scales=1", "model.road_normal=motion"])
    model = MonoPP(cfg)
    assert model.road_pitch_deg() is None  # no estimate before a moving batch
    for t in range(1, 5):
        poses = {o: torch.as_tensor(scene.relative_pose(t + o, t)).float()[None] for o in (-1, 1)}
        model.update_road_pitch(poses)
    assert model.road_pitch_deg() == pytest.approx(PITCH, abs=0.1)
    # the step's normal: that pitch, with the sample's own roll
    batch = _batch(scene)
    batch.normal = road_normal(0.0, torch.deg2rad(torch.tensor([ROLL])))
    n = model.road_normal_of(batch)
    assert torch.allclose(n, torch.as_tensor(scene.normals[1]).float()[None], atol=2e-3)
    # a standing car tells nothing: the estimate stays
    still = {o: torch.eye(4)[None] for o in (-1, 1)}
    before = model.road_pitch_deg()
    model.update_road_pitch(still)
    assert model.road_pitch_deg() == before
    assert "road_pitch" in model.state_dict()  # checkpointed with the model
