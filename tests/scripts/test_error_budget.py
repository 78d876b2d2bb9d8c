"""scripts/error_budget.py: where L_homo's minimum puts the pose length when an input is off."""

import pytest
import torch
from script_modules import script_module


@pytest.fixture(scope="module")
def budget():
    with script_module("error_budget") as module:
        yield module


def test_the_parabola_finds_a_sampled_minimum(budget):
    values = (budget.GRID - 1.013) ** 2
    assert budget.argmin(values) == pytest.approx(1.013, abs=1e-6)
    assert budget.argmin(budget.GRID) == budget.GRID[0]  # at the edge: the edge


def test_a_wrong_height_moves_the_minimum_by_exactly_its_factor(budget):
    # H = K (R + t n^T / h) K^-1 depends on t / h only: assuming h x 1.05 makes the loss at
    # length a equal the true model's at a / 1.05, so the minimum moves by that factor
    with torch.no_grad():
        scenes = budget._triplets(2, 192, 64)
        exact = budget.budget_row("exact", scenes, "road")
        high = budget.budget_row("high", scenes, "road", height_factor=1.05)
        pitched = budget.budget_row("pitch", scenes, "road", pitch_err=1.0)
    assert 0.9 < exact["a_star"] < 1.1  # the true length, up to the 192x64 sampling
    assert high["a_star"] / exact["a_star"] == pytest.approx(1.05, abs=0.01)
    # a normal tilted 1 deg further down (pitch +1) asks for a shorter translation
    assert pitched["a_star"] < exact["a_star"] - 0.03
    assert exact["mask_not_road"] == 0.0
