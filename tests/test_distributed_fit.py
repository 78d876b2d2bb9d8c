"""Trainer.fit under DDP (gloo, 2 CPU processes) through all three stages and the teacher freeze.

Each rank gets its own run folder and its own working directory, so whatever a rank writes
shows up where it wrote it: rank 0 writes the run (config, checkpoints, logs, TensorBoard),
rank 1 writes nothing anywhere. Both ranks end with the same weights, the teacher trains in
stages 1-2 and stays fixed in stage 3, and rank 0's last.pt holds the final model.
"""

import json
import os
from pathlib import Path

import pytest
import torch
from conftest import TINY_CONFIG
from ddp_helpers import free_port, join, spawn

# two processes on a shared 2-core machine: ~20-40 s, mostly start-up and checkpoint writes
pytestmark = pytest.mark.slow

OVERRIDES = [
    "model.num_scales=1",
    "train.val_every_epochs=1",
    "train.log_every_steps=1",
    "train.image_log_every_steps=2",
    "train.checkpoint_every_steps=1",
]


def _state(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _worker(rank: int, port: int, out: str) -> None:
    from synthetic_samples import SceneSamples

    from monopp.config import load_config
    from monopp.trainer import Trainer
    from monopp.utils.distributed import shutdown_distributed

    out = Path(out)
    cwd = out / f"cwd{rank}"
    cwd.mkdir()
    os.chdir(cwd)  # a write relative to the working directory would land here
    dist = join(rank, port, timeout_s=120)
    cfg = load_config([TINY_CONFIG], OVERRIDES)
    # the same 4 samples on both ranks, as in a real job: the sampler gives each rank 2
    train, val = SceneSamples(n=4), SceneSamples(n=2, first_seed=10)
    trainer = Trainer(cfg, train, val, run_dir=out / f"run{rank}", dist=dist)
    model = trainer.model
    steps = []
    original = trainer.train_step

    def step(batch):
        nets = {"flowscale": model.flowscale, "warp_encoder": model.warp_encoder,
                "depth_decoder": model.depth_decoder}  # fmt: skip
        if model.frozen_mono_encoder is not None:
            nets["snapshot"] = model.frozen_mono_encoder
        before = {name: _state(net) for name, net in nets.items()}
        result = original(batch)
        moved = {}
        for name, net in nets.items():
            weights = dict(net.named_parameters())
            now = net.state_dict()
            diff = [k for k, v in before[name].items() if not torch.equal(v, now[k])]
            moved[name] = any(k in weights for k in diff)
            moved[f"{name} state"] = bool(diff)
        steps.append({"stage": result.stage, "loss": result.loss, "moved": moved})
        return result

    trainer.train_step = step
    trainer.fit()
    torch.save(
        {
            "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "steps": steps,
            "frozen": model.teacher_frozen,
            "teacher_training": model.flowscale.training or model.warp_encoder.training,
            "step": trainer.step,
        },
        out / f"result{rank}.pt",
    )
    shutdown_distributed()


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def test_fit_under_ddp_freezes_the_teacher_and_only_rank_0_writes(tmp_path):
    spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2, timeout_s=600)
    results = [torch.load(tmp_path / f"result{rank}.pt", weights_only=False) for rank in (0, 1)]

    # Rank 1 wrote nothing: no run folder, nothing in its working directory.
    assert not (tmp_path / "run1").exists()
    assert _files(tmp_path / "cwd0") == [] and _files(tmp_path / "cwd1") == []
    run = tmp_path / "run0"
    files = _files(run)
    assert {"config.yaml", "checkpoints/last.pt", "train_log.jsonl", "epochs.jsonl"} <= set(files)
    assert "checkpoints/best.pt" in files and "selection.json" in files  # validated epochs
    assert any(f.startswith("tensorboard/events.out.tfevents") for f in files)
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    assert [r["stage"] for r in log] == ["warmup", "homography", "distill"]  # once each
    epochs = [json.loads(line) for line in (run / "epochs.jsonl").read_text().splitlines()]
    assert [e["epoch"] for e in epochs] == [0, 1, 2] and all("val" in e for e in epochs)

    for result in results:
        assert result["step"] == 3 and result["frozen"] and not result["teacher_training"]
        stages = [s["stage"] for s in result["steps"]]
        assert stages == ["warmup", "homography", "distill"]
        warmup, homography, distill = (s["moved"] for s in result["steps"])
        # stages 1-2 train the teacher (its encoder from step 2: the flow heads start at 0)
        assert warmup["flowscale"] and homography["flowscale"] and homography["warp_encoder"]
        # stage 3: teacher and snapshot fixed, BatchNorm statistics included; student trains
        frozen = ("flowscale state", "warp_encoder state", "snapshot state")
        assert not any(distill[k] for k in frozen) and distill["depth_decoder"], distill
    # Both ranks took the same steps: the same losses' mean is not asserted (each rank has
    # its own samples), but the same weights are, the frozen teacher's statistics included
    # (DDP broadcasts rank 0's buffers; only the training networks' statistics are local).
    a, b = results[0]["model"], results[1]["model"]
    assert a.keys() == b.keys()
    local = ("mono_encoder.", "depth_decoder.", "pose_net.")
    for k in a:
        if not a[k].is_floating_point():
            continue
        if "running" in k and k.startswith(local):
            continue
        assert torch.equal(a[k], b[k]), k
    assert results[0]["steps"][0]["loss"] != results[1]["steps"][0]["loss"]  # different data

    # Rank 0's last.pt is the final model, teacher frozen, and loads in a single process.
    from monopp.config import load_config
    from monopp.trainer import Trainer
    from monopp.utils.checkpoint import load_checkpoint

    state = load_checkpoint(run / "checkpoints" / "last.pt")
    assert state["teacher_frozen"] and state["step"] == 3 and state["stage"] == "distill"
    assert all(torch.equal(state["model"][k], a[k]) for k in a)
    from synthetic_samples import SceneSamples

    single = Trainer(load_config([TINY_CONFIG], OVERRIDES), SceneSamples(n=2))
    single.load(run / "checkpoints" / "last.pt")
    assert single.model.teacher_frozen and single.step == 3
