import dataclasses
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from monopp import train
from monopp.config import (
    Config,
    ConfigError,
    ConfigProblem,
    DataConfig,
    ScheduleConfig,
    StageConfig,
    config_diff,
    config_from_dict,
    config_to_dict,
    dump_yaml,
    load_config,
)
from monopp.config.validate import _validate

REPO = Path(__file__).resolve().parents[1]
CONFIG_FILES = sorted((REPO / "configs").glob("**/*.yaml"))


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def problems_of(overrides=(), paths=()) -> list[ConfigProblem]:
    with pytest.raises(ConfigError) as info:
        load_config(paths, overrides)
    return info.value.problems


def only_problem(*overrides: str) -> ConfigProblem:
    problems = problems_of(overrides)
    assert len(problems) == 1, [str(p) for p in problems]
    return problems[0]


# ---------------------------------------------------------------------------------------------
# Defaults


def test_defaults_load_and_validate():
    cfg = load_config()
    assert cfg == Config()
    assert _validate(cfg) == []
    assert config_from_dict({}) == cfg


def test_defaults_match_the_schema():
    cfg = Config()
    assert cfg.data.dataset == "kitti"
    assert (cfg.data.height, cfg.data.width) == (192, 640)
    assert cfg.data.source_frames == (-1, 1)
    assert cfg.data.camera_height == 1.65
    assert cfg.data.intrinsics == "fixed"
    assert (
        cfg.model.mono_encoder_layers,
        cfg.model.warp_encoder_layers,
        cfg.model.pose_encoder_layers,
    ) == (50, 50, 18)
    assert cfg.model.pretrained == "none"
    assert (cfg.model.min_depth, cfg.model.max_depth) == (0.1, 100.0)
    assert cfg.loss.ssim_alpha == 0.85
    assert cfg.loss.flat.trapezoid == (0.55, 0.35, 0.65, 1.0, 0.0, 1.0)
    assert cfg.optim.batch_size == 12
    assert cfg.optim.learning_rate == 1e-4
    assert cfg.optim.lr_milestones == ()
    assert cfg.train.device == "auto"
    assert cfg.train.max_nonfinite_steps == 10


def test_default_schedule_is_the_papers():
    s = ScheduleConfig()
    assert s.warmup == StageConfig(
        epochs=5, train_teacher=True, mono=1, res=1, pp=1, homo=0, consist=0, static_mask=False
    )
    assert s.homography == StageConfig(
        epochs=15, train_teacher=True, mono=1, res=1, pp=1, homo=1, consist=0, static_mask=False
    )
    assert s.distill == StageConfig(
        epochs=5, train_teacher=False, mono=1, res=0, pp=0, homo=1, consist=1, static_mask=True
    )
    assert s.total_epochs == 25
    assert [name for name, _ in s.stages] == ["warmup", "homography", "distill"]


def test_config_is_frozen():
    cfg = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.data.height = 64
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.optim = None


# ---------------------------------------------------------------------------------------------
# Merging and overrides


def test_yaml_files_merge_left_to_right_and_nested(tmp_path):
    a = write(
        tmp_path,
        "a.yaml",
        "data:\n  height: 64\n  width: 128\nschedule:\n  warmup:\n    epochs: 2\n    res: 0.5\n",
    )
    b = write(
        tmp_path,
        "b.yaml",
        "data:\n  width: 256\n  source_frames: [-2, 2]\nschedule:\n  warmup:\n    epochs: 3\n",
    )
    cfg = load_config([a, b])
    assert (cfg.data.height, cfg.data.width) == (64, 256)  # a's height kept, b's width wins
    assert cfg.data.source_frames == (-2, 2)
    assert cfg.data.camera_height == 1.65  # untouched keys keep their defaults
    assert cfg.schedule.warmup.epochs == 3
    assert cfg.schedule.warmup.res == 0.5  # nested merge keeps a's sibling key
    assert cfg.schedule.warmup.pp == 1.0  # and the stage's own default, not StageConfig's
    assert cfg.schedule.homography == ScheduleConfig().homography


def test_lists_replace_instead_of_merging(tmp_path):
    a = write(tmp_path, "a.yaml", "data:\n  source_frames: [-2, -1, 1, 2]\n")
    b = write(tmp_path, "b.yaml", "data:\n  source_frames: [1]\n")
    assert load_config([a, b]).data.source_frames == (1,)


def test_overrides_win_last_and_parse_types(tmp_path):
    a = write(tmp_path, "a.yaml", "optim:\n  learning_rate: 0.5\n  batch_size: 4\n")
    cfg = load_config(
        [a],
        [
            "optim.learning_rate=1e-4",
            "data.source_frames=[-2,2]",
            "model.teacher=false",
            "optim.batch_size=8",
            "optim.batch_size=6",
            "model.pretrained=weights/student.pth",
        ],
    )
    assert cfg.optim.learning_rate == 1e-4
    assert isinstance(cfg.optim.learning_rate, float)
    assert cfg.data.source_frames == (-2, 2)
    assert cfg.model.teacher is False
    assert cfg.optim.batch_size == 6  # the last override wins
    assert cfg.model.pretrained == "weights/student.pth"


def test_float_fields_accept_ints_and_numeric_strings():
    cfg = load_config(overrides=["data.camera_height=2", "loss.disp_smoothness='1e-3'"])
    assert cfg.data.camera_height == 2.0 and isinstance(cfg.data.camera_height, float)
    assert cfg.loss.disp_smoothness == 1e-3
    assert only_problem("data.camera_height=abc").expected == "float"
    assert only_problem("model.max_depth=.inf").expected == "a finite float"


def test_single_path_and_single_override_strings_are_accepted(tmp_path):
    a = write(tmp_path, "a.yaml", "data:\n  height: 64\n")
    assert load_config(str(a), "data.width=128").data == DataConfig(height=64, width=128)


def test_empty_yaml_file_is_an_empty_config(tmp_path):
    assert load_config([write(tmp_path, "empty.yaml", "# nothing\n")]) == Config()


# ---------------------------------------------------------------------------------------------
# Problems: keys and types


def test_unknown_key_gives_did_you_mean_with_dotted_path():
    problem = only_problem("data.heigth=1")
    assert problem.path == "data.heigth"
    assert problem.suggestion == "data.height"
    assert str(problem) == "data.heigth: unknown key (did you mean 'data.height'?)"


def test_unknown_key_at_depth(tmp_path):
    path = write(tmp_path, "a.yaml", "loss:\n  flat:\n    max_angel_deg: 2.0\n")
    (problem,) = problems_of(paths=[path])
    assert str(problem) == (
        "loss.flat.max_angel_deg: unknown key (did you mean 'loss.flat.max_angle_deg'?)"
    )


def test_unknown_key_in_the_wrong_section_points_to_the_right_one():
    problem = only_problem("data.batch_size=3")
    assert problem.suggestion == "optim.batch_size"


def test_unknown_top_level_key():
    problem = only_problem("optm.batch_size=3")
    assert problem.path == "optm" and problem.suggestion == "optim"


def test_several_problems_are_reported_together():
    with pytest.raises(ConfigError) as info:
        load_config(
            overrides=[
                "data.heigth=1",
                "data.width=100",
                "optim.batch_size=abc",
                "model.min_depth=200",
                "train.device=gpu",
            ]
        )
    paths = [p.path for p in info.value.problems]
    assert len(paths) == 5
    assert set(paths) == {
        "data.heigth",
        "data.width",
        "optim.batch_size",
        "model.max_depth",
        "train.device",
    }
    lines = str(info.value).splitlines()
    assert len(lines) == 5
    assert "optim.batch_size = 'abc': expected int" in lines
    assert "data.width = 100: expected a multiple of 32, at least 64" in lines


def test_int_field_rejects_bool_and_non_integral_values():
    assert str(only_problem("optim.batch_size=true")) == "optim.batch_size = True: expected int"
    assert str(only_problem("optim.batch_size=3.0")) == "optim.batch_size = 3.0: expected int"
    assert str(only_problem("optim.batch_size=abc")) == "optim.batch_size = 'abc': expected int"


def test_bool_str_and_tuple_types():
    assert only_problem("model.teacher=1").expected == "bool (true or false)"
    assert only_problem("data.data_path=3").expected == "str"
    assert only_problem("data.source_frames=3").expected == "a list of int"
    problem = only_problem("data.source_frames=[1, x]")
    assert problem.path == "data.source_frames[1]" and problem.expected == "int"


def test_bad_literal_lists_the_values_and_suggests():
    problem = only_problem("data.dataset=kiti")
    assert problem.suggestion == "kitti"
    assert "'cityscapes'" in problem.expected and "'synthetic'" in problem.expected
    assert only_problem("model.mono_encoder_layers=51").path == "model.mono_encoder_layers"
    assert only_problem("model.mono_encoder_layers=true").path == "model.mono_encoder_layers"
    assert only_problem("model.mono_encoder_layers=50.0").path == "model.mono_encoder_layers"


def test_nested_section_must_be_a_mapping():
    problem = only_problem("loss.flat=3")
    assert problem.path == "loss.flat" and problem.expected == "a mapping"
    with pytest.raises(ConfigError, match="config = 3: expected a mapping"):
        config_from_dict(3)


# ---------------------------------------------------------------------------------------------
# Problems: invariants


@pytest.mark.parametrize(
    ("override", "path"),
    [
        ("data.height=190", "data.height"),
        ("data.width=0", "data.width"),
        ("data.height=32", "data.height"),  # the decoder cannot pad a 1-pixel map
        ("data.source_frames=[]", "data.source_frames"),
        ("data.source_frames=[1,1]", "data.source_frames"),
        ("data.source_frames=[-1,0,1]", "data.source_frames"),
        ("data.camera_height=-1.65", "data.camera_height"),
        ("data.camera_pitch_deg=30", "data.camera_pitch_deg"),
        ("data.camera_roll_deg=-45", "data.camera_roll_deg"),
        ("data.num_workers=-1", "data.num_workers"),
        ("data.flip_prob=1.5", "data.flip_prob"),
        ("data.brightness=1.0", "data.brightness"),
        ("data.hue=0.6", "data.hue"),
        ("model.pretrained=foo", "model.pretrained"),
        ("model.min_depth=0", "model.min_depth"),
        ("model.min_depth=100", "model.max_depth"),
        ("model.flow_min=0", "model.flow_min"),
        ("model.flow_max=-1", "model.flow_max"),
        ("model.num_scales=5", "model.num_scales"),
        ("loss.ssim_alpha=1.1", "loss.ssim_alpha"),
        ("loss.cert_eps_px=0", "loss.cert_eps_px"),
        ("loss.cert_flow_px=-0.5", "loss.cert_flow_px"),
        ("loss.cert_delta=0", "loss.cert_delta"),
        ("loss.pp_automask=both", "loss.pp_automask"),
        ("loss.min_translation=-0.1", "loss.min_translation"),
        ("loss.flat.max_angle_deg=90", "loss.flat.max_angle_deg"),
        ("loss.flat.normal_offset=0", "loss.flat.normal_offset"),
        ("schedule.distill.epochs=-1", "schedule.distill.epochs"),
        ("schedule.warmup.pp=-1", "schedule.warmup.pp"),
        ("optim.batch_size=0", "optim.batch_size"),
        ("optim.learning_rate=0", "optim.learning_rate"),
        ("optim.lr_milestones=[10,5]", "optim.lr_milestones"),
        ("optim.lr_gamma=0", "optim.lr_gamma"),
        ("optim.grad_clip=-1", "optim.grad_clip"),
        ("train.seed=-1", "train.seed"),
        ("train.log_every_steps=0", "train.log_every_steps"),
        ("train.max_nonfinite_steps=0", "train.max_nonfinite_steps"),
    ],
)
def test_invariant_is_checked(override, path):
    assert only_problem(override).path == path


def test_invariant_messages():
    assert str(only_problem("data.height=190")) == (
        "data.height = 190: expected a multiple of 32, at least 64"
    )
    assert str(only_problem("model.min_depth=100")) == (
        "model.max_depth = 100.0: expected more than model.min_depth (100.0)"
    )
    assert "0 is the target frame" in only_problem("data.source_frames=[0,1]").expected
    assert str(only_problem("data.camera_height=-1")).startswith("data.camera_height = -1.0:")
    assert only_problem("model.pretrained=imagnet").suggestion == "imagenet"


@pytest.mark.parametrize(
    ("trapezoid", "expected"),
    [
        ("[0.5, 0.3, 0.7, 1.0, 0.0]", "6 values"),
        ("[0.5, 0.3, 0.7, 1.0, 0.0, 1.5]", "values in [0, 1]"),
        ("[1.0, 0.3, 0.7, 0.5, 0.0, 1.0]", "y_top < y_bottom"),
        ("[0.5, 0.7, 0.3, 1.0, 0.0, 1.0]", "x_top_left < x_top_right"),
        ("[0.5, 0.3, 0.7, 1.0, 1.0, 0.0]", "x_bottom_left < x_bottom_right"),
    ],
)
def test_malformed_trapezoid(trapezoid, expected):
    problem = only_problem(f"loss.flat.trapezoid={trapezoid}")
    assert problem.path == "loss.flat.trapezoid"
    assert expected in problem.expected


def test_pretrained_accepts_none_imagenet_and_pth():
    for value in ("none", "imagenet", "ckpt/encoder.pth"):
        assert load_config(overrides=[f"model.pretrained={value}"]).model.pretrained == value


def test_rejected_value_is_not_reported_twice():
    # the bad-typed min_depth must not also trigger a spurious min < max problem
    problems = problems_of(["model.min_depth=abc", "model.max_depth=0.05"])
    assert [p.path for p in problems] == ["model.min_depth"]


# ---------------------------------------------------------------------------------------------
# Problems: files and override tokens


def test_missing_yaml_file_is_named(tmp_path):
    missing = tmp_path / "nope.yaml"
    (problem,) = problems_of(paths=[missing])
    assert str(missing) in str(problem) and "not found" in str(problem)


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = write(tmp_path, "bad.yaml", "data:\n  height: 64\n  width: [128\n")
    (problem,) = problems_of(paths=[path])
    assert problem.path.startswith(f"{path}:")
    assert "invalid yaml" in str(problem)
    line = int(problem.path[len(str(path)) + 1 :].split(":")[0])
    assert 3 <= line <= 4


def test_top_level_must_be_a_mapping(tmp_path):
    path = write(tmp_path, "list.yaml", "- 1\n- 2\n")
    (problem,) = problems_of(paths=[path])
    assert problem.path == str(path) and "mapping" in str(problem)


@pytest.mark.parametrize("token", ["data.height", "=3", "data..height=3"])
def test_malformed_override_is_named(token):
    problem = only_problem(token)
    assert repr(token) in str(problem)


def test_file_and_override_problems_are_collected_with_the_rest(tmp_path):
    problems = problems_of(["data.height", "data.width=33"], paths=[tmp_path / "nope.yaml"])
    assert len(problems) == 3


def test_config_error_pickles():
    error = pickle.loads(pickle.dumps(ConfigError([ConfigProblem("a.b", 1, "str")])))
    assert error.problems == [ConfigProblem("a.b", 1, "str")]
    assert str(error) == "a.b = 1: expected str"


# ---------------------------------------------------------------------------------------------
# Round trips and diffs


def custom_config() -> Config:
    return load_config(
        overrides=[
            "data.source_frames=[-3,-1,2]",
            "data.camera_pitch_deg=-2.5",
            "model.pretrained=a.pth",
            "optim.lr_milestones=[10,20]",
            "optim.learning_rate=3e-5",
            "loss.flat.trapezoid=[0.6,0.3,0.7,1,0,1]",
            "schedule.homography.homo=0.25",
            "data.data_path='123'",
        ]
    )


def test_dump_yaml_round_trips_through_a_file(tmp_path):
    for cfg in (Config(), custom_config()):
        path = write(tmp_path, "dumped.yaml", dump_yaml(cfg))
        assert load_config([path]) == cfg
        assert config_from_dict(yaml.safe_load(dump_yaml(cfg))) == cfg


def test_config_to_dict_is_plain_python():
    d = config_to_dict(custom_config())
    assert d["data"]["source_frames"] == [-3, -1, 2]
    assert d["optim"]["lr_milestones"] == [10, 20]
    assert isinstance(d["schedule"]["warmup"], dict)
    assert config_from_dict(d) == custom_config()


def test_config_diff():
    assert config_diff(Config(), Config()) == []
    assert config_diff(Config(), custom_config()) == sorted(
        [
            "data.source_frames",
            "data.camera_pitch_deg",
            "model.pretrained",
            "optim.lr_milestones",
            "optim.learning_rate",
            "loss.flat.trapezoid",
            "schedule.homography.homo",
            "data.data_path",
        ]
    )


# ---------------------------------------------------------------------------------------------
# The shipped configs


def test_configs_exist():
    names = {p.name for p in CONFIG_FILES}
    assert {"kitti_monopp.yaml", "cityscapes_monopp.yaml", "synthetic_tiny.yaml"} <= names


@pytest.mark.parametrize("path", CONFIG_FILES, ids=lambda p: p.name)
def test_every_config_file_loads_and_round_trips(path, tmp_path):
    cfg = load_config([path])
    assert load_config([write(tmp_path, path.name, dump_yaml(cfg))]) == cfg


def test_kitti_and_cityscapes_configs():
    kitti = load_config([REPO / "configs/kitti_monopp.yaml"])
    assert (kitti.data.width, kitti.data.height) == (640, 192)
    assert kitti.model.pretrained == "imagenet"
    assert kitti.schedule.total_epochs == 25
    city = load_config([REPO / "configs/cityscapes_monopp.yaml"])
    assert (city.data.width, city.data.height) == (512, 192)
    assert (city.data.camera_height, city.data.camera_pitch_deg) == (1.22, 2.18)
    assert city.data.intrinsics == "calib"
    tiny = load_config([REPO / "configs/synthetic_tiny.yaml"])
    assert tiny.model.pretrained == "none"
    assert tiny.schedule.total_epochs == 3


# ---------------------------------------------------------------------------------------------
# The training CLI


def test_cli_print_config_round_trips(capsys, tmp_path):
    config = str(REPO / "configs/synthetic_tiny.yaml")
    assert train.main(["--config", config, "--print-config"]) == 0
    out = capsys.readouterr().out
    assert load_config([write(tmp_path, "printed.yaml", out)]) == load_config([config])


def test_cli_repeated_config_overrides_and_run_dir(capsys, tmp_path):
    extra = write(tmp_path, "extra.yaml", "optim:\n  batch_size: 3\n")
    argv = [
        "--config",
        str(REPO / "configs/synthetic_tiny.yaml"),
        "data.width=256",
        "--config",
        str(extra),
        "--run-dir",
        "runs/123",
        "--print-config",
        "train.run_dir=ignored",
    ]
    assert train.main(argv) == 0
    cfg = config_from_dict(yaml.safe_load(capsys.readouterr().out))
    assert (cfg.optim.batch_size, cfg.data.width, cfg.data.height) == (3, 256, 64)
    assert cfg.train.run_dir == "runs/123"  # --run-dir wins and stays a string


def test_cli_bad_config_returns_2_with_one_line_per_problem(capsys):
    code = train.main(["data.heigth=1", "optim.batch_size=abc"])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.splitlines()
    assert lines == [
        "monopp.train: error: data.heigth: unknown key (did you mean 'data.height'?)",
        "monopp.train: error: optim.batch_size = 'abc': expected int",
    ]
    assert "Traceback" not in captured.err
    assert captured.out == ""


def test_cli_without_split_files_names_the_path_and_writes_nothing(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default config reads splits/eigen_zhou, absent here
    assert train.main([]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "splits/eigen_zhou" in err[0] and "Traceback" not in err[0]
    assert list(tmp_path.iterdir()) == []


def test_cli_subprocess():
    cmd = [sys.executable, "-m", "monopp.train", "--config", "configs/kitti_monopp.yaml"]
    ok = subprocess.run(
        [*cmd, "--print-config"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert ok.returncode == 0, ok.stderr
    assert config_from_dict(yaml.safe_load(ok.stdout)) == load_config(
        [REPO / "configs/kitti_monopp.yaml"]
    )
    bad = subprocess.run(
        [*cmd, "data.heigth=1"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2
    assert "did you mean" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_optional_fields_accept_null():
    from monopp.config.build import _INVALID, _convert

    problems: list[ConfigProblem] = []
    assert _convert(None, int | None, "x.y", problems) is None
    assert _convert(3, int | None, "x.y", problems) == 3
    assert _convert("a", int | None, "x.y", problems) is _INVALID
    assert [str(p) for p in problems] == ["x.y = 'a': expected int or null"]


def test_depth_slope_floor_is_a_slope_below_the_sigmoids_largest():
    assert load_config(overrides=["model.depth_slope_floor=1e-6"]).model.depth_slope_floor == 1e-6
    problem = only_problem("model.depth_slope_floor=0.3")
    assert problem.path == "model.depth_slope_floor" and "0.25" in problem.expected
