"""scripts/measure_masks.py: the three tables on a small lead-car scene, and bad arguments."""


import pytest
from script_modules import script_module


@pytest.fixture(scope="module")
def script():
    with script_module("measure_masks") as module:
        yield module


def _row(text: str, start: str) -> list[str]:
    line = next(x for x in text.splitlines() if x.startswith(f"| {start}"))
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_tables_show_the_parallax_test_removing_the_epipole(script, capsys):
    argv = ["--seeds", "0", "--width", "320", "--height", "96", "--sweep-noise", "0.5",
            "--sweep-cert", "0", "0.5", "--quiet"]  # fmt: skip
    assert script.main(argv) == 0
    import torch

    assert torch.is_grad_enabled()  # main once switched autograd off for the whole process
    text = capsys.readouterr().out
    for title in ("## 1. M_cert", "## 2. M_cert over flow noise", "## 3. M_auto for L_pp"):
        assert title in text
    agree, cert = _row(text, "M_cert agreement only"), _row(text, "M_cert agreement + parallax")
    assert agree[1] == "100.0%"  # the agreement test keeps every valid pixel near the epipole
    assert float(cert[1].rstrip("%")) < 10.0  # the parallax test removes them
    assert float(cert[6]) < float(_row(text, "no M_cert")[6])  # and lowers AbsRel elsewhere
    # Table 3: three auto-masks on two bases, with the counts of every pixel class.
    assert sum(line.startswith("| valid") for line in text.splitlines()) == 6


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--cert-delta", "0"], "--cert-delta"),
        (["--width", "4"], "--width"),
        (["--sweep-cert", "-1"], "--sweep-cert"),
    ],
)
def test_bad_arguments_exit_2_naming_the_option(script, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        script.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "measure_masks: error:" in err

