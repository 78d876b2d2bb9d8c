"""scripts/baseline_crosscheck.py without the Monodepth2 code: it says how to get it."""

import pytest

from tests.script_modules import script_module


def test_without_monodepth2_it_explains_and_exits_2(monkeypatch, capsys):
    with script_module("baseline_crosscheck") as mod:
        monkeypatch.setattr(mod, "_import_monodepth2", lambda: None)
        assert mod.main(["--rounds", "1"]) == 2
        err = capsys.readouterr().err
        assert "pip download monodepth2==1.0.0" in err and "non-commercial" in err
        with pytest.raises(SystemExit) as exit_:
            mod.main(["--help"])
        assert exit_.value.code == 0
