"""scripts/demo_report.py on a tiny trained and evaluated run (configs/synthetic_tiny.yaml)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from infer_fixtures import write_frames  # tests/, on the path through its conftest.py
from PIL import Image

from monopp.config import dump_yaml, load_config
from monopp.data.loader import build_dataset
from monopp.data.synthetic import ensure_dataset
from monopp.evaluate import main as evaluate
from monopp.evaluation.report import check_metric_claim, format_value
from monopp.trainer import Trainer
from monopp.utils.checkpoint import save_checkpoint

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "demo_report.py"


def _script():
    spec = importlib.util.spec_from_file_location("demo_report", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(run, control): a 3-step tiny run evaluated on its test split; a hand-made control."""
    root = tmp_path_factory.mktemp("demo")
    data, run = root / "synthetic", root / "run"
    cfg = load_config(
        [REPO / "configs" / "synthetic_tiny.yaml"],
        [
            f"data.data_path={data}",
            f"data.splits_dir={data / 'splits'}",
            "data.synthetic.sequences=3",  # 1 train, 1 val, 1 test sequence of 4 frames
            "data.synthetic.frames=4",
            "model.num_scales=1",
            "train.val_every_epochs=0",
            "train.device=cpu",
            f"train.run_dir={run}",
        ],
    )
    ensure_dataset(cfg.data, quiet=True)
    trainer = Trainer(cfg, build_dataset(cfg.data, mode="train"))
    trainer.fit()  # one step per stage; the teacher ends frozen
    assert trainer.step == 3 and trainer.model.teacher_frozen
    state = trainer.state()
    del state["optimizer"]  # not needed to predict; halves the file
    checkpoint = save_checkpoint(state, run / "checkpoints" / "last.pt")
    (run / "config.yaml").write_text(dump_yaml(cfg))
    (run / "epochs.jsonl").write_text("".join(json.dumps({"seconds": 30.0}) + "\n" for _ in "ab"))
    args = ["--checkpoint", str(checkpoint), "--split", "synthetic", "--data-path", str(data),
            "--scaling", "both", "--output", str(run), "--num-workers", "0", "--quiet"]  # fmt: skip
    assert evaluate(args) == 0
    control = root / "control"
    control.mkdir()
    made = json.loads((run / "metrics.json").read_text())
    made["metric"]["abs_rel"], made["median"]["abs_rel"] = 0.1234, 0.1
    made["median"]["ratio_median"], made["median"]["ratio_std"] = 1.0567, 0.0321
    (control / "metrics.json").write_text(json.dumps(made))
    no_teacher = load_config(
        [
            REPO / "configs" / "synthetic_tiny.yaml",
            REPO / "configs" / "ablations" / "no_teacher.yaml",
        ]
    )
    (control / "config.yaml").write_text(dump_yaml(no_teacher))
    return run, control


def test_report_with_the_claim_the_tables_and_the_frames(runs, tmp_path, capsys):
    run, control = runs
    argv = ["--run", str(run), "--control", str(control), "--frames", "2",
            "--kitti", str(tmp_path / "absent"), "--started-at", "0"]  # fmt: skip
    assert _script().main(argv) == 0
    printed = capsys.readouterr().out
    report = run / "report.md"
    assert f"wrote {report}" in printed and "total wall time" in printed
    text = report.read_text()

    # Both claims, PASS/FAIL from the JSON numbers (the control made to pass).
    full = check_metric_claim(json.loads((run / "metrics.json").read_text()))
    assert full.explain() in text and "1.057" in text and "0.032" in text
    assert "- control: PASS: ratio GT/pred 1.057 (std 0.032) within 1 +- 0.1" in text
    assert ("**The claim is met**" if full.passed else "**The claim is NOT met**") in text
    assert f"** for full MonoPP (`{run}`)." in text
    assert "The control passes it too" in text

    # The metric and median rows of the evaluation, and the median ratio.
    metrics = json.loads((run / "metrics.json").read_text())
    row = "| metric | " + " | ".join(
        format_value(metrics["metric"][k])
        for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    )
    assert row in text
    assert f"| {format_value(metrics['median']['ratio_median'])} | " in text
    assert "trained with all of L_res, L_pp, L_consist, L_homo, M_static, M_cert" in text
    assert "trained without any of L_res, L_pp, L_consist, L_homo, M_static, M_cert" in text
    assert "Training took 1.0 min" in text

    # Where the error lies: the per-class numbers of both metrics.json files.
    assert "### Where the error lies" in text
    road = metrics["classes"]["median"]["road"]
    share = f"{100 * road['pixel_share']:.1f}%"
    cells = f"{format_value(road['abs_rel'])} | {format_value(road['a1'])}"
    assert f"| road | {share} | {cells} | {cells} |" in text

    # Two test frames (the test sequence's frames 1 and 2 have both sources), every figure.
    for k in (1, 2):
        for name in ("input", "disparity", "gt_disparity", "m_flat", "m_static", "cloud",
                     "gt_cloud"):  # fmt: skip
            path = run / "report" / f"frame{k}_{name}.png"
            assert path.is_file() and f"(report/{path.name})" in text, path
        assert (run / "report" / f"frame{k}.ply").is_file()
    assert not (run / "report" / "frame3_input.png").exists()
    assert Image.open(run / "report" / "frame1_input.png").size == (384, 192)  # 128x64 x3
    assert Image.open(run / "report" / "frame1_cloud.png").size == (360, 240)
    assert "2011_01_01/2011_01_01_drive_0002_sync 1 l" in text
    assert "stage 'distill'" in text
    assert "Skipped: no KITTI frames under" in text


def test_the_pose_rows_are_the_pose_evaluation_of_each_unseen_drive(runs, tmp_path):
    """The report's pose rows are `monopp.evaluate --pose`'s numbers for each drive."""
    run, control = runs
    argv = ["--run", str(run), "--control", str(control), "--frames", "1"]
    assert _script().main(argv) == 0
    text = (run / "report.md").read_text()
    saved = json.loads((run / "report" / "pose.json").read_text())
    assert list(saved) == ["full MonoPP"]  # the hand-made control has no checkpoint
    cfg = load_config([run / "config.yaml"])
    drives = {"val": "2011_01_01/2011_01_01_drive_0001_sync",
              "test": "2011_01_01/2011_01_01_drive_0002_sync"}  # fmt: skip
    assert [(r["split"], r["drive"]) for r in saved["full MonoPP"]] == list(drives.items())
    for (split, drive), row in zip(drives.items(), saved["full MonoPP"], strict=True):
        out = tmp_path / split
        args = ["--pose", "--checkpoint", str(run / "checkpoints" / "last.pt"),
                "--data-path", cfg.data.data_path, "--sequence", drive,
                "--snippet-length", "4", "--output", str(out), "--quiet"]  # fmt: skip
        assert evaluate(args) == 0
        cli = json.loads((out / "pose_metrics.json").read_text())
        assert row["num_frames"] == cli["num_frames"] == 4 and row["num_snippets"] == 1
        traj = cli["trajectory"]
        assert row["trajectory"]["scale"] == pytest.approx(traj["scale"], rel=1e-9)
        assert row["ate_unaligned"] == pytest.approx(cli["ate_unaligned"], rel=1e-9)
        # The GT side by hand: the path through the camera centres of the drive's poses.txt.
        rows = np.loadtxt(Path(cfg.data.data_path) / drive / "poses.txt").reshape(-1, 3, 4)
        path = np.linalg.norm(np.diff(rows[:, :, 3], axis=0), axis=1).sum()
        assert path > 0.5 and traj["path_length"] == pytest.approx(path, rel=1e-6)
        line = (f"| full MonoPP | {split} | `{drive}` | 4 | {traj['path_length']:.1f} | "
                f"{traj['scale']:.3f} | {cli['ate_unaligned']['mean']:.4f} | "
                f"{cli['ate_aligned']['mean']:.4f} | {traj['final_error']:.2f} m |")  # fmt: skip
        assert line in text, line


def test_the_verdict_names_the_model_that_was_trained(runs, tmp_path):
    """A run trained without L_consist is reported as that model, not as the full one."""
    run, _ = runs
    other = tmp_path / "no_consist"
    other.mkdir()
    (other / "metrics.json").write_text((run / "metrics.json").read_text())
    cfg = load_config([run / "config.yaml", REPO / "configs" / "ablations" / "no_consist.yaml"])
    (other / "config.yaml").write_text(dump_yaml(cfg))
    argv = ["--run", str(other), "--checkpoint", str(run / "checkpoints" / "last.pt"),
            "--frames", "1"]  # fmt: skip
    assert _script().main(argv) == 0
    text = (other / "report.md").read_text()
    claim = check_metric_claim(json.loads((other / "metrics.json").read_text()))
    verdict = "met" if claim.passed else "NOT met"
    assert f"**The claim is {verdict}** for MonoPP without L_consist (`{other}`)." in text
    assert "full MonoPP" not in text and "the full model" not in text


def test_kitti_frames_go_through_monopp_infer(runs, tmp_path, capsys):
    run, _ = runs
    kitti = tmp_path / "shared"
    frames = kitti / "kitti_raw_2011_09_26_image02_seq40" / "input"
    write_frames(frames, 248, 75, 4)
    calib = kitti / "kitti_2011_09_26_calib" / "test_data" / "2011_09_26"
    calib.mkdir(parents=True)
    (calib / "calib_cam_to_cam.txt").write_text(
        "S_rect_02: 1.242000e+03 3.750000e+02\n"
        "P_rect_02: 7.215377e+02 0 6.095593e+02 44.8 0 7.215377e+02 1.728540e+02 0.2 0 0 1 0\n"
    )
    argv = ["--run", str(run), "--frames", "1", "--kitti", str(kitti), "--kitti-frames", "2"]
    assert _script().main(argv) == 0
    assert "python -m monopp.infer --checkpoint" in capsys.readouterr().out
    summary = json.loads((run / "kitti_infer" / "summary.json").read_text())
    assert [f["name"] for f in summary["frames"]] == ["frame0", "frame2"]  # every 2nd
    assert summary["frames"][0]["K"][0][0] == pytest.approx(721.5377 * 248 / 1242, rel=1e-4)
    assert summary["camera_height"]["configured"] == 1.65
    assert summary["colour_range"] == [3.0, 80.0]  # one fixed scale: the frames compare
    text = (run / "report.md").read_text()
    assert "## Real KITTI frames" in text and "(kitti_infer/frame2_disp.png)" in text
    assert "one fixed colour scale for every frame, 3 m (brightest) to 80 m (darkest)" in text
    for frame in summary["frames"]:
        assert (run / "report" / f"kitti_{frame['name']}_input.png").is_file()
        assert f"| {format_value(frame['camera_height'])} | " in text
    assert "control" not in text.split("## Depth metrics")[1].split("## Synthetic")[0]


def test_real_shared_kitti_frames(runs, shared_dir, capsys):
    run, _ = runs
    if not (shared_dir / "data" / "kitti_raw_2011_09_26_image02_seq40").is_dir():
        pytest.skip("the shared KITTI sequence is absent")
    argv = ["--run", str(run), "--frames", "0", "--kitti", str(shared_dir / "data"),
            "--kitti-frames", "2"]  # fmt: skip
    assert _script().main(argv) == 0
    summary = json.loads((run / "kitti_infer" / "summary.json").read_text())
    assert summary["num_frames"] == 2 and summary["frames"][0]["width"] == 1242
    assert summary["frames"][0]["K"][0][0] == pytest.approx(721.5377, rel=1e-6)
    depth = np.load(run / "kitti_infer" / f"{summary['frames'][1]['name']}_depth.npy")
    assert depth.shape == (375, 1242) and np.isfinite(depth).all()
    assert "None shown (--frames 0)." in (run / "report.md").read_text()


def test_missing_metrics_is_a_one_line_error(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"x")
    assert _script().main(["--run", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "metrics.json does not exist" in err[0]
    assert "python -m monopp.evaluate" in err[0]
    assert _script().main(["--run", str(tmp_path / "none")]) == 2
    assert "not found" in capsys.readouterr().err
