"""The pose prior term in closed form: angles, length invariance, missing estimates."""

from __future__ import annotations

import math

import pytest
import torch

from monopp.geometry.pose import axis_angle_to_matrix
from monopp.losses import pose_prior_errors, pose_prior_loss


def pose(axis_angle, t) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64).repeat(len(axis_angle), 1, 1)
    T[:, :3, :3] = axis_angle_to_matrix(torch.as_tensor(axis_angle, dtype=torch.float64))
    T[:, :3, 3] = torch.as_tensor(t, dtype=torch.float64)
    return T


def approx(value):
    return pytest.approx(value, rel=2e-3, abs=2e-6)


def test_errors_are_the_sine_of_the_rotation_and_the_chord_of_the_direction():
    prior = pose([[0.0, -0.04, 0.0]], [[0.0, 0.0, -1.0]])  # a 2.3 deg turn, forward
    for angle in (0.001, 0.02, 0.3):
        for axis in ([1.0, 0.0, 0.0], [0.0, 0.6, 0.8]):
            extra = axis_angle_to_matrix(torch.tensor([axis], dtype=torch.float64) * angle)
            predicted = prior.clone()
            predicted[:, :3, :3] = prior[:, :3, :3] @ extra
            # the direction turned by `angle` about y, and the length 7 m instead of 1
            c, s = math.cos(angle), math.sin(angle)
            predicted[:, :3, 3] = 7.0 * torch.tensor([[-s, 0.0, -c]], dtype=torch.float64)
            e_rot, e_dir, valid = pose_prior_errors(predicted.float(), prior.float())
            assert valid.all()
            assert float(e_rot) == approx(math.sin(angle))
            assert float(e_dir) == approx(2 * math.sin(angle / 2))


def test_the_length_is_free_and_backwards_costs_most():
    prior = pose([[0.0, 0.03, 0.0]], [[0.0, 0.0, -1.0]])
    losses = []
    for length in (0.2, 1.0, 5.0):
        p = prior.clone()
        p[:, :3, 3] *= length
        losses.append(float(pose_prior_loss({1: p.float()}, {1: prior.float()})))
    assert max(losses) < 1e-3  # only the Charbonnier cores (and float32 rounding) remain
    backwards = prior.clone()
    backwards[:, :3, 3] *= -1
    assert float(pose_prior_loss({1: backwards.float()}, {1: prior.float()})) > 1.99


def test_missing_estimates_are_skipped_and_an_empty_batch_is_zero():
    prior = pose([[0.0, 0.03, 0.0], [0.0, -0.02, 0.0]], [[0.0, 0.0, -1.0]] * 2).float()
    predicted = pose([[0.0, 0.0, 0.0]] * 2, [[0.0, 0.0, -1.0]] * 2).float().requires_grad_()
    both = pose_prior_loss({1: predicted}, {1: prior})
    second = prior.clone()
    second[0] = float("nan")
    only_second = pose_prior_loss({1: predicted}, {1: second})
    e_rot, _, _ = pose_prior_errors(predicted[1:], prior[1:])
    only_second, both = float(only_second.detach()), float(both.detach())
    assert only_second == approx(float(e_rot.detach()) - 1e-4)  # Charbonnier: e - eps
    assert both > only_second  # the first pair (0.03 rad off) counted in `both`
    none = torch.full_like(prior, float("nan"))
    empty = pose_prior_loss({1: predicted, -1: predicted}, {1: none, -1: none})
    assert float(empty.detach()) == 0.0
    (grad,) = torch.autograd.grad(empty, predicted)
    assert torch.isfinite(grad).all() and not grad.any()


def test_gradient_is_finite_at_an_exact_match_and_points_to_the_prior():
    prior = pose([[0.01, 0.04, 0.0]], [[0.1, 0.0, -1.0]]).float()
    prior[:, :3, 3] /= prior[:, :3, 3].norm()
    exact = prior.clone().requires_grad_()
    (grad,) = torch.autograd.grad(pose_prior_loss({1: exact}, {1: prior}), exact)
    assert torch.isfinite(grad).all()
    # gradient descent on an axis-angle parameter reaches the prior's rotation
    w = torch.zeros(1, 3, requires_grad=True)
    opt = torch.optim.SGD([w], lr=0.01)
    for _ in range(400):
        T = torch.cat([torch.cat([axis_angle_to_matrix(w), prior[:, :3, 3:]], 2),
                       prior[:, 3:]], 1)  # fmt: skip
        loss = pose_prior_loss({1: T}, {1: prior})
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert torch.allclose(w.detach(), torch.tensor([[0.01, 0.04, 0.0]]), atol=0.003)
