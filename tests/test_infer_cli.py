"""python -m monopp.infer end to end: outputs, intrinsics scaling, summary and error paths."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml
from infer_fixtures import (
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    constant_depth_checkpoint,
    tiny_checkpoint,
    write_frames,
    write_video,
)
from PIL import Image

from monopp.data.synthetic import make_scene
from monopp.deploy.camera import CameraSetup
from monopp.deploy.frames import open_frames
from monopp.deploy.run import format_summary, run_inference
from monopp.geometry import Intrinsics
from monopp.infer import main
from monopp.utils.pointcloud import read_ply

PLANE_DEPTH = 7.5


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("infer")
    ckpt = tiny_checkpoint(root / "tiny.pt")
    (frame,), scene = write_frames(root / "single", 256, 128, 1, seed=1)
    folder = root / "folder"
    write_frames(folder, 256, 128, 1, seed=2)
    write_frames(root / "other", 192, 96, 1, seed=3)[0][0].rename(folder / "b.png")
    return {
        "root": root,
        "ckpt": ckpt,
        "plane_ckpt": constant_depth_checkpoint(ckpt, root / "plane.pt", PLANE_DEPTH),
        "frame": frame,
        "K": scene.K,
        "folder": folder,
        "video": write_video(root / "clip.avi", 160, 96, 3),
    }


def run(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse usage errors
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def check_frame(out, name, width, height, ply=True):
    depth = np.load(out / f"{name}_depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (height, width)
    assert np.isfinite(depth).all() and (depth > 0).all()
    png = np.asarray(Image.open(out / f"{name}_depth.png"))
    assert png.dtype == np.uint16 and png.shape == (height, width)
    mm = np.rint(np.minimum(depth.astype(np.float64), 65.535) * 1000)
    assert np.array_equal(png, mm.astype(np.uint16))
    disp = Image.open(out / f"{name}_disp.png")
    assert disp.mode == "RGB" and disp.size == (width, height)
    if ply:
        head = (out / f"{name}.ply").read_bytes().split(b"end_header\n")[0].decode()
        assert "format binary_little_endian 1.0" in head
        points, colors = read_ply(out / f"{name}.ply")
        assert f"element vertex {len(points)}" in head
        assert len(points) == width * height  # untrained depth ~0.2 m: nothing beyond 80 m
        assert colors.dtype == np.uint8 and points.dtype == np.float32
    return depth


def test_image_with_its_exact_intrinsics(files, capsys, tmp_path):
    K = files["K"]
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["frame"], "--output", out,
        "--fx", K[0, 0], "--fy", K[1, 1], "--cx", K[0, 2], "--cy", K[1, 2], "--ply",
        "--camera-height", 1.5, "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "warning" not in err
    depth = check_frame(out, "frame0", 256, 128)
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == sorted([*summary["files"], "summary.json"])
    assert summary["num_frames"] == 1 and summary["input_kind"] == "image"
    assert summary["intrinsics"] == {"source": "--fx/--fy/--cx/--cy", "fallback": False}
    assert summary["camera_height_source"] == "--camera-height"
    (frame,) = summary["frames"]
    assert frame["name"] == "frame0" and frame["width"] == 256 and frame["height"] == 128
    assert np.allclose(frame["K"], K)
    assert frame["files"] == ["frame0_depth.npy", "frame0_depth.png", "frame0_disp.png",
                              "frame0.ply"]  # fmt: skip
    assert "camera_height" in frame and "height_ratio" in frame
    stats = summary["camera_height"]
    assert stats["configured"] == 1.5 and len(stats["per_frame"]) == 1
    assert {"mean", "median", "ratio_min", "ratio_max", "frames_with_estimate"} <= set(stats)
    assert "camera height: configured 1.500 m (--camera-height)" in stdout
    # The PLY is the depth map back-projected with the input-size K.
    points, _ = read_ply(out / "frame0.ply")
    v, u = np.divmod(np.arange(256 * 128), 256)
    d = depth.reshape(-1).astype(np.float64)
    assert np.allclose(points[:, 2], d, rtol=1e-6)
    assert np.allclose(points[:, 0], d * (u - K[0, 2]) / K[0, 0], atol=1e-5)
    assert np.allclose(points[:, 1], d * (v - K[1, 2]) / K[1, 1], atol=1e-5)


def test_folder_of_two_images_of_different_sizes(files, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["folder"], "--output", out,
        "--batch-size", 2, "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "warning: no intrinsics given" in err and len(err.splitlines()) == 1
    check_frame(out, "b", 192, 96, ply=False)
    check_frame(out, "frame0", 256, 128, ply=False)
    assert not list(out.glob("*.ply"))
    summary = json.loads((out / "summary.json").read_text())
    assert [f["name"] for f in summary["frames"]] == ["b", "frame0"]
    assert summary["intrinsics"]["fallback"] is True
    K = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, 96, 192).K[0].double().numpy()
    assert np.allclose(summary["frames"][0]["K"], K)
    assert "wrote 2 frames" in stdout


def test_video_every_frame(files, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["video"], "--output", out,
        "--ply", "--ply-ascii", "--ply-stride", 2,
    )  # fmt: skip
    assert code == 0, err
    assert "depth: 100%" in err  # the progress bar
    names = [f"clip_{k:06d}" for k in range(3)]
    for name in names:
        check_frame(out, name, 160, 96, ply=False)
        head = (out / f"{name}.ply").read_bytes().split(b"end_header\n")[0].decode()
        assert "format ascii 1.0" in head and "element vertex 3840" in head  # 80 x 48 pixels
        assert read_ply(out / f"{name}.ply")[0].shape == (3840, 3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input_kind"] == "video" and summary["num_frames"] == 3
    assert [f["name"] for f in summary["frames"]] == names
    assert summary["frames"][1]["source"].endswith("clip.avi#1")
    assert len(summary["camera_height"]["per_frame"]) == 3


def test_every_nth_frame_of_a_video(files):
    with open_frames(files["video"], every=2) as frames:
        assert frames.total == 2
        got = [(f.name, f.image.size) for f in frames]
    assert got == [("clip_000000", (160, 96)), ("clip_000002", (160, 96))]


def test_intrinsics_file_and_fallback_give_the_same_metric_plane(files, capsys, tmp_path):
    """A 2x input: K from a camera file at the training size is scaled like the fallback."""
    frame = files["root"] / "big.png"
    Image.open(files["frame"]).save(frame)  # 256 x 128 = 2 x the training size
    small = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, TRAIN_HEIGHT, TRAIN_WIDTH).K[0]
    fx, fy, cx, cy = (float(small[i, j]) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    camera = tmp_path / "camera.yaml"
    camera.write_text(
        yaml.safe_dump(
            dict(
                fx=fx,
                fy=fy,
                cx=cx,
                cy=cy,
                image_width=TRAIN_WIDTH,
                image_height=TRAIN_HEIGHT,
                camera_height=1.3,
            )  # fmt: skip
        )
    )
    clouds = {}
    for label, extra in (("file", ["--intrinsics", camera]), ("fallback", [])):
        out = tmp_path / label
        code, _, err = run(
            capsys, "--checkpoint", files["plane_ckpt"], "--input", frame, "--output", out,
            "--ply", "--quiet", *extra,
        )  # fmt: skip
        assert code == 0, err
        assert ("warning" in err) == (label == "fallback")
        clouds[label] = read_ply(out / "big.ply")[0].astype(np.float64)
        depth = np.load(out / "big_depth.npy")
        assert np.allclose(depth, PLANE_DEPTH, rtol=1e-5)
        assert (np.asarray(Image.open(out / "big_depth.png")) == 7500).all()
        summary = json.loads((out / "summary.json").read_text())
        expected_height = 1.3 if label == "file" else 1.65
        assert summary["camera_height"]["configured"] == expected_height
        # A fronto-parallel plane has no road: no height estimate, reported as null.
        assert summary["frames"][0]["camera_height"] is None
    # Fx at 2x: 2 fx_small; cx at 2x: (cx_small + 0.5) * 2 - 0.5 (pixel-centre rule).
    K = np.array([[2 * fx, 0, (cx + 0.5) * 2 - 0.5], [0, 2 * fy, (cy + 0.5) * 2 - 0.5], [0, 0, 1]])
    v, u = np.divmod(np.arange(256 * 128), 256)
    expected = PLANE_DEPTH * np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1],
                                       np.ones(u.shape)], axis=-1)  # fmt: skip
    for cloud in clouds.values():
        assert cloud.shape == (256 * 128, 3)
        assert np.abs(cloud - expected).max() < 1e-4
    assert np.abs(clouds["file"] - clouds["fallback"]).max() < 1e-5


def assert_one_line_error(code, out, err, *words):
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("monopp.infer: error: ") and "Traceback" not in err
    for word in words:
        assert str(word) in lines[0]


def test_error_paths(files, capsys, tmp_path):
    out = tmp_path / "out"
    base = ["--output", out, "--quiet"]
    missing = tmp_path / "missing.pt"
    result = run(capsys, "--checkpoint", missing, "--input", files["frame"], *base)
    assert_one_line_error(*result, missing)
    result = run(capsys, "--checkpoint", files["ckpt"], "--input", tmp_path / "no.png", *base)
    assert_one_line_error(*result, tmp_path / "no.png")
    broken = tmp_path / "broken.avi"
    broken.write_bytes(b"not a video" * 100)
    result = run(capsys, "--checkpoint", files["ckpt"], "--input", broken, *base)
    assert_one_line_error(*result, broken, "cannot open video")
    bad_camera = tmp_path / "camera.yaml"
    bad_camera.write_text("fx: 100\nfy: 100\n")
    result = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["frame"], "--intrinsics",
        bad_camera, *base,
    )  # fmt: skip
    assert_one_line_error(*result, bad_camera, "cx")
    result = run(capsys, "--checkpoint", files["ckpt"], "--input", files["frame"], "--fx", 1, *base)
    assert_one_line_error(*result, "--fx, --fy, --cx and --cy")
    assert not out.exists()


def test_a_broken_frame_mid_run_leaves_nothing(files, capsys, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    Image.open(files["frame"]).save(folder / "a.png")
    (folder / "b.png").write_bytes((folder / "a.png").read_bytes()[:300])  # truncated
    out = tmp_path / "deep" / "out"
    camera = ["--fx", 100, "--fy", 100, "--cx", 127.5, "--cy", 63.5]
    result = run(
        capsys, "--checkpoint", files["ckpt"], "--input", folder, "--output", out,
        "--batch-size", 1, "--quiet", *camera,
    )  # fmt: skip
    assert_one_line_error(*result, folder / "b.png")
    assert not (tmp_path / "deep").exists()
    # An existing output folder keeps what it had and gets nothing new.
    out.mkdir(parents=True)
    (out / "keep.txt").write_text("x")
    result = run(
        capsys, "--checkpoint", files["ckpt"], "--input", folder, "--output", out,
        "--batch-size", 1, "--quiet", *camera,
    )  # fmt: skip
    assert_one_line_error(*result, folder / "b.png")
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_the_module_exits_2_without_a_traceback(files, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "monopp.infer", "--checkpoint", str(tmp_path / "none.pt"),
         "--input", str(files["frame"]), "--output", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert f"monopp.infer: error: checkpoint '{tmp_path / 'none.pt'}'" in proc.stderr
    assert not (tmp_path / "out").exists()


class OracleModel(torch.nn.Module):
    """Stands in for the student: returns the true depth of the scene at the training size."""

    def __init__(self, depth):
        super().__init__()
        self.height, self.width = depth.shape
        self.depth = torch.nn.Parameter(torch.as_tensor(depth, dtype=torch.float32)[None, None])

    def forward(self, image):
        return self.depth.expand(image.shape[0], 1, -1, -1)


def test_camera_height_summary_of_the_true_depth(tmp_path):
    """With a depth we can trust, the summary's estimate is the true height (ratio ~1)."""
    kw = dict(num_frames=1, seed=4, camera_height=1.4, pitch_deg=1.5)
    big = make_scene(width=256, height=128, **kw)
    small = make_scene(width=TRAIN_WIDTH, height=TRAIN_HEIGHT, **kw)
    frame = tmp_path / "road.png"
    Image.fromarray((big.images[0] * 255).round().astype(np.uint8)).save(frame)
    K = big.K
    camera = CameraSetup.from_values(K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    with open_frames(frame) as frames:
        summary = run_inference(
            OracleModel(small.depths[0]), frames, camera, tmp_path / "out", 1.65, pitch_deg=1.5,
            progress=False,
        )  # fmt: skip
    stats = summary["camera_height"]
    assert stats["frames_with_estimate"] == 1
    assert abs(stats["median"] - 1.4) < 0.02 and abs(stats["ratio_max"] - 1.4 / 1.65) < 0.02
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["camera_height"] == stats
    text = "\n".join(format_summary(summary))
    assert "configured 1.650 m" in text and "ratio estimated/configured: min 0.8" in text
    assert "road: 1.4" in text


def test_default_path_is_the_fast_one_and_within_1pc_of_fp32(files, capsys, tmp_path):
    from monopp.deploy.paths import auto_paths
    from monopp.utils.checkpoint import load_checkpoint, save_checkpoint

    state = load_checkpoint(files["ckpt"])  # spread the untrained depth over ~2-40 m
    state["model"]["depth_decoder.heads.0.bias"].fill_(-4.0)
    state["model"]["depth_decoder.heads.0.weight"].mul_(20.0)
    ckpt = save_checkpoint(state, tmp_path / "spread.pt")
    depths, summaries = {}, {}
    for path in ("auto", "fp32"):
        out = tmp_path / path
        argv = ["--checkpoint", ckpt, "--input", files["folder"], "--output", out, "--quiet"]
        code, stdout, _ = run(capsys, *argv, *([] if path == "auto" else ["--path", path]))
        assert code == 0
        summaries[path] = json.loads((out / "summary.json").read_text())
        depths[path] = np.concatenate([np.load(f).ravel() for f in sorted(out.glob("*.npy"))])
        assert f"inference path: {summaries[path]['inference_path']}" in stdout
    assert summaries["auto"]["inference_path"] == auto_paths("cpu")[0]
    assert summaries["fp32"]["inference_path"] == "fp32"
    rel = np.abs(depths["auto"] - depths["fp32"]) / depths["fp32"]
    assert np.median(rel) <= 0.01 and np.median(depths["fp32"]) > 1.0
    assert summaries["auto"]["inference_path_rel_diff"][auto_paths("cpu")[0]] <= 0.01
