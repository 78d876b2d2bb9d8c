"""scripts/teacher_error.py: the teacher's depth error split into its flow's and its pose's."""

import json
from pathlib import Path

import pytest
import torch
from script_modules import script_module
from torch.utils.data import DataLoader

from monopp.batch import collate
from monopp.config import load_config
from monopp.data.loader import build_dataset
from monopp.data.synthetic import ensure_dataset

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "configs" / "synthetic_tiny.yaml"


@pytest.fixture(scope="module")
def te():
    with script_module("teacher_error") as module:
        yield module


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    data = tmp_path_factory.mktemp("teacher_error") / "synthetic"
    cfg = load_config([TINY], [f"data.data_path={data}", f"data.splits_dir={data / 'splits'}",
                               "model.num_scales=1", "train.device=cpu"])  # fmt: skip
    ensure_dataset(cfg.data, quiet=True)
    return cfg


def _batch(cfg):
    dataset = build_dataset(cfg.data, mode="val", load_depth=True)
    return next(iter(DataLoader(dataset, batch_size=2, collate_fn=collate)))


def _scaled(poses, factor):
    out = {}
    for o, T in poses.items():
        T = T.clone()
        T[:, :3, 3] *= factor
        out[o] = T
    return out


def test_perfect_flow_under_the_true_pose_is_the_gt_depth(te, world):
    # m = m* and the GT pose: the teacher's D_pp is the GT depth wherever both are defined.
    batch = _batch(world)
    zero = {o: torch.zeros_like(batch.depth_gt) for o in batch.offsets}
    first = te.flow_decomposition(batch, batch.poses_gt, zero, world.model)
    maps = te.flow_decomposition(
        batch, batch.poses_gt, {o: first[o]["m_star"] for o in batch.offsets}, world.model
    )
    gt = batch.depth_gt
    for o in batch.offsets:
        ok = maps[o]["ok"] & (gt < world.model.max_depth) & (maps[o]["m_star"].abs() > 0.05)
        assert ok.float().mean() > 0.3
        rel = ((maps[o]["d_teacher"] - gt).abs() / gt)[ok]
        assert rel.median() < 1e-4
        assert torch.equal(maps[o]["d_teacher"], maps[o]["d_star"])
        # L_res's synthesis: where the parallax is large, m* explains the target far better
        # than no residual flow (a flow with the wrong sign or frame would not)
        big = maps[o]["ok"] & first[o]["ok"] & (maps[o]["m_star"].abs() > 1.0)
        assert big.sum() > 50
        assert maps[o]["pe_star"][big].mean() < 0.5 * first[o]["pe_teacher"][big].mean()


def test_a_long_pose_scales_the_perfect_flow_depth_by_its_length(te, world):
    # A translation 1.25x too long (rotation exact): triangulating the true matches gives every
    # point 1.25x farther, whatever the road homography the longer pose builds.
    batch = _batch(world)
    poses = _scaled(batch.poses_gt, 1.25)
    zero = {o: torch.zeros_like(batch.depth_gt) for o in batch.offsets}
    maps = te.flow_decomposition(batch, poses, zero, world.model)
    gt = batch.depth_gt
    for o in batch.offsets:
        ok = maps[o]["ok"] & (1.25 * gt < world.model.max_depth) & (maps[o]["m_star"].abs() > 0.05)
        assert ok.float().mean() > 0.3
        ratio = (maps[o]["d_star"] / gt)[ok]
        assert (ratio - 1.25).abs().median() < 1e-3


def _checkpoint(cfg, folder, **model):
    import dataclasses

    from monopp.trainer import Trainer

    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **model))
    trainer = Trainer(cfg, build_dataset(cfg.data, mode="train"), None, run_dir=folder)
    return trainer.save(folder / "checkpoints" / "last.pt")


def test_the_report_of_a_checkpoint(te, world, tmp_path, capsys):
    # an untrained model whose pose net starts at 1 m a frame forward: every pair moves
    checkpoint = _checkpoint(world, tmp_path / "run", initial_speed=1.0)
    out = tmp_path / "out"
    code = te.main(["--checkpoint", str(checkpoint), "--out", str(out), "--drives", "train,test",
                    f"data.data_path={world.data.data_path}",
                    f"data.splits_dir={world.data.splits_dir}"])  # fmt: skip
    assert code == 0
    result = json.loads((out / "teacher_error.json").read_text())
    assert {d["role"] for d in result["drives"].values()} == {"train", "test"}
    for role in ("train", "test"):
        rows = [r for r in result["rows"] if r["role"] == role]
        assert rows[0]["class"] == "all"
        # the classes partition the pixels that are counted
        assert sum(r["share"] for r in rows[1:]) == pytest.approx(1.0, abs=1e-9)
        assert sum(r["pixels"] for r in rows[1:]) == rows[0]["pixels"]
        assert all(0 <= r["cert_share"] <= 1 for r in rows)
    assert "| test | all |" in capsys.readouterr().out
    assert (out / "splits").is_dir()


def test_bad_input_is_named(te, world, tmp_path, capsys):
    checkpoint = _checkpoint(world, tmp_path / "run")  # a pose net that does not move
    args = ["--checkpoint", str(checkpoint), f"data.data_path={world.data.data_path}",
            f"data.splits_dir={world.data.splits_dir}"]  # fmt: skip
    assert te.main([*args, "--out", str(tmp_path / "o1"), "--drives", "train"]) == 2
    assert "loss.min_translation" in capsys.readouterr().err
    assert te.main([*args, "--out", str(tmp_path / "o2"), "--drives", "nowhere"]) == 2
    err = capsys.readouterr().err
    assert "'nowhere'" in err and "train, val, test" in err
    assert te.main([*args, "--out", str(tmp_path / "o3"), "model.min_depth=1"]) == 2
    assert "model.min_depth" in capsys.readouterr().err
    assert te.main(["--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
