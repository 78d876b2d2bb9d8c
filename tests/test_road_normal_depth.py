"""model.road_normal depth: the road normal from the plane in the predicted depth, scale-free."""

import math
from pathlib import Path

import pytest
import torch

from monopp.batch import Sample, collate
from monopp.config import load_config
from monopp.data.synthetic import make_scene
from monopp.geometry import road_normal
from monopp.method import MonoPP

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "synthetic_tiny.yaml")
PITCH, ROLL = 2.0, 1.0  # degrees: the true camera; the data says "level"


@pytest.fixture(scope="module")
def scene():
    return make_scene(width=192, height=64, num_frames=3, seed=4, pitch_deg=PITCH, roll_deg=ROLL)


def _model():
    return MonoPP(load_config([TINY], ["model.num_scales=1", "model.road_normal=depth"]))


def _batch(scene, flipped=False):
    img = torch.as_tensor(scene.images[1]).permute(2, 0, 1).float()
    if flipped:
        img = img.flip(-1)
    level = road_normal(0.0, 0.0)[0]
    return collate([Sample(target=img, sources={}, target_aug=img, sources_aug={},
                           K=torch.as_tensor(scene.K).float(), camera_height=float(scene.height),
                           normal=level, flipped=flipped)])  # fmt: skip


def _depth(scene, flipped=False):
    d = torch.as_tensor(scene.depths[1]).float()[None, None]
    return d.flip(-1) if flipped else d


def test_the_plane_of_the_true_depth_gives_the_true_pitch_and_roll_at_any_scale(scene):
    for scale in (1.0, 0.3):  # a depth of the wrong scale has the same plane normal
        model = _model()
        assert model.road_plane_deg() is None
        batch = _batch(scene)
        model.update_road_plane(scale * _depth(scene), batch, batch.normal)
        pitch, roll = model.road_plane_deg()
        assert pitch == pytest.approx(PITCH, abs=0.3) and roll == pytest.approx(ROLL, abs=0.3)
        # the step then uses it (the sample's own normal said level)
        n = model.road_normal_of(batch)
        assert torch.allclose(n, torch.as_tensor(scene.normals[1]).float()[None], atol=0.01)


def test_a_mirrored_sample_gives_the_same_estimate_and_gets_its_mirror(scene):
    model = _model()
    batch = _batch(scene, flipped=True)
    model.update_road_plane(_depth(scene, flipped=True), batch, batch.normal)
    pitch, roll = model.road_plane_deg()
    assert pitch == pytest.approx(PITCH, abs=0.3) and roll == pytest.approx(ROLL, abs=0.3)
    n = model.road_normal_of(batch)[0]
    assert math.degrees(math.atan2(float(n[0]), float(n[1]))) == pytest.approx(-roll, abs=1e-4)


def test_a_depth_without_a_road_is_not_used(scene):
    model = _model()
    batch = _batch(scene)
    model.update_road_plane(torch.full_like(_depth(scene), 3.0), batch, batch.normal)
    assert model.road_plane_deg() is None  # a fronto-parallel wall is 90 deg off: rejected
    assert torch.equal(model.road_normal_of(batch), batch.normal)


def test_the_estimate_is_a_running_mean_and_is_checkpointed(scene):
    model = _model()
    batch = _batch(scene)
    model.update_road_plane(_depth(scene), batch, batch.normal)
    first = model.road_plane_normal.clone()
    tilted = road_normal(math.radians(5.0), 0.0)[0]
    model.road_plane_normal.copy_(tilted)
    model.update_road_plane(_depth(scene), batch, batch.normal, rate=0.5)
    # half way between the 5 deg normal and the fitted one (then renormalised)
    expected = tilted + 0.5 * (first - tilted)
    assert torch.allclose(model.road_plane_normal, expected / expected.norm(), atol=1e-5)
    state = model.state_dict()
    assert torch.equal(state["road_plane_normal"], model.road_plane_normal)
