"""python -m monopp.infer on a video: output k is the prediction of frame k.

The video's frames are four different rendered streets, so every frame gives the model a
different depth map. The reference is the same command on those frames decoded and saved as
PNG images (lossless: the very pixels the video reader sees), one per pass. A reader that
skipped, repeated or reordered a frame (the first frame is read ahead to open the video; the
batches of 3 leave a remainder of 1) would pair an output with another frame's depth.
"""

import cv2
import numpy as np
import pytest
from infer_fixtures import tiny_checkpoint
from PIL import Image

from monopp.data.synthetic import make_scene
from monopp.infer import main

FRAMES, WIDTH, HEIGHT = 4, 160, 96


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    root = tmp_path_factory.mktemp("video")
    video = root / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for k in range(FRAMES):  # four different streets
        image = make_scene(width=WIDTH, height=HEIGHT, num_frames=1, seed=20 + k).images[0]
        writer.write(cv2.cvtColor((image * 255).round().astype(np.uint8), cv2.COLOR_RGB2BGR))
    writer.release()
    decoded = []
    capture = cv2.VideoCapture(str(video))
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    capture.release()
    assert len(decoded) == FRAMES
    folder = root / "frames"
    folder.mkdir()
    for k, rgb in enumerate(decoded):
        Image.fromarray(rgb).save(folder / f"f{k}.png")
    return {"video": video, "folder": folder, "decoded": decoded,
            "ckpt": tiny_checkpoint(root / "tiny.pt")}  # fmt: skip


def infer(clip, source, out, batch_size):
    argv = ["--checkpoint", clip["ckpt"], "--input", source, "--output", out, "--path", "fp32",
            "--batch-size", batch_size, "--fx", 90, "--fy", 90, "--cx", 79.5, "--cy", 47.5,
            "--quiet"]  # fmt: skip
    assert main([str(a) for a in argv]) == 0


def test_video_output_k_is_the_prediction_of_frame_k(clip, tmp_path):
    decoded = clip["decoded"]
    for j in range(FRAMES):  # the frames really differ
        for k in range(j):
            assert np.abs(decoded[j].astype(int) - decoded[k].astype(int)).mean() > 10
    infer(clip, clip["video"], tmp_path / "video", batch_size=3)
    infer(clip, clip["folder"], tmp_path / "frames", batch_size=1)
    video = [np.load(tmp_path / "video" / f"clip_{k:06d}_depth.npy") for k in range(FRAMES)]
    frames = [np.load(tmp_path / "frames" / f"f{k}_depth.npy") for k in range(FRAMES)]
    assert not (tmp_path / "video" / f"clip_{FRAMES:06d}_depth.npy").exists()

    def rel(a, b):
        return float(np.median(np.abs(a - b) / b))

    for k in range(FRAMES):
        assert video[k].shape == (HEIGHT, WIDTH)
        assert rel(video[k], frames[k]) < 1e-5, k  # the same frame: the same depth
        for j in range(FRAMES):
            if j != k:  # ...and no other frame's (they differ by far more than that)
                assert rel(video[k], frames[j]) > 1e-3, (k, j, rel(video[k], frames[j]))
