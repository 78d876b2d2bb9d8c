"""Step 1 of the depth evaluation: one disparity per test image, from the model or a file.

The student's depth D (metres) is kept as the disparity 1 / D (:func:`predict_disparity`);
with post-processing the image and its mirror go through the network together and the two
disparities are blended (PROTOCOL.md D.2, :func:`post_process_disparity`). External
predictions (``--ext-disp``) are read as such disparities (:func:`load_ext_disp`).
:func:`predictions_from_model` streams one :class:`Prediction` per image with its GT and, for
the ``camera_height`` row, the scale recovered from the road (:class:`ScaleSettings`,
:mod:`monopp.evaluation.scale_recovery`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from monopp.data.images import DataError
from monopp.evaluation.scale_recovery import recover_scale

__all__ = [
    "Prediction",
    "ScaleSettings",
    "load_ext_disp",
    "post_process_disparity",
    "post_process_weights",
    "predict_disparity",
    "predictions_from_model",
]


@dataclass
class ScaleSettings:
    """Scale recovery settings of the ``camera_height`` row.

    Attributes:
        method: "median" (appendix method 2) or "ransac" (method 1).
        max_angle_deg: Flat mask: largest angle between a surface normal and the road normal.
        max_gamma: Flat mask: largest |gamma|.
        normal_offset: Flat mask: neighbour offset of the surface normals.
        trapezoid: Flat mask: the road region (normalised corners).
        camera_height: Known camera height in metres; None = each sample's own.
    """

    method: str = "median"
    max_angle_deg: float = 3.0
    max_gamma: float = 0.05
    normal_offset: int = 1
    trapezoid: tuple[float, ...] = (0.55, 0.35, 0.65, 1.0, 0.0, 1.0)
    camera_height: float | None = None


@dataclass
class Prediction:
    """One test image's prediction with what scoring needs.

    Attributes:
        index: Position in the split.
        name: Identifier (the split line).
        disparity: [h, w] disparity (1 / depth) at the prediction size.
        gt: [H, W] GT depth in metres (0 = invalid).
        scale: Camera-height scale of this prediction (None = not computed).
        estimated_height: Camera height implied by the unscaled prediction.
        known_height: The camera height it was scaled to.
        fallback: The road trapezoid replaced an empty flat mask.
        labels: [H, W] label ids at the GT size (the synthetic world's classes), or None:
            then no per-class scores.
    """

    index: int
    name: str
    disparity: np.ndarray
    gt: np.ndarray
    scale: float | None = None
    estimated_height: float | None = None
    known_height: float | None = None
    fallback: bool = False
    labels: np.ndarray | None = None


def post_process_weights(width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-column weights of the post-processing blend (PROTOCOL D.2).

    With l = linspace(0, 1, W) and m_L = 1 - clip(20 (l - 0.05), 0, 1), m_R = mirror(m_L):
    out = m_R d_orig + m_L d_flipback + (1 - m_L - m_R) (d_orig + d_flipback) / 2, i.e. the
    left 5 % of the columns come from the flipped pass only, the right 5 % from the original
    pass only, the middle is the mean, with linear ramps between.

    Args:
        width: Image width W.

    Returns:
        (weight of the original pass [W], weight of the flipped-back pass [W]), float64;
        they sum to 1 in every column.
    """
    if width < 1:
        raise ValueError(f"width must be positive, got {width}")
    ramp = np.linspace(0.0, 1.0, int(width))
    m_left = 1.0 - np.clip(20.0 * (ramp - 0.05), 0.0, 1.0)
    m_right = m_left[::-1]
    mean = 1.0 - m_left - m_right
    return m_right + 0.5 * mean, m_left + 0.5 * mean


def post_process_disparity(disp: Any, disp_flipped_back: Any) -> Any:
    """Blend the disparity of an image with that of its mirror, mirrored back (PROTOCOL D.2).

    Args:
        disp: [..., W] disparity of the original image (numpy array or tensor).
        disp_flipped_back: [..., W] disparity of the mirrored image, mirrored back.

    Returns:
        The blend, of the input's type, shape and dtype.
    """
    w_orig, w_flip = post_process_weights(disp.shape[-1])
    if isinstance(disp, Tensor):
        w_orig = torch.as_tensor(w_orig, dtype=disp.dtype, device=disp.device)
        w_flip = torch.as_tensor(w_flip, dtype=disp.dtype, device=disp.device)
        return w_orig * disp + w_flip * disp_flipped_back
    disp = np.asarray(disp)
    out = w_orig * disp + w_flip * np.asarray(disp_flipped_back)
    return out.astype(disp.dtype, copy=False)


@torch.no_grad()
def predict_disparity(model: nn.Module, images: Tensor, post_process: bool = False) -> Tensor:
    """The protocol's disparity 1 / depth [B,H,W] of a batch of images.

    Args:
        model: Maps [B,3,H,W] RGB in [0, 1] to depth [B,1,H,W] in metres
            (:class:`monopp.deploy.model.DepthModel`).
        images: [B,3,H,W] in [0, 1].
        post_process: Blend with the mirrored pass (:func:`post_process_disparity`).

    Returns:
        [B,H,W] disparity (1 / metres) at the input size.
    """
    if not post_process:
        return 1.0 / model(images)[:, 0]
    both = 1.0 / model(torch.cat([images, images.flip(-1)]))[:, 0]
    batch = images.shape[0]
    return post_process_disparity(both[:batch], both[batch:].flip(-1))


def predictions_from_model(
    model: nn.Module,
    dataset: Any,
    ground_truth: Callable[[int, Any], np.ndarray],
    post_process: bool = False,
    batch_size: int = 16,
    num_workers: int = 0,
    device: str | torch.device = "cpu",
    scale: ScaleSettings | None = None,
    ext_disp: np.ndarray | None = None,
    labels: Callable[[int, Any], np.ndarray | None] | None = None,
) -> Iterator[Prediction]:
    """Predictions for every item of an evaluation dataset, in order.

    Args:
        model: The depth model (ignored when ``ext_disp`` is given; may then be None).
        dataset: Map-style dataset of :class:`monopp.batch.Sample` (target at the prediction
            size, K, normal, camera height).
        ground_truth: ``ground_truth(index, sample)`` -> [H, W] GT depth.
        post_process: Blend with the mirrored pass.
        batch_size: Images per forward pass.
        num_workers: DataLoader worker processes.
        device: Where the model runs.
        scale: Also recover the camera-height scale of each prediction (None = no).
        ext_disp: [N, h, w] external disparities to use instead of the model; the dataset
            must deliver samples at (h, w) when ``scale`` is on (K must match).
        labels: ``labels(index, sample)`` -> [H, W] label ids or None (None = no labels;
            :func:`monopp.evaluation.benchmarks.synthetic_labels`).

    Yields:
        One :class:`Prediction` per item.
    """
    from torch.utils.data import DataLoader

    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=False,
        num_workers=num_workers,
        collate_fn=_as_list,
    )
    index = 0
    for samples in loader:
        if ext_disp is None:
            images = torch.stack([s.target for s in samples]).to(device)
            disp = predict_disparity(model, images, post_process).float()
        else:
            disp = torch.as_tensor(
                np.stack([ext_disp[index + i] for i in range(len(samples))]), dtype=torch.float32
            ).to(device)
        recovery = None
        if scale is not None:
            recovery = _recover(disp, samples, scale, device)
        disp_np = disp.cpu().numpy()
        for i, sample in enumerate(samples):
            pred = Prediction(index, sample.name, disp_np[i], ground_truth(index, sample))
            if labels is not None:
                pred.labels = labels(index, sample)
            if recovery is not None:
                pred.scale = float(recovery.scale[i])
                pred.estimated_height = float(recovery.estimated_height[i])
                pred.known_height = float(recovery.known_height[i])
                pred.fallback = bool(recovery.fallback[i])
            yield pred
            index += 1


def _as_list(samples: list) -> list:
    return samples


def _recover(disp: Tensor, samples: Sequence[Any], scale: ScaleSettings, device):
    height, width = disp.shape[-2:]
    for s in samples:
        if tuple(s.target.shape[-2:]) != (height, width):
            raise ValueError(
                f"sample {s.name!r} is {tuple(s.target.shape[-2:])}, the prediction "
                f"{(height, width)}: K would not match"
            )
    K = torch.stack([s.K for s in samples]).to(device=device, dtype=torch.float32)
    normal = torch.stack([s.normal for s in samples]).to(device=device, dtype=torch.float32)
    if scale.camera_height is not None:
        known = torch.full((len(samples),), float(scale.camera_height), device=device)
    else:
        known = torch.tensor([float(s.camera_height) for s in samples], device=device)
    depth = torch.where(disp > 0, 1.0 / disp.clamp_min(1e-12), torch.zeros_like(disp))
    return recover_scale(
        depth[:, None].float(),
        K,
        normal,
        known,
        method=scale.method,
        max_angle_deg=scale.max_angle_deg,
        max_gamma=scale.max_gamma,
        normal_offset=scale.normal_offset,
        trapezoid=tuple(scale.trapezoid),
    )


def load_ext_disp(
    path: str | Path, num_items: int, split: str, splits_dir: str | Path | None = None
) -> np.ndarray:
    """External disparities [N, h, w] for the N items of a split.

    A 697-long array for ``eigen_benchmark`` is reduced to its 652 frames with
    ``<splits_dir>/benchmark/eigen_to_benchmark_ids.npy`` (PROTOCOL D.8).

    Args:
        path: ``.npy`` file of [N, h, w] (or [N, 1, h, w]) disparities (1 / depth, any scale).
        num_items: Number of lines of the split.
        split: The split name.
        splits_dir: Folder of the split folders (for the eigen -> benchmark ids).

    Returns:
        float32 [N, h, w].

    Raises:
        DataError: Unreadable file, wrong shape or length.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"--ext-disp file {path} not found")
    try:
        disp = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as error:
        raise DataError(f"--ext-disp file {path} is not a readable .npy array: {error}") from None
    if disp.ndim == 4 and disp.shape[1] == 1:
        disp = disp[:, 0]
    if disp.ndim != 3:
        raise DataError(f"--ext-disp {path} has shape {disp.shape}, expected [N, H, W]")
    if split == "eigen_benchmark" and len(disp) == 697 and num_items != 697:
        ids_path = Path(splits_dir or "splits") / "benchmark" / "eigen_to_benchmark_ids.npy"
        if not ids_path.is_file():
            raise DataError(
                f"--ext-disp {path} holds 697 eigen predictions; selecting the "
                f"eigen_benchmark frames needs {ids_path}"
            )
        disp = disp[np.load(ids_path)]
    if len(disp) != num_items:
        raise DataError(
            f"--ext-disp {path} holds {len(disp)} predictions, the split {num_items} images"
        )
    return disp.astype(np.float32, copy=False)
