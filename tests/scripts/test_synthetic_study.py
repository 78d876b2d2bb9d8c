"""scripts/synthetic_study.py: the epoch budget, the probe, seeds and their spread, the table,
skipping and resuming per (row, seed)."""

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


def _done(abs_rel, ratio=1.0, **plan):
    return {**plan, "metrics": _metrics(abs_rel, ratio), "status": "done"}


def test_mean_and_std_over_seeds_by_hand(study):
    runs = {0: _done(0.2, 0.9), 1: _done(0.3, 1.0), 2: _done(0.4, 1.2),
            3: {"status": "training failed (exit 1)"}}  # fmt: skip
    summary = study.aggregate(runs)
    assert summary["seeds_done"] == [0, 1, 2] and summary["n"] == 3  # the failed seed is out
    mean, std = summary["mean"], summary["std"]
    assert mean["metric"]["abs_rel"] == pytest.approx(0.3, abs=1e-12)
    assert std["metric"]["abs_rel"] == pytest.approx(0.1, abs=1e-12)  # sample std, n - 1
    # ratio 0.9, 1.0, 1.2: mean 31/30, deviations -4/30, -1/30, 5/30; (16 + 1 + 25) / 900 / 2
    assert mean["median"]["ratio_median"] == pytest.approx(31 / 30, abs=1e-12)
    assert std["median"]["ratio_median"] == pytest.approx((42 / 900 / 2) ** 0.5, abs=1e-12)
    assert mean["median"]["abs_rel"] == pytest.approx(0.27, abs=1e-12)
    assert std["median"]["abs_rel"] == pytest.approx(0.09, abs=1e-12)
    assert mean["median"]["ratio_std"] == pytest.approx(0.04) and std["median"]["ratio_std"] == 0
    assert mean["metric"]["rmse"] == pytest.approx(6.0) and std["metric"]["rmse"] == 0
    assert set(mean["metric"]) == set(METRICS)
    # the claim: ratio within 1 +- 0.1 (0.9 counts, 1.2 does not), AbsRel within 1.3 x
    assert summary["metric_claim"] == {"passed": 2, "of": 3, "text": "2/3 seeds"}
    one = study.aggregate({0: _done(0.2)})
    assert one["mean"]["metric"]["abs_rel"] == 0.2 and one["std"]["metric"]["abs_rel"] is None
    nan = study.aggregate({0: _done(0.2), 1: _done(float("nan"))})
    assert nan["n"] == 2 and nan["mean"]["metric"]["abs_rel"] is None  # not hidden
    none = study.aggregate({0: {"status": "not run"}})
    assert none["n"] == 0 and none["mean"]["metric"] == {}
    assert none["metric_claim"]["text"] == "-"


def _row(study, name, abs_rels, on=True):
    row = study.Row(name, [DEMO], name, dict.fromkeys(ABLATION_COLUMNS, on))
    row.runs = {s: _done(a, 1.0, epochs={"warmup": 1, "homography": 2, "distill": 1},
                         planned_s=240, train_s=250 + 10 * s)
                for s, a in enumerate(abs_rels)}  # fmt: skip
    return row


@pytest.mark.parametrize(
    ("full", "homo", "difference", "spread", "verdict"),
    [
        ((0.10, 0.12, 0.14), (0.20, 0.22, 0.24), -0.10, 0.02 * 2**0.5, "win"),
        ((0.20, 0.22, 0.24), (0.10, 0.12, 0.14), +0.10, 0.02 * 2**0.5, "loss"),
        ((0.20, 0.25, 0.30), (0.22, 0.24, 0.26), +0.01, (0.05**2 + 0.02**2) ** 0.5,
         "within the spread"),
        ((0.20, 0.26, 0.32), (0.30, 0.32, 0.34), -0.06, (0.06**2 + 0.02**2) ** 0.5,
         "within the spread"),  # better on the mean, but not by more than the spread
    ],
)  # fmt: skip
def test_full_against_homo_only(study, full, homo, difference, spread, verdict):
    rows = [_row(study, "homo_only", homo), _row(study, "full", full)]
    (metric, scaled) = study.full_vs_baseline(rows)
    assert metric.label == "AbsRel" and metric.verdict == verdict
    assert metric.difference == pytest.approx(difference, abs=1e-12)
    assert metric.spread == pytest.approx(spread, abs=1e-12)
    # median-scaled AbsRel is 0.9 x AbsRel here: the same ranking, 0.9 x the numbers
    assert scaled.label == "median-scaled AbsRel" and scaled.verdict == verdict
    assert scaled.difference == pytest.approx(0.9 * difference, abs=1e-12)
    sentence = (f"full - homo_only AbsRel: {difference:+.3f} +- {spread:.3f} (mean +- "
                f"combined std over 3 seeds): {verdict} (")  # fmt: skip
    assert metric.sentence().startswith(sentence)
    text = study.study_table(rows, minutes=5, seeds=[0, 1, 2])
    assert f"- {sentence}" in text
    answer = {"win": "yes, by more than", "loss": "no, homo_only is better",
              "within the spread": "not by more than the seeds' spread"}[verdict]  # fmt: skip
    assert f"Does the full model beat `homo_only` on AbsRel? {answer}" in text


def test_no_verdict_without_a_spread(study):
    rows = [_row(study, "homo_only", (0.2, 0.3)), _row(study, "full", (0.1,))]
    (metric, _) = study.full_vs_baseline(rows)
    assert metric.verdict is None and metric.spread is None
    assert metric.difference == pytest.approx(-0.15, abs=1e-12)
    assert metric.sentence() == (
        "full - homo_only AbsRel: -0.150 over 1 and 2 seeds: no spread to read it against "
        "(it takes two seeds of each row)"
    )
    rows[1].runs = {}
    assert "not available (0 and 2 seeds finished)" in study.full_vs_baseline(rows)[0].sentence()
    assert study.full_vs_baseline(rows[1:]) == []  # no homo_only row: nothing to say


def test_the_table_in_table3_format(study):
    full = _row(study, "full", (0.1234, 0.1434, 0.1334))
    full.runs[2]["epochs"] = {"warmup": 1, "homography": 1, "distill": 1}
    off = study.Row("no_teacher", [DEMO, Path("x.yaml")], "no teacher",
                    dict.fromkeys(ABLATION_COLUMNS, False))  # fmt: skip
    off.runs = {0: {"status": "training failed (exit 1)"}, 1: _done(0.5, 2.0)}
    text = study.study_table([off, full], minutes=10, seeds=[0, 1, 2])
    lines = text.splitlines()
    assert lines[0] == "# Table 3 on the synthetic world (3 seeds)"
    assert "10 minutes of training per run, 3 seeds per row (train.seed = 0, 1, 2)" in text
    header = next(line for line in lines if "AbsRel" in line and "L_res" in line)
    assert header == ("|  | L_res | L_pp | L_consist | L_homo | M_static | M_cert | AbsRel | "
                      "SqRel | RMSE | RMSElog | d1 | d2 | d3 |")  # fmt: skip
    assert ("| MonoPP (full) | ✓ | ✓ | ✓ | ✓ | ✓ | ✓ | 0.133 +- 0.010 | 1.500 +- 0.000 | "
            "6.000 +- 0.000 | 0.300 +- 0.000 | 0.700 +- 0.000 | 0.900 +- 0.000 | "
            "0.960 +- 0.000 |") in lines  # fmt: skip
    # one seed finished: its values alone, no spread
    assert ("| `no_teacher` | x | x | x | x | x | x | 0.500 | 1.500 | 6.000 | 0.300 | 0.700 | "
            "0.900 | 0.960 |") in lines  # fmt: skip
    assert ("| MonoPP (full) | 1.000 +- 0.000 | 0.040 +- 0.000 | 0.120 +- 0.009 | 3/3 seeds | "
            "1/2/1, 1/1/1 | 4.0 min | 4.3 min | 3/3 | done |") in lines  # fmt: skip
    assert ("| `no_teacher` | 2.000 | 0.040 | 0.450 | 0/1 seeds | - | - | - | 1/3 | 1/3 done; "
            "seed 0: training failed (exit 1); seed 2: not run |") in lines  # fmt: skip
    assert "- `no_teacher` (" in text and "): no teacher" in text
    assert "Does the full model beat" not in text  # no homo_only row in this table


def _fake_runs(study, monkeypatch, probes):
    """Replace the subprocesses and the probe: record the commands, write what they would."""
    commands = []

    def run(command):
        commands.append(command)
        if "monopp.evaluate" in command:
            folder = Path(command[command.index("--output") + 1])
            seed = int(folder.name.removeprefix("seed_"))
            (folder / "metrics.json").write_text(json.dumps(_metrics(0.2 + 0.01 * seed, 1.0)))
        elif "--run-dir" in command:
            folder = Path(command[command.index("--run-dir") + 1])
            (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
            (folder / "checkpoints" / "last.pt").write_bytes(b"")
        return 0, 60.0

    def probe(cfg, steps=3):
        probes.append(cfg.train.seed)
        return {"step_s": {"warmup": 1.0, "homography": 2.0, "distill": 2.0}, "val_s": 0.0,
                "save_s": 0.0, "steps_per_epoch": 10, "setup_s": 5.0}  # fmt: skip

    monkeypatch.setattr(study, "_run", run)
    monkeypatch.setattr(study, "probe", probe)
    return commands


def test_skip_resume_and_start_per_row_and_seed(study, tmp_path, monkeypatch, capsys):
    out = tmp_path / "study"
    plan = {"minutes_per_run": 2.0, "epochs": {"warmup": 2, "homography": 3, "distill": 1},
            "lr_milestones": [4], "planned_s": 100.0, "train_s": 90.0}  # fmt: skip
    done, stopped = out / "full" / "seed_0", out / "full" / "seed_1"
    for seed, folder in enumerate((done, stopped)):
        folder.mkdir(parents=True)
        (folder / "study_run.json").write_text(json.dumps({**plan, "seed": seed}))
    (done / "metrics.json").write_text(json.dumps(_metrics(0.25, 0.95)))
    (stopped / "checkpoints").mkdir()
    (stopped / "checkpoints" / "last.pt").write_bytes(b"")
    probes = []
    commands = _fake_runs(study, monkeypatch, probes)
    argv = ["--minutes-per-run", "2", "--out", str(out), "--only", "full,homo_only",
            "--config", str(TINY)]  # fmt: skip
    assert study.main(argv) == 0
    console = capsys.readouterr().out
    assert ("2 rows x 3 seeds (0, 1, 2) x 2 min = 12 min (0.2 h) of training, a probe a row on "
            "top; 1 of the 6 runs have metrics (skipped): 10 min left") in console  # fmt: skip
    assert "full seed 0: metrics.json exists, skipped" in console
    trains = [c for c in commands if "monopp.train" in c]
    where = [c[c.index("--resume") + 1] if "--resume" in c else c[c.index("--run-dir") + 1]
             for c in trains]  # fmt: skip
    # seed by seed (every row's seed 0, then seed 1, ...), the rows in Table 3's order;
    # full's seed 0 is not trained again
    assert where == [str(out / n / f"seed_{s}") for s, n in
                     [(0, "homo_only"), (1, "homo_only"), (1, "full"), (2, "homo_only"),
                      (2, "full")]]  # fmt: skip
    assert "--resume" in trains[2] and "--overwrite" not in trains[2]  # full seed 1 resumed
    for command in trains[:2] + trains[3:]:
        seed = int(Path(command[command.index("--run-dir") + 1]).name.removeprefix("seed_"))
        assert [t for t in command if t.startswith("train.seed=")] == [f"train.seed={seed}"]
        assert "--overwrite" in command
    # full's seed 2 takes full's schedule (no probe); homo_only probes once, for its seed 0
    assert probes == [0]
    assert trains[4][-5:] == ["train.seed=2", "schedule.warmup.epochs=2",
                              "schedule.homography.epochs=3", "schedule.distill.epochs=1",
                              "optim.lr_milestones=[4]"]  # fmt: skip
    homo = [json.loads((out / "homo_only" / f"seed_{s}" / "study_run.json").read_text())
            for s in (0, 1, 2)]  # fmt: skip
    assert homo[0]["schedule_from_seed"] is None and homo[0]["probe"] is not None
    assert [h["schedule_from_seed"] for h in homo[1:]] == [0, 0]
    assert homo[1]["epochs"] == homo[2]["epochs"] == homo[0]["epochs"]
    assert [h["seed"] for h in homo] == [0, 1, 2]
    resumed = json.loads((stopped / "study_run.json").read_text())
    assert resumed["train_s"] == 150.0  # 90 before the interruption + 60 of the resumed run
    saved = json.loads((out / "study.json").read_text())
    assert saved["version"] == 2 and saved["seeds"] == [0, 1, 2]
    rows = {r["name"]: r for r in saved["rows"]}
    full = rows["full"]
    assert full["status"] == "done" and full["n"] == 3 and [r["seed"] for r in full["runs"]] == [
        0, 1, 2]  # fmt: skip
    assert full["runs"][0]["metrics"]["metric"]["abs_rel"] == 0.25
    # 0.25 (kept), 0.21 and 0.22 (the fake evaluations): mean 0.68 / 3
    assert full["mean"]["metric"]["abs_rel"] == pytest.approx(0.68 / 3)
    assert full["metric_claim"]["text"] == "3/3 seeds"
    assert rows["no_pp"]["status"] == "not run" and rows["no_pp"]["n"] == 0
    assert saved["full_vs_homo_only"][0]["metric"] == "AbsRel"
    capsys.readouterr()
    commands.clear()
    assert study.main(argv) == 0  # everything has metrics: nothing runs again
    assert commands == [] and capsys.readouterr().out.count("metrics.json exists, skipped") == 6


def test_equal_steps_trains_every_row_on_the_config_s_schedule(
    study, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "study"
    probes = []
    commands = _fake_runs(study, monkeypatch, probes)
    argv = ["--equal-steps", "--out", str(out), "--only", "full,homo_only", "--seeds", "0", "1",
            "--config", str(TINY), "schedule.homography.epochs=3",
            "optim.lr_milestones=[4]"]  # fmt: skip
    assert study.main(argv) == 0
    assert probes == []  # no probe: the schedule is the config's, not a budget's
    trains = [c for c in commands if "monopp.train" in c]
    assert len(trains) == 4
    tiny = load_config([str(TINY)], ["schedule.homography.epochs=3"])
    want = [f"schedule.warmup.epochs={tiny.schedule.warmup.epochs}",
            "schedule.homography.epochs=3",
            f"schedule.distill.epochs={tiny.schedule.distill.epochs}",
            "optim.lr_milestones=[4]"]  # fmt: skip
    for command in trains:  # every row and seed: the same steps
        assert command[-4:] == want, command
    plans = [json.loads((out / n / f"seed_{s}" / "study_run.json").read_text())
             for n in ("full", "homo_only") for s in (0, 1)]  # fmt: skip
    assert all(p["equal_steps"] and p["probe"] is None and p["minutes_per_run"] is None
               for p in plans)  # fmt: skip
    console = capsys.readouterr().out
    assert "every run on the config's own schedule" in console
    assert "(--equal-steps, no probe)" in console
    assert "equal steps" in (out / "study.md").read_text().splitlines()[2]
    assert json.loads((out / "study.json").read_text())["equal_steps"] is True


def test_a_budget_or_equal_steps_not_both_nor_neither(study, tmp_path, capsys):
    both = ["--equal-steps", "--minutes-per-run", "1", "--out", str(tmp_path)]
    assert study.main(both) == 2
    assert "not both" in capsys.readouterr().err
    assert study.main(["--out", str(tmp_path)]) == 2
    assert "--minutes-per-run N (equal wall time a run) or --equal-steps" in (
        capsys.readouterr().err
    )


def test_a_row_left_out_keeps_its_seeds(study, tmp_path, monkeypatch):
    out = tmp_path / "study"
    for seed, abs_rel in ((0, 0.3), (1, 0.5)):
        folder = out / "no_pp" / f"seed_{seed}"
        folder.mkdir(parents=True)
        (folder / "metrics.json").write_text(json.dumps(_metrics(abs_rel, 1.5)))
    _fake_runs(study, monkeypatch, [])
    argv = ["--minutes-per-run", "1", "--out", str(out), "--only", "full", "--seeds", "0", "1",
            "--config", str(TINY)]  # fmt: skip
    assert study.main(argv) == 0
    text = (out / "study.md").read_text()
    assert "| `no_pp` | ✓ | x | ✓ | ✓ | ✓ | ✓ | 0.400 +- 0.141 |" in text
    assert "(2 seeds)" in text.splitlines()[0]


def test_a_single_seed_study_is_refused(study, tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    (out / "study.json").write_text(json.dumps({"minutes_per_run": 5, "rows": []}))
    argv = ["--minutes-per-run", "1", "--out", str(out)]
    assert study.main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out / 'study.json'} is a single-seed study" in err and "another --out" in err
    assert json.loads((out / "study.json").read_text()) == {"minutes_per_run": 5, "rows": []}
    (out / "study.json").unlink()
    (out / "full").mkdir()
    (out / "full" / "metrics.json").write_text(json.dumps(_metrics(0.3, 1.0)))
    assert study.main(argv) == 2
    assert f"{out / 'full' / 'metrics.json'} is a single-seed run of row full" in (
        capsys.readouterr().err)  # fmt: skip


def test_bad_arguments_exit_2(study, tmp_path, capsys):
    base = ["--minutes-per-run", "1", "--out", str(tmp_path)]
    assert study.main([*base, "--only", "full,nope"]) == 2
    assert "unknown row(s) ['nope']" in capsys.readouterr().err
    assert study.main(["--minutes-per-run", "0", "--out", str(tmp_path)]) == 2
    assert study.main([*base, "data.heigth=3"]) == 2
    assert "did you mean" in capsys.readouterr().err
    assert study.main([*base, "--seeds", "0", "0"]) == 2
    assert "--seeds must be distinct" in capsys.readouterr().err
    assert study.main([*base, "--seeds", "-1"]) == 2
    assert study.main([*base, "train.seed=3"]) == 2
    assert "train.seed is set per run by --seeds" in capsys.readouterr().err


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
def test_two_rows_two_seeds_train_evaluate_and_skip(study, tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["--minutes-per-run", "0.5", "--out", str(out), "--only", "full,homo_only",
            "--seeds", "0", "1", "--config", str(TINY), "--probe-steps", "1",
            *_tiny_data(tmp_path), "train.val_every_epochs=0"]  # fmt: skip
    assert study.main(argv) == 0
    assert "2 rows x 2 seeds (0, 1) x 0.5 min = 2 min" in capsys.readouterr().out
    for name in ("full", "homo_only"):
        results = []
        for seed in (0, 1):
            run = out / name / f"seed_{seed}"
            metrics = json.loads((run / "metrics.json").read_text())
            assert metrics["num_images"] == 4 and "ratio_median" in metrics["median"]
            plan = json.loads((run / "study_run.json").read_text())
            assert plan["epochs"] == {"warmup": 1, "homography": 1, "distill": 1}
            assert f"train.seed={seed}" in plan["command"]
            assert load_config([run / "config.yaml"]).train.seed == seed
            log = (run / "train_log.jsonl").read_text().splitlines()
            assert [json.loads(line)["stage"] for line in log] == ["warmup", "homography",
                                                                   "distill"]  # fmt: skip
            results.append(metrics["metric"]["abs_rel"])
        assert results[0] != results[1]  # the seeds trained different models
    saved = json.loads((out / "study.json").read_text())
    full = next(r for r in saved["rows"] if r["name"] == "full")
    assert full["n"] == 2 and full["std"]["metric"]["abs_rel"] > 0
    text = (out / "study.md").read_text()
    assert "| `homo_only` | x | x | x | ✓ | x | x | " in text and " +- " in text
    assert "- full - homo_only AbsRel: " in text and "(mean +- combined std over 2 seeds)" in text
    capsys.readouterr()
    assert study.main(argv) == 0  # everything has metrics: nothing is trained again
    assert capsys.readouterr().out.count("metrics.json exists, skipped") == 4
