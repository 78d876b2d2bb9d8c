"""L_consist's two normalisations: both scale-free; the log-median one keeps the median."""

import math

import pytest
import torch

from monopp.losses.terms import consistency_loss


def _maps(seed=0):
    g = torch.Generator().manual_seed(seed)
    student = 2.0 + 30.0 * torch.rand(2, 1, 8, 12, generator=g)
    teacher = student * (1.0 + 0.3 * torch.rand(2, 1, 8, 12, generator=g))
    mask = torch.rand(2, 1, 8, 12, generator=g) > 0.2
    return student, teacher, mask


@pytest.mark.parametrize("form", ["mean", "log_median"])
def test_both_forms_are_scale_free_and_zero_for_equal_shapes(form):
    student, teacher, mask = _maps()
    assert consistency_loss(student, 2.5 * student, mask, form).item() < 1e-6
    base = consistency_loss(student, teacher, mask, form).item()
    assert base > 0.01
    assert consistency_loss(7.0 * student, teacher, mask, form).item() == pytest.approx(base, 1e-5)


def test_log_median_form_by_hand():
    # one image, four masked pixels: log depths 0, 1, 2, 4 -> lower median 1; teacher 0, 0, 0, 0
    student = torch.tensor([1.0, math.e, math.e**2, math.e**4]).view(1, 1, 1, 4)
    teacher = torch.full_like(student, 5.0)
    mask = torch.ones_like(student, dtype=torch.bool)
    # centred student: -1, 0, 1, 3 ; centred teacher: 0 -> mean |.| = 5 / 4
    value = consistency_loss(student, teacher, mask, "log_median")
    assert value.item() == pytest.approx(1.25, abs=1e-5)


def test_log_median_gradient_is_the_l1_sign_pattern_in_log_depth():
    # the medians are detached: d/d(log D) = sign(centred difference) / masked pixel count
    student, teacher, mask = _maps(1)
    log_d = student.log().requires_grad_(True)
    consistency_loss(log_d.exp(), teacher, mask, "log_median").backward()
    centred = []
    for d in (student, teacher):
        med = torch.stack([d[b].log()[mask[b]].median() for b in range(2)])
        centred.append(d.log() - med.view(2, 1, 1, 1))
    expected = torch.sign(centred[0] - centred[1]) * mask / mask.sum()
    assert torch.allclose(log_d.grad, expected, atol=1e-7)


def test_unknown_form_is_named():
    student, teacher, mask = _maps()
    with pytest.raises(ValueError, match="log_median"):
        consistency_loss(student, teacher, mask, "median")
