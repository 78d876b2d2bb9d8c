"""Markdown tables, the metric-scale claim and the Table 3 flags of monopp.evaluation.report."""

import json
from pathlib import Path

import pytest

from monopp.config import load_config
from monopp.evaluation.report import (
    ABLATION_COLUMNS,
    ablation_flags,
    check_metric_claim,
    class_rows,
    format_value,
    markdown_table,
    metrics_rows,
    read_metrics,
)

REPO = Path(__file__).resolve().parents[2]
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _summary(abs_metric, abs_median, ratio, std=0.05):
    metric = dict(zip(METRICS, (abs_metric, 1.0, 5.0, 0.2, 0.8, 0.9, 0.95), strict=True))
    median = dict(zip(METRICS, (abs_median, 0.9, 4.5, 0.19, 0.85, 0.93, 0.97), strict=True))
    return {"metric": metric, "median": {**median, "ratio_median": ratio, "ratio_std": std}}


@pytest.mark.parametrize(
    ("abs_metric", "abs_median", "ratio", "ratio_ok", "abs_rel_ok"),
    [
        (0.12, 0.10, 1.05, True, True),
        (0.13, 0.10, 0.90, True, True),  # both limits are inclusive
        (0.13, 0.10, 1.10, True, True),
        (0.12, 0.10, 1.11, False, True),
        (0.12, 0.10, 0.85, False, True),
        (0.14, 0.10, 1.00, True, False),
        (None, 0.10, 1.00, True, False),  # a missing number never passes
        (0.12, 0.10, None, False, True),
    ],
)
def test_the_metric_claim(abs_metric, abs_median, ratio, ratio_ok, abs_rel_ok):
    claim = check_metric_claim(_summary(abs_metric, abs_median, ratio))
    assert (claim.ratio_ok, claim.abs_rel_ok) == (ratio_ok, abs_rel_ok)
    assert claim.passed == (ratio_ok and abs_rel_ok)
    assert claim.verdict == ("PASS" if claim.passed else "FAIL")
    assert claim.explain().startswith(claim.verdict + ": ratio GT/pred ")


def test_claim_line_and_custom_limits():
    claim = check_metric_claim(_summary(0.2, 0.1, 1.3, 0.07))
    assert claim.explain() == (
        "FAIL: ratio GT/pred 1.300 (std 0.070) outside 1 +- 0.1; metric AbsRel 0.200 > 1.3 x "
        "median-scaled AbsRel 0.100 (x2.00)"
    )
    assert check_metric_claim(_summary(0.2, 0.1, 1.3), 0.5, 2.0).passed
    assert claim.abs_rel_ratio == pytest.approx(2.0)


def test_tables_and_values(tmp_path):
    assert format_value(0.12345) == "0.123" and format_value(2.0, 1) == "2.0"
    assert format_value(None) == format_value(float("nan")) == format_value("x") == "n/a"
    assert markdown_table(["a", "b|c"], [[1, "x|y"]]) == (
        "| a | b\\|c |\n| --- | --- |\n| 1 | x\\|y |"
    )
    table = metrics_rows(_summary(0.12, 0.1, 1.02, 0.03)).splitlines()
    assert table[0] == (
        "| scaling | AbsRel | SqRel | RMSE | RMSElog | d1 | d2 | d3 | ratio GT/pred | std |"
    )
    assert table[2] == "| metric | 0.120 | 1.000 | 5.000 | 0.200 | 0.800 | 0.900 | 0.950 |  |  |"
    assert table[3].endswith("| 0.970 | 1.020 | 0.030 |")

    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(_summary(0.1, 0.1, 1.0)))
    assert read_metrics(tmp_path)["median"]["ratio_median"] == 1.0
    path.write_text(json.dumps({"metric": {}}))
    with pytest.raises(ValueError, match="no median row"):
        read_metrics(path)
    with pytest.raises(FileNotFoundError):
        read_metrics(tmp_path / "none")


def _readme_table() -> dict[str, dict[str, bool]]:
    """The component table of configs/ablations/README.md: {file or 'full': {column: on}}."""
    rows = {}
    for line in (REPO / "configs" / "ablations" / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 7 or cells[1] not in ("yes", "-"):
            continue
        name = cells[0].split("`")[1] if "`" in cells[0] else "full"
        rows[name] = {c: v == "yes" for c, v in zip(ABLATION_COLUMNS, cells[1:], strict=True)}
    return rows


def test_flags_of_the_shipped_ablations_match_their_readme():
    table = _readme_table()
    assert len(table) == 10 and set(table["full"].values()) == {True}
    base = REPO / "configs" / "synthetic_demo.yaml"
    for name, expected in table.items():
        files = [base] if name == "full" else [base, REPO / "configs" / "ablations" / name]
        assert ablation_flags(load_config(files)) == expected, name


def test_a_stage_without_epochs_does_not_count():
    cfg = load_config(
        [REPO / "configs" / "synthetic_tiny.yaml"],
        ["schedule.homography.epochs=0", "schedule.distill.epochs=0"],
    )
    flags = ablation_flags(cfg)
    assert flags["L_res"] and flags["L_pp"] and flags["M_cert"]
    assert not flags["L_homo"] and not flags["L_consist"] and not flags["M_static"]


def test_class_rows_one_line_per_class_of_the_first_evaluation():
    def classes(road, car):
        entries = {"road": (road, 0.9, 0.75), "parked_car": (car, 0.5, 0.25)}
        return {
            "classes": {
                "median": {
                    k: {"abs_rel": a, "a1": d, "pixel_share": p} for k, (a, d, p) in entries.items()
                }
            }
        }

    full = classes(0.08, 0.4)
    control = classes(0.2, 0.6)
    del control["classes"]["median"]["parked_car"]
    table = class_rows([("full", full), ("control", control)]).splitlines()
    assert (
        table[0] == "| class | pixels | full: AbsRel | full: d1 | control: AbsRel | control: d1 |"
    )
    assert table[2] == "| road | 75.0% | 0.080 | 0.900 | 0.200 | 0.900 |"
    assert table[3] == "| parked car | 25.0% | 0.400 | 0.500 | n/a | n/a |"
    assert class_rows([("no labels", {"median": {}})]) is None
