"""L_mono on a hand-built two-source case: the per-pixel minimum over sources, Monodepth2's
auto-mask rule (best warped < best unwarped, ties masked), and an extra mask (M_static).

Pure L1 (alpha 0) on 2 x 3 images whose errors are exact binary fractions, so every value
below is exact in float32; each pixel is chosen so that a mean over sources (of the warped
or of the unwarped errors) gives another answer.
"""

import pytest
import torch

from monopp.losses import automask, mono_loss, photometric_error

# per pixel (row-major, 2 x 3): error of warped source a, b; of unwarped source a, b
E_A = [0.125, 0.5, 0.25, 0.0625, 0.5, 0.25]
E_B = [0.5, 0.125, 0.25, 0.5, 0.5, 0.75]
I_A = [0.25, 0.25, 0.25, 0.5, 0.75, 0.5]
I_B = [0.25, 0.25, 0.5, 0.03125, 0.75, 0.5]
# p0: a wins (0.125 < 0.25); p1: b wins; p2: tie 0.25 = 0.25, masked; p3: 0.0625 loses to the
# unwarped b (0.03125), masked; p4: 0.5 < 0.75; p5: a wins, 0.25 < 0.5.
KEEP = [True, True, False, False, True, True]
TARGET = 0.25


def image(errors, below=()):
    """[1,3,2,3] at TARGET +- error (minus at the pixels in ``below``): |image - target| = e."""
    sign = torch.tensor([-1.0 if i in below else 1.0 for i in range(6)])
    values = TARGET + sign * torch.tensor(errors)
    return values.view(1, 1, 2, 3).expand(1, 3, 2, 3).contiguous()


@pytest.fixture()
def case():
    target = torch.full((1, 3, 2, 3), TARGET)
    warped = [image(E_A, below=(0, 2, 3, 5)), image(E_B, below=(1,))]
    sources = [image(I_A, below=(0, 1)), image(I_B, below=(3,))]
    return target, warped, sources


def grid(values, dtype=torch.float32):
    return torch.tensor(values, dtype=dtype).view(1, 1, 2, 3)


def test_the_case_is_what_it_says(case):
    target, warped, sources = case
    for x, e in zip([*warped, *sources], [E_A, E_B, I_A, I_B], strict=True):
        assert torch.equal(photometric_error(x, target, alpha=0.0), grid(e))


def test_automask_rule_best_warped_beats_best_unwarped_and_ties_are_masked(case):
    target, warped, sources = case
    errors = [photometric_error(x, target, 0.0) for x in warped]
    identity = [photometric_error(x, target, 0.0) for x in sources]
    assert torch.equal(automask(errors, identity), grid(KEEP, torch.bool))
    # the rule against a mean over sources: p3 would be kept (0.0625 < mean 0.265625), p5
    # dropped (mean 0.5 is not < 0.5)
    mean_rule = torch.stack(errors).mean(0) < torch.stack(identity).mean(0)
    assert not torch.equal(mean_rule, grid(KEEP, torch.bool))


def test_mono_loss_is_the_masked_mean_of_the_minimum_over_sources(case):
    target, warped, sources = case
    loss, keep = mono_loss(target, warped, sources, alpha=0.0)
    assert torch.equal(keep, grid(KEEP, torch.bool))
    assert loss.item() == (0.125 + 0.125 + 0.5 + 0.25) / 4  # exact
    # a mean over sources would give (0.3125 + 0.3125 + 0.5 + 0.5) / 4 on the same pixels
    mean = torch.stack([photometric_error(w, target, 0.0) for w in warped]).mean(0)
    assert (mean[grid(KEEP, torch.bool)].mean() - loss).abs() > 0.1
    # without the auto-mask: the minimum over all six pixels
    plain, keep_all = mono_loss(target, warped, sources, alpha=0.0, use_automask=False)
    assert keep_all.all() and plain.item() == (0.125 + 0.125 + 0.25 + 0.0625 + 0.5 + 0.25) / 6


def test_a_pixel_outside_the_extra_mask_contributes_nothing(case):
    target, warped, sources = case
    static = torch.ones(1, 1, 2, 3, dtype=torch.bool)
    static[0, 0, 0, 0] = False  # M_static drops p0
    loss, keep = mono_loss(target, warped, sources, alpha=0.0, mask=static)
    assert torch.equal(keep, grid(KEEP, torch.bool) & static)
    assert loss.item() == pytest.approx((0.125 + 0.5 + 0.25) / 3, rel=1e-7)  # float32 /3
    # whatever the warped sources show at p0 (even NaN), the loss and its gradient ignore it
    bad = [w.clone().requires_grad_(True) for w in warped]
    with torch.no_grad():
        bad[0][..., 0, 0] = float("nan")
        bad[1][..., 0, 0] = 7.0
    again, _ = mono_loss(target, bad, sources, alpha=0.0, mask=static)
    assert again.item() == loss.item()
    again.backward()
    for w in bad:
        assert torch.all(w.grad[..., 0, 0] == 0) and torch.isfinite(w.grad).all()
    # the winner of each kept pixel gets the gradient, the loser none
    assert bad[1].grad[..., 0, 1].abs().sum() > 0 and torch.all(bad[0].grad[..., 0, 1] == 0)


def test_a_sample_outside_its_source_is_no_candidate(case):
    """loss.mono_out_of_view "mask": an outside sample neither wins the minimum nor keeps the
    pixel through the auto-mask; a pixel outside every source is left out."""
    target, warped, sources = case
    valid = [
        grid([False, True, True, True, True, False], torch.bool),  # a outside at p0 and p5
        grid([True, True, True, True, True, False], torch.bool),  # b outside at p5
    ]
    loss, keep = mono_loss(target, warped, sources, alpha=0.0, valid=valid)
    # p0: a's 0.125 is outside, b's 0.5 loses to the unwarped 0.25: masked. p5: no source.
    assert torch.equal(keep, grid([False, True, False, False, True, False], torch.bool))
    assert loss.item() == (0.125 + 0.5) / 2  # exact
    # without the auto-mask p0 counts with b's error, p5 still not
    plain, keep_all = mono_loss(
        target, warped, sources, alpha=0.0, use_automask=False, valid=valid
    )
    assert torch.equal(keep_all, grid([True] * 5 + [False], torch.bool))
    assert plain.item() == pytest.approx((0.5 + 0.125 + 0.25 + 0.0625 + 0.5) / 5, rel=1e-7)
    # every sample inside: the same as no validity at all
    inside = [torch.ones(1, 1, 2, 3, dtype=torch.bool)] * 2
    assert mono_loss(target, warped, sources, alpha=0.0, valid=inside)[0].item() == (
        mono_loss(target, warped, sources, alpha=0.0)[0].item()
    )
