"""scripts/synthetic_study.py: the epoch budget, the probe, the table, skipping and resuming."""

import json
from pathlib import Path

import pytest
from script_modules import script_module

from monopp.config import load_config
from monopp.evaluation.report import ABLATION_COLUMNS

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "configs" / "synthetic_demo.yaml"
TINY = REPO / "configs" / "synthetic_tiny.yaml"
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


@pytest.fixture(scope="module")
def study():
    with script_module("synthetic_study") as module:
        yield module


def _tiny_data(tmp_path):
    data = tmp_path / "synthetic"
    return [f"data.data_path={data}", f"data.splits_dir={data / 'splits'}",
            "data.synthetic.sequences=3", "data.synthetic.frames=4", "model.num_scales=1",
            "train.device=cpu"]  # fmt: skip


def test_epochs_scale_by_one_factor_to_fit_the_budget(study):
    seconds = {"warmup": 10.0, "homography": 10.0, "distill": 10.0}
    base = {"warmup": 1, "homography": 3, "distill": 1}
    assert study.scale_epochs(base, seconds, 100) == ({"warmup": 2, "homography": 6,
                                                       "distill": 2}, 100)  # fmt: skip
    # Just under: the factor drops below 2; 3 x 1.8 rounds to 5, 1 x 1.8 to 2.
    assert study.scale_epochs(base, seconds, 99.9)[0] == {"warmup": 2, "homography": 5,
                                                          "distill": 2}  # fmt: skip
    # The paper's 5/15/5 keeps its proportions, whatever each stage's epoch costs.
    paper = {"warmup": 5, "homography": 15, "distill": 5}
    assert study.scale_epochs(paper, {"warmup": 1, "homography": 2, "distill": 1}, 80)[0] == {
        "warmup": 10, "homography": 30, "distill": 10}  # fmt: skip
    # Less than one epoch per stage fits: one epoch per stage, and the estimate says so.
    epochs, planned = study.scale_epochs(base, seconds, 5)
    assert epochs == {"warmup": 1, "homography": 1, "distill": 1} and planned == 30
    # A stage of 0 epochs stays off and needs no time estimate.
    epochs, planned = study.scale_epochs({"warmup": 0, "homography": 2, "distill": 1},
                                         {"homography": 4.0, "distill": 2.0}, 60)  # fmt: skip
    assert epochs == {"warmup": 0, "homography": 12, "distill": 6} and planned == 60
    with pytest.raises(ValueError, match="0 epochs"):
        study.scale_epochs({"warmup": 0}, {}, 10)
    with pytest.raises(ValueError, match="no positive epoch time"):
        study.scale_epochs(base, {"warmup": 1.0}, 10)
    assert study.scale_milestones([15, 20], 25, 5) == [3, 4]
    assert study.scale_milestones([], 25, 5) == []
    assert study.schedule_overrides({"warmup": 2, "homography": 6, "distill": 2}, [3, 6]) == [
        "schedule.warmup.epochs=2", "schedule.homography.epochs=6", "schedule.distill.epochs=2",
        "optim.lr_milestones=[3,6]"]  # fmt: skip


def test_rows_in_table3_order_with_layered_configs(study):
    rows = study.discover_rows(DEMO, REPO / "configs" / "ablations")
    names = [r.name for r in rows]
    assert names == list(study.TABLE3_ORDER)
    no_pp = rows[names.index("no_pp")]
    assert no_pp.configs == [DEMO, REPO / "configs" / "ablations" / "no_pp.yaml"]
    assert no_pp.description.startswith("Table 3, row 7")
    command = study.train_command(no_pp, Path("runs/study/no_pp"), ["schedule.warmup.epochs=2"])
    assert command[1:] == ["-m", "monopp.train", "--config", str(DEMO), "--config",
                           str(no_pp.configs[1]), "--run-dir", "runs/study/no_pp",
                           "--overwrite", "schedule.warmup.epochs=2"]  # fmt: skip
    cfg = load_config([DEMO])
    evaluate = study.evaluate_command(cfg, Path("runs/study/no_pp"))
    checkpoint = "runs/study/no_pp/checkpoints/last.pt"
    assert evaluate[1:5] == ["-m", "monopp.evaluate", "--checkpoint", checkpoint]
    assert evaluate[evaluate.index("--split") + 1] == "synthetic"
    assert evaluate[evaluate.index("--output") + 1] == "runs/study/no_pp"
    assert "--scaling" in evaluate and evaluate[evaluate.index("--scaling") + 1] == "both"


def _metrics(abs_rel, ratio):
    metric = dict(zip(METRICS, (abs_rel, 1.5, 6.0, 0.3, 0.7, 0.9, 0.96), strict=True))
    median = {**metric, "abs_rel": abs_rel * 0.9, "ratio_median": ratio, "ratio_std": 0.04}
    return {"metric": metric, "median": median, "split": "synthetic", "num_images": 30}


def test_the_table_in_table3_format(study):
    full = study.Row("full", [DEMO], "the full model", dict.fromkeys(ABLATION_COLUMNS, True))
    full.result = {"metrics": _metrics(0.1234, 1.02), "epochs": {"warmup": 2, "homography": 6,
                   "distill": 2}, "planned_s": 540, "train_s": 600, "status": "done"}  # fmt: skip
    off = study.Row("no_teacher", [DEMO, Path("x.yaml")], "no teacher",
                    dict.fromkeys(ABLATION_COLUMNS, False))  # fmt: skip
    off.result = {"status": "training failed (exit 1)"}
    text = study.study_table([off, full], minutes=10)
    lines = text.splitlines()
    header = next(line for line in lines if "AbsRel" in line and "L_res" in line)
    assert header == ("|  | L_res | L_pp | L_consist | L_homo | M_static | M_cert | AbsRel | "
                      "SqRel | RMSE | RMSElog | d1 | d2 | d3 |")  # fmt: skip
    assert ("| MonoPP (full) | ✓ | ✓ | ✓ | ✓ | ✓ | ✓ | 0.123 | 1.500 | 6.000 | 0.300 | "
            "0.700 | 0.900 | 0.960 |") in lines  # fmt: skip
    assert "| `no_teacher` | x | x | x | x | x | x | - | - | - | - | - | - | - |" in lines
    assert ("| MonoPP (full) | 1.020 | 0.040 | 0.111 | PASS | 2/6/2 | 9.0 min | 10.0 min | "
            "done |") in lines  # fmt: skip
    assert "training failed (exit 1) |" in text and "10 minutes of training per row" in text
    assert "- `no_teacher` (" in text and "): no teacher" in text


def test_a_row_with_metrics_is_skipped_and_the_others_are_listed(study, tmp_path, capsys):
    out = tmp_path / "study"
    (out / "full").mkdir(parents=True)
    (out / "full" / "metrics.json").write_text(json.dumps(_metrics(0.2, 0.95)))
    plan = {"epochs": {"warmup": 1, "homography": 3, "distill": 1}, "planned_s": 300.0,
            "train_s": 290.0}  # fmt: skip
    (out / "full" / "study_run.json").write_text(json.dumps(plan))
    (out / "no_pp").mkdir()
    (out / "no_pp" / "metrics.json").write_text(json.dumps(_metrics(0.3, 1.5)))
    argv = ["--minutes-per-run", "5", "--out", str(out), "--only", "full"]
    assert study.main(argv) == 0
    assert "metrics.json exists, skipped" in capsys.readouterr().out
    text = (out / "study.md").read_text()
    assert "| MonoPP (full) | ✓ | ✓ | ✓ | ✓ | ✓ | ✓ | 0.200 |" in text
    assert "| 0.950 | 0.040 | 0.180 | PASS | 1/3/1 | 5.0 min | 4.8 min | done |" in text
    assert "| `no_pp` | ✓ | x | ✓ | ✓ | ✓ | ✓ | 0.300 |" in text  # kept from an earlier run
    saved = json.loads((out / "study.json").read_text())
    rows = {r["name"]: r for r in saved["rows"]}
    assert list(rows) == list(study.TABLE3_ORDER) and saved["minutes_per_run"] == 5
    assert rows["full"]["status"] == "done" and rows["homo_only"]["status"] == "not run"
    assert rows["full"]["metrics"]["metric"]["abs_rel"] == 0.2
    assert rows["no_pp"]["flags"]["L_pp"] is False


def test_bad_arguments_exit_2(study, tmp_path, capsys):
    base = ["--minutes-per-run", "1", "--out", str(tmp_path)]
    assert study.main([*base, "--only", "full,nope"]) == 2
    assert "unknown row(s) ['nope']" in capsys.readouterr().err
    assert study.main(["--minutes-per-run", "0", "--out", str(tmp_path)]) == 2
    assert study.main([*base, "data.heigth=3"]) == 2
    assert "did you mean" in capsys.readouterr().err


def test_the_probe_times_every_stage(study, tmp_path):
    from monopp.data.synthetic import ensure_dataset

    cfg = load_config([TINY], [*_tiny_data(tmp_path), "train.val_every_epochs=1"])
    ensure_dataset(cfg.data, quiet=True)
    timing = study.probe(cfg, steps=0)  # one step per stage, timed as it comes
    assert set(timing["step_s"]) == {"warmup", "homography", "distill"}
    assert all(t > 0 for t in timing["step_s"].values())
    assert timing["steps_per_epoch"] == 1 and timing["val_s"] > 0 and timing["save_s"] > 0
    per_epoch = study.epoch_seconds(cfg, timing)
    saves = 1 + 1 / cfg.train.checkpoint_every_steps  # each epoch's and the periodic ones
    expected = timing["step_s"]["distill"] + timing["val_s"] + saves * timing["save_s"]
    assert per_epoch["distill"] == pytest.approx(expected)


@pytest.mark.slow
def test_two_rows_train_evaluate_and_resume(study, tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["--minutes-per-run", "0.5", "--out", str(out), "--only", "full,no_teacher",
            "--config", str(TINY), "--probe-steps", "1", *_tiny_data(tmp_path),
            "train.val_every_epochs=0"]  # fmt: skip
    assert study.main(argv) == 0
    for name in ("full", "no_teacher"):
        metrics = json.loads((out / name / "metrics.json").read_text())
        assert metrics["num_images"] == 4 and "ratio_median" in metrics["median"]
        plan = json.loads((out / name / "study_run.json").read_text())
        assert plan["epochs"] == {"warmup": 1, "homography": 1, "distill": 1}
        log = (out / name / "train_log.jsonl").read_text().splitlines()
        assert [json.loads(line)["stage"] for line in log] == ["warmup", "homography", "distill"]
    text = (out / "study.md").read_text()
    assert "| `no_teacher` | x | x | x | x | x | x |" in text
    capsys.readouterr()
    assert study.main(argv) == 0  # everything has metrics: nothing is trained again
    assert capsys.readouterr().out.count("skipped") == 2
