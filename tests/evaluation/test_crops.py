"""The Garg crop table of PROTOCOL.md D.6 and the Cityscapes crop of E.6."""

import numpy as np
import pytest

from monopp.evaluation.crops import (
    cityscapes_crop,
    cityscapes_crop_bounds,
    garg_crop,
    garg_crop_bounds,
)

# (H, W) -> (rows, cols) of the five KITTI native sizes, PROTOCOL.md D.6.
GARG_TABLE = {
    (375, 1242): ((153, 371), (44, 1197)),  # 2011_09_26
    (370, 1224): ((151, 366), (43, 1180)),  # 2011_09_28
    (374, 1238): ((152, 370), (44, 1193)),  # 2011_09_29
    (370, 1226): ((151, 366), (44, 1181)),  # 2011_09_30
    (376, 1241): ((153, 372), (44, 1196)),  # 2011_10_03
}


@pytest.mark.parametrize("size", list(GARG_TABLE))
def test_garg_crop_table(size):
    (top, bottom), (left, right) = GARG_TABLE[size]
    assert garg_crop_bounds(*size) == (top, bottom, left, right)
    mask = garg_crop(*size)
    assert mask.shape == size and mask.dtype == bool
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (top, bottom, left, right)
    assert mask.sum() == (bottom - top) * (right - left)


def test_garg_crop_truncates_370_to_366():
    # 0.99189189 * 370 = 366.99999..., truncated, not rounded.
    assert garg_crop_bounds(370, 1224)[1] == 366
    assert not garg_crop(370, 1224)[366].any()


def test_cityscapes_crop_is_rows_256_768_cols_192_1856():
    assert cityscapes_crop_bounds(768, 2048) == (256, 768, 192, 1856)
    mask = cityscapes_crop(768, 2048)
    assert mask.sum() == 512 * 1664
    assert mask[256, 192] and mask[767, 1855]
    assert not mask[255, 192] and not mask[256, 191] and not mask[256, 1856]


@pytest.mark.parametrize("bad", [(0, 10), (10, -1)])
def test_crops_reject_empty_sizes(bad):
    with pytest.raises(ValueError):
        garg_crop(*bad)
