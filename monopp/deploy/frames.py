"""The input frames of ``monopp.infer``: an image file, a folder of images or a video, in order.

:func:`open_frames` checks the input is readable before anything runs (an image is decoded,
a folder must hold an image, a video must yield a first frame) and returns a
:class:`FrameSource`, which yields one :class:`Frame` (8-bit RGB, an output file stem and
where it came from) at a time.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from monopp.data.folder import VIDEO_EXTENSIONS, list_frames
from monopp.data.images import IMAGE_EXTENSIONS, DataError, load_rgb

__all__ = ["Frame", "FrameSource", "open_frames"]


@dataclass
class Frame:
    """One input frame.

    Attributes:
        name: output file stem.
        image: the frame, 8-bit RGB.
        source: the file it came from (``VIDEO#k`` for frame k of a video).
    """

    name: str
    image: Image.Image
    source: str


class FrameSource:
    """The frames of an image file, a folder of images or a video, in order.

    Build with :func:`open_frames`; iterate once; use as a context manager (closes a video).
    """

    def __init__(
        self,
        path: Path,
        kind: str,
        total: int | None,
        files: Sequence[Path] = (),
        names: Sequence[str] = (),
        capture: Any = None,
        first: np.ndarray | None = None,
        every: int = 1,
    ):
        self.path, self.kind, self.total = path, kind, total
        self._files, self._names = list(files), list(names)
        self._capture, self._first, self.every = capture, first, every

    def __iter__(self) -> Iterator[Frame]:
        if self.kind != "video":
            for path, name in zip(self._files, self._names, strict=True):
                yield Frame(name, load_rgb(path), str(path))
            return
        yield self._video_frame(0, self._first)
        self._first = None
        index = 0
        while True:
            index += 1
            if index % self.every:
                if not self._capture.grab():
                    break
                continue
            ok, bgr = self._capture.read()
            if not ok:
                break
            yield self._video_frame(index, bgr)

    def _video_frame(self, index: int, bgr: np.ndarray) -> Frame:
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        return Frame(f"{self.path.stem}_{index:06d}", Image.fromarray(rgb), f"{self.path}#{index}")

    def close(self) -> None:
        """Release the video capture (if any)."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _unique_names(files: Sequence[Path]) -> list[str]:
    """File stems, or the full file name (dots to underscores) where stems collide."""
    stems = [f.stem for f in files]
    return [f.name.replace(".", "_") if stems.count(f.stem) > 1 else f.stem for f in files]


def open_frames(path: str | Path, every: int = 1) -> FrameSource:
    """Open an image file, a folder of images or a video file, checking it is readable.

    An image file is decoded now; a folder must hold at least one image (its images are
    decoded when read); a video must open and yield a first frame.

    Args:
        path: The input.
        every: Keep every ``every``-th frame (of a folder or a video; 1 = all).

    Returns:
        The :class:`FrameSource`.

    Raises:
        DataError: Missing or unreadable input (the message names the path).
    """
    path = Path(path)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if path.is_dir():
        files = list_frames(path)[::every]
        if not files:
            raise DataError(f"input folder {path} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
        return FrameSource(path, "folder", len(files), files, _unique_names(files))
    if not path.exists():
        raise DataError(f"input {path} does not exist")
    if not path.is_file():
        raise DataError(f"input {path} is neither a file nor a folder")
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        import cv2

        capture = cv2.VideoCapture(str(path))
        ok, first = capture.read() if capture.isOpened() else (False, None)
        if not ok:
            capture.release()
            raise DataError(f"cannot open video {path} (OpenCV reads no frame from it)")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        total = math.ceil(count / every) if count > 0 else None
        return FrameSource(path, "video", total, capture=capture, first=first, every=every)
    try:
        load_rgb(path)
    except DataError as error:
        raise DataError(
            f"unreadable input {path}: not an image or a video "
            f"({', '.join(VIDEO_EXTENSIONS)}): {error}"
        ) from None
    return FrameSource(path, "image", 1, [path], [path.stem])
