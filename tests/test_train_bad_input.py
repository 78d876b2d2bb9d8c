"""python -m monopp.train on bad input: one line naming what is wrong, exit 2, nothing written.

Every case here is refused before the run folder exists (or, for an existing run, leaves every
file of it byte for byte as it was); docs/reliability.md lists them.
"""

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from PIL import Image

from monopp.data import synthetic
from monopp.train import main
from monopp.utils.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
DRIVE = "2011_01_01/2011_01_01_drive_0000_sync"  # the training drive (frames 0-3, lines 1 and 2)
# The tiny config on a 3 x 4-frame world at 128x64 without the teacher: a step is ~1 s here.
SMALL = [
    "data.synthetic.sequences=3",
    "data.synthetic.frames=4",
    "model.teacher=false",
    "model.num_scales=1",
    "train.val_every_epochs=0",
    "train.image_log_every_steps=0",
]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A synthetic world in the KITTI layout, as the tiny config generates it."""
    root = tmp_path_factory.mktemp("bad_input") / "synthetic"
    args = ["--out", str(root), "--sequences", "3", "--frames", "4", "--width", "128",
            "--height", "64", "--moving-objects", "1", "--quiet"]  # fmt: skip
    assert synthetic.main(args) == 0
    return root


def data_args(root: Path) -> list[str]:
    """Train on ``root`` read as plain KITTI raw (so that a damaged copy is not regenerated)."""
    return ["data.dataset=kitti", f"data.data_path={root}", f"data.splits_dir={root / 'splits'}"]


def argv(root: Path, run: Path, *extra) -> list[str]:
    return ["--config", str(REPO / "configs/synthetic_tiny.yaml"), *SMALL, *data_args(root),
            "--run-dir", str(run), *map(str, extra)]  # fmt: skip


@pytest.fixture(scope="module")
def run(world, tmp_path_factory):
    """A real run folder: one training step, checkpoints/last.pt (no validated epoch)."""
    folder = tmp_path_factory.mktemp("bad_input_run") / "run"
    assert main(argv(world, folder, "train.max_steps=1")) == 0
    return folder


def damaged(world: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "world"
    shutil.copytree(world, copy)
    return copy


def frame(root: Path, k: int) -> Path:
    return root / DRIVE / "image_02" / "data" / f"{k:010d}.png"


def snapshot(folder: Path) -> dict[str, str]:
    """Every file below ``folder`` with the sha256 of its bytes (hard links hashed once)."""
    digests: dict[int, str] = {}
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            inode = path.stat().st_ino
            if inode not in digests:
                with path.open("rb") as f:
                    digests[inode] = hashlib.file_digest(f, "sha256").hexdigest()
            out[str(path.relative_to(folder))] = digests[inode]
    return out


def call(capsys, args) -> tuple[int, str]:
    try:
        code = main([str(a) for a in args])
    except SystemExit as exit_:  # argparse
        code = exit_.code
    return code, capsys.readouterr().err


def visible_lines(err: str) -> list[str]:
    """The lines a terminal shows: a progress bar redraws (and at the end clears) with \\r."""
    lines = [line.rsplit("\r", 1)[-1].strip() for line in err.split("\n")]
    return [line for line in lines if line]


def assert_usage_error(code: int, err: str, *needles) -> str:
    assert code == 2, err
    lines = visible_lines(err)
    assert len(lines) == 1, err
    assert lines[0].startswith("monopp.train: error: ") and "Traceback" not in err
    for needle in needles:
        assert str(needle) in lines[0], lines[0]
    return lines[0]


# ---------------------------------------------------------------------------------------------
# The config


@pytest.mark.parametrize(
    ("override", "needles"),
    [
        ("optim.batch_sise=2", ["optim.batch_sise: unknown key", "mean 'optim.batch_size'"]),
        ("optim.batch_size=two", ["optim.batch_size = 'two'", "expected int"]),
        ("data.height=100", ["data.height = 100", "multiple of 32"]),
        ("data.width=32", ["data.width = 32", "at least 64"]),
        ("model.min_depth=100", ["model.max_depth = 100.0", "more than model.min_depth (100.0)"]),
        ("data.camera_height=-1.65", ["data.camera_height = -1.65", "positive height"]),
        ("data.source_frames=[0,1]", ["data.source_frames = [0, 1]", "0 is the target frame"]),
    ],
)  # fmt: skip
def test_config_problem_exit_2_naming_key_and_expectation(capsys, tmp_path, override, needles):
    code, err = call(capsys, argv(tmp_path / "none", tmp_path / "run", override))
    assert_usage_error(code, err, *needles)
    assert list(tmp_path.iterdir()) == []


def test_the_module_prints_one_line_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "monopp.train", *argv(tmp_path, tmp_path / "run", "data.heigth=64")],
        capture_output=True, text=True, timeout=120, cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    assert_usage_error(proc.returncode, proc.stderr, "did you mean 'data.height'")
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------------------------
# Data and splits


def test_data_path_that_does_not_exist(capsys, world, tmp_path):
    missing = tmp_path / "nowhere"
    args = argv(world, tmp_path / "run", f"data.data_path={missing}")
    assert_usage_error(*call(capsys, args), f"data.data_path '{missing}' is not a folder")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        (None, ["split file not found", "train_files.txt"]),
        ("", ["train_files.txt has no lines"]),
        (f"{DRIVE} 1 l\n{DRIVE} 2 x\n", ["train_files.txt:2:", "side 'x'"]),
        (f"{DRIVE} 1 l\n\n{DRIVE} 2 l\n", ["train_files.txt:2:", "empty line"]),
        (f"{DRIVE} 1 l\n{DRIVE} two l\n", ["train_files.txt:2:", "frame 'two'"]),
    ],
    ids=["missing", "empty", "bad-side", "blank-line", "bad-frame"],
)
def test_split_file_missing_empty_or_malformed(capsys, world, tmp_path, content, needles):
    splits = tmp_path / "splits"
    shutil.copytree(world / "splits", splits)
    split = splits / "synthetic" / "train_files.txt"
    if content is None:
        split.unlink()
    else:
        split.write_text(content)
    args = argv(world, tmp_path / "run", f"data.splits_dir={splits}")
    assert_usage_error(*call(capsys, args), *needles)
    assert not (tmp_path / "run").exists()


def _remove(path: Path) -> None:
    path.unlink()


def _garbage(path: Path) -> None:
    path.write_bytes(b"this is not a png\n" * 10)


def _empty(path: Path) -> None:
    path.write_bytes(b"")


@pytest.mark.parametrize(
    ("k", "damage", "needles"),
    [
        (1, _remove, ["missing target", "0000000001.png", "train_files.txt:1"]),
        (3, _remove, ["missing neighbour", "0000000003.png", "train_files.txt:2"]),
        (2, _garbage, ["unreadable image", "0000000002.png", "cannot identify image file"]),
        (0, _empty, ["unreadable image", "0000000000.png", "train_files.txt:1"]),
    ],
    ids=["missing-target", "missing-neighbour", "not-an-image", "empty-file"],
)
def test_frames_missing_or_broken_on_disk(capsys, world, tmp_path, k, damage, needles):
    root = damaged(world, tmp_path)
    damage(frame(root, k))
    line = assert_usage_error(*call(capsys, argv(root, tmp_path / "run")), *needles)
    assert "monopp.data.check" in line  # the way to see every problem at once
    assert not (tmp_path / "run").exists()


def test_truncated_frame_of_the_first_sample(capsys, world, tmp_path):
    root = damaged(world, tmp_path)
    path = frame(root, 2)
    path.write_bytes(path.read_bytes()[:300])  # the header survives, the pixels do not
    code, err = call(capsys, argv(root, tmp_path / "run"))
    assert_usage_error(code, err, "unreadable image", path, "train_files.txt:1", "truncated")
    assert not (tmp_path / "run").exists()


def test_truncated_frame_met_mid_run_stops_with_exit_2_and_leaves_the_checkpoints(
    capsys, world, run, tmp_path
):
    """Only decoding finds a cut PNG body; training stops at it, the earlier run is intact."""
    root = damaged(world, tmp_path)
    path = frame(root, 3)  # needed by line 2 only: the start-up check does not decode it
    path.write_bytes(path.read_bytes()[:300])
    before = snapshot(run)
    new = tmp_path / "continued"
    args = ["--resume", run, "--run-dir", new, f"data.data_path={root}", "train.max_steps=3"]
    line = assert_usage_error(*call(capsys, args), "unreadable image", path, "train_files.txt:2")
    assert "training stopped" in line
    assert snapshot(run) == before
    assert not (new / "checkpoints").exists()


def test_malformed_calibration_file(capsys, world, tmp_path):
    root = damaged(world, tmp_path)
    calib = root / "2011_01_01" / "calib_cam_to_cam.txt"
    text = calib.read_text().splitlines()
    text = [" ".join(t.split()[:-1]) if t.startswith("P_rect_02:") else t for t in text]
    calib.write_text("\n".join(text) + "\n")  # P_rect_02 with 11 numbers
    args = argv(root, tmp_path / "run", "data.intrinsics=calib")
    assert_usage_error(*call(capsys, args), calib, "P_rect_02 must hold 12 numbers")
    assert not (tmp_path / "run").exists()


def own_video_world(root: Path) -> list[str]:
    """A ``folder`` dataset: one sequence of 4 frames, a camera file, a split of 2 lines."""
    drive = root / "drive_a"
    drive.mkdir(parents=True)
    for k in range(4):
        Image.new("RGB", (128, 64), (40 * k, 80, 120)).save(drive / f"{k:06d}.png")
    (root / "camera.yaml").write_text("fx: 74.0\nfy: 123.0\ncx: 63.5\ncy: 31.5\n")
    split = root / "splits" / "mine" / "train_files.txt"
    split.parent.mkdir(parents=True)
    split.write_text("drive_a 1\ndrive_a 2\n")
    return ["data.dataset=folder", f"data.data_path={root}", f"data.splits_dir={root / 'splits'}",
            "data.split=mine"]  # fmt: skip


def test_malformed_camera_file_of_own_frames(capsys, tmp_path):
    data = own_video_world(tmp_path / "mine")
    camera = tmp_path / "mine" / "camera.yaml"
    camera.write_text("fx: 74.0\nfy: 123.0\ncx: [63.5\n")  # broken yaml
    code, err = call(capsys, argv(tmp_path, tmp_path / "run", *data))
    assert_usage_error(code, err, f"unreadable camera file {camera}")
    camera.write_text("fx: 74.0\nfy: 123.0\n")
    code, err = call(capsys, argv(tmp_path, tmp_path / "run", *data))
    assert_usage_error(code, err, f"camera file {camera} lacks cx, cy")
    assert not (tmp_path / "run").exists()


def test_a_video_that_cannot_be_opened(capsys, tmp_path):
    data = own_video_world(tmp_path / "mine")
    video = tmp_path / "mine" / "dashcam.mp4"
    video.write_bytes(b"not a video" * 100)
    (tmp_path / "mine" / "splits" / "mine" / "train_files.txt").write_text("dashcam.mp4 1\n")
    code, err = call(capsys, argv(tmp_path, tmp_path / "run", *data, "optim.batch_size=1"))
    assert_usage_error(code, err, f"cannot open video {video}")
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------------------------
# Checkpoints and run folders


@pytest.mark.parametrize("content", ["bytes", "dict"])
def test_resume_from_a_file_that_is_not_a_monopp_checkpoint(capsys, tmp_path, content):
    path = tmp_path / "model.pt"
    if content == "bytes":
        path.write_bytes(b"\x00garbage" * 100)
    else:
        torch.save({"state_dict": {}}, path)  # a torch file, but not ours
    code, err = call(capsys, ["--resume", path])
    needle = "is not a monopp checkpoint" if content == "dict" else "cannot be read"
    assert_usage_error(code, err, f"checkpoint '{path}'" if content == "bytes" else path, needle)
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_resume_with_an_incompatible_config_names_the_field(capsys, world, run):
    before = snapshot(run)
    code, err = call(capsys, ["--resume", run, *argv(world, run, "loss.static_delta=0.5")])
    line = assert_usage_error(code, err, "different config", "loss.static_delta")
    assert "(checkpoint 0.2, now 0.5)" in line
    assert snapshot(run) == before


def test_resume_into_a_folder_that_holds_another_run(capsys, run, tmp_path):
    other = tmp_path / "other"
    (other / "checkpoints").mkdir(parents=True)
    (other / "config.yaml").write_text("model:\n  teacher: true\n")
    (other / "checkpoints" / "last.pt").write_bytes(b"another run's weights")
    before, run_before = snapshot(other), snapshot(run)
    code, err = call(capsys, ["--resume", run, "--run-dir", other])
    assert_usage_error(code, err, f"run folder '{other}' already holds a run", "--overwrite")
    assert snapshot(other) == before and snapshot(run) == run_before


def test_resume_a_checkpoint_copied_into_a_run_of_another_config(capsys, run, tmp_path):
    other = tmp_path / "other"
    (other / "checkpoints").mkdir(parents=True)
    text = (run / "config.yaml").read_text()
    assert "static_delta: 0.2\n" in text
    (other / "config.yaml").write_text(text.replace("static_delta: 0.2\n", "static_delta: 0.5\n"))
    os.link(run / "checkpoints" / "last.pt", other / "checkpoints" / "last.pt")  # no 300 MB copy
    before = snapshot(other)
    line = assert_usage_error(*call(capsys, ["--resume", other]), "holds a run of a different")
    assert "loss.static_delta (checkpoint 0.2, folder 0.5)" in line and "--run-dir NEW" in line
    assert snapshot(other) == before


def test_a_new_run_in_a_folder_that_holds_a_run_is_refused(capsys, world, run):
    before = snapshot(run)
    code, err = call(capsys, argv(world, run))
    assert_usage_error(code, err, "already holds a run", f"--resume {run}", "--overwrite")
    assert snapshot(run) == before


def test_overwrite_replaces_the_earlier_run_and_keeps_other_files(capsys, world, tmp_path):
    folder = tmp_path / "run"
    for name in ("checkpoints", "tensorboard"):
        (folder / name).mkdir(parents=True)
    (folder / "config.yaml").write_text("train:\n  seed: 7\n")
    (folder / "train_log.jsonl").write_text('{"step": 1}\n{"step": 2}\n{"step": 3}\n')
    (folder / "checkpoints" / "best.pt").write_bytes(b"old best")
    (folder / "tensorboard" / "events.out.tfevents.old").write_bytes(b"old events")
    (folder / "notes.txt").write_text("mine")
    code = main(argv(world, folder, "train.max_steps=1", "--overwrite"))
    out = capsys.readouterr().out
    assert code == 0 and "--overwrite: removed the earlier run's" in out
    assert (folder / "notes.txt").read_text() == "mine"
    assert len((folder / "train_log.jsonl").read_text().splitlines()) == 1  # this run's only
    assert load_checkpoint(folder / "checkpoints" / "last.pt")["step"] == 1
    # the earlier best.pt is gone; a one-step run validated no epoch, so it has none
    assert not (folder / "checkpoints" / "best.pt").exists()
    assert not (folder / "tensorboard" / "events.out.tfevents.old").exists()


def test_a_run_folder_that_cannot_be_created(capsys, world, tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a file where a folder should be")
    code, err = call(capsys, argv(world, blocker / "run"))
    assert_usage_error(code, err, f"'{blocker / 'run'}' cannot be created", "is not a folder")
    assert blocker.read_text() == "a file where a folder should be"


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_a_read_only_parent_folder(capsys, world, tmp_path):
    parent = tmp_path / "locked"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        code, err = call(capsys, argv(world, parent / "run"))
    finally:
        parent.chmod(0o755)
    assert_usage_error(code, err, "cannot be written", "read-only")
    assert list(parent.iterdir()) == []


def test_resume_into_a_new_folder_may_change_the_step_limit(capsys, run, tmp_path):
    """The resumable fields (here train.max_steps) may change; the run continues elsewhere."""
    before = snapshot(run)
    new = tmp_path / "longer"
    assert main(["--resume", str(run), "--run-dir", str(new), "train.max_steps=2"]) == 0
    assert "resuming" in capsys.readouterr().out
    assert load_checkpoint(new / "checkpoints" / "last.pt")["step"] == 2
    steps = [line for line in (new / "train_log.jsonl").read_text().splitlines()]
    assert len(steps) == 1 and '"step": 2' in steps[0]  # only the step done here
    assert snapshot(run) == before


# ---------------------------------------------------------------------------------------------
# The other command lines: a file that is not a monopp checkpoint


@pytest.fixture()
def foreign_checkpoint(tmp_path):
    path = tmp_path / "foreign.pt"
    torch.save({"model": {}}, path)
    return path


def test_evaluate_infer_export_refuse_a_foreign_checkpoint(capsys, world, foreign_checkpoint):
    from monopp import evaluate, export, infer

    out = foreign_checkpoint.parent / "out"
    image = out.parent / "frame.png"
    Image.new("RGB", (128, 64)).save(image)
    cases = [
        (evaluate.main, ["--split", "synthetic", "--data-path", world, "--output", out,
                         "--num-workers", "0", "--quiet"]),
        (infer.main, ["--input", image, "--output", out, "--quiet"]),
        (export.main, ["--output", out.parent / "model.onnx"]),
    ]  # fmt: skip
    for entry, extra in cases:
        args = ["--checkpoint", str(foreign_checkpoint), *map(str, extra)]
        code = entry(args)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, (entry.__module__, err)
        assert len(err) == 1 and "is not a monopp checkpoint" in err[0], err
        assert str(foreign_checkpoint) in err[0]
        assert not out.exists() and not (out.parent / "model.onnx").exists()


def test_a_checkpoint_whose_weights_do_not_fit_its_config(capsys, tmp_path):
    from monopp import export
    from monopp.config import config_to_dict, load_config
    from monopp.deploy.model import DepthModel
    from monopp.utils.checkpoint import save_checkpoint

    cfg = load_config([REPO / "configs/synthetic_tiny.yaml"])
    key, value = next(iter(DepthModel(18, 0.1, 100.0, 64, 128).state_dict().items()))
    wrong = torch.zeros(value.shape[0] + 1, *value.shape[1:])  # another network's tensor
    path = save_checkpoint(
        {"config": config_to_dict(cfg), "model": {f"{key}": wrong}}, tmp_path / "mixed.pt"
    )
    code = export.main(["--checkpoint", str(path), "--output", str(tmp_path / "m.onnx")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"checkpoint '{path}' does not match its config's 18-layer student" in err[0]
    assert "size mismatch" in err[0] and key in err[0]
    assert not (tmp_path / "m.onnx").exists()
