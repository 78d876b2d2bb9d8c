"""Two DDP processes on CPU (gloo): the replicas stay identical step after step."""

import pytest
import torch
from conftest import TINY_CONFIG
from ddp_helpers import free_port, join, spawn


def _worker(rank: int, port: int, out: str) -> None:
    from synthetic_samples import SceneSamples

    from monopp.batch import collate
    from monopp.config import load_config
    from monopp.trainer import Trainer
    from monopp.utils.distributed import shutdown_distributed

    dist = join(rank, port, timeout_s=120)
    cfg = load_config([TINY_CONFIG], ["model.num_scales=1", "train.val_every_epochs=0"])
    data = SceneSamples(n=2, first_seed=rank)  # each rank sees different images
    trainer = Trainer(cfg, data, dist=dist)
    for epoch in (0, 1):
        trainer.epoch = epoch
        trainer._enter_stage(epoch)
        trainer.train_step(collate([data[0], data[1]]))
    torch.save(
        {k: v.detach().cpu() for k, v in trainer.model.state_dict().items()}, f"{out}/rank{rank}.pt"
    )
    shutdown_distributed()


@pytest.mark.slow  # ~20 s of CPU: 2 processes
def test_ddp_two_processes_keep_identical_parameters(tmp_path):
    spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2)
    a = torch.load(tmp_path / "rank0.pt")
    b = torch.load(tmp_path / "rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        if a[k].is_floating_point() and "running" not in k:
            assert torch.equal(a[k], b[k]), k
    # ...and they did train: the weights left the (seeded, shared) initialisation.
    from monopp.config import load_config
    from monopp.method import MonoPP
    from monopp.utils.seed import seed_everything

    cfg = load_config([TINY_CONFIG], ["model.num_scales=1"])
    seed_everything(cfg.train.seed)
    init = MonoPP(cfg).state_dict()
    changed = {k for k, v in init.items() if v.is_floating_point() and not torch.equal(a[k], v)}
    assert {"depth_decoder.heads.0.weight", "pose_net.decoder.6.weight"} <= changed
