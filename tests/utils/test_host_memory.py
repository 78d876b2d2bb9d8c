"""train.keep_freed_memory: glibc keeps freed blocks, so a repeated allocation pattern stops
page-faulting; the training itself is the same bit for bit.

Each case runs in a fresh interpreter: the setting is process-wide and cannot be undone.
"""

import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_CONFIG

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="mallopt is glibc's",
)

REPO = Path(__file__).resolve().parents[2]

# Sixty buffers of 0.1-20 MB (below the 32 MiB threshold), allocated, written and freed five
# times after a first round: a training step's pattern in miniature.
FAULTS = """
import json, resource, sys, torch
from monopp.utils.host_memory import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "keep" else None
sizes = (torch.rand(60, generator=torch.Generator().manual_seed(0)) * 5e6 + 2.5e4).long().tolist()
def round_():
    buffers = [torch.empty(n).fill_(1.0) for n in sizes]
    del buffers
round_()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    round_()
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5
print(json.dumps({"applied": applied, "again": keep_freed_memory() if applied else None,
                  "faults": faults, "pages": sum(sizes) * 4 / 4096}))
"""

# Two training steps of the tiny config; the losses and each weight tensor's bytes (hashed).
STEPS = """
import hashlib, json, sys, torch
from synthetic_samples import SceneSamples
from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer
from monopp.utils import host_memory
cfg = load_config([sys.argv[1]], ["model.num_scales=1", "train.keep_freed_memory=" + sys.argv[2]])
samples = SceneSamples(n=2)
trainer = Trainer(cfg, samples)
batch = collate([samples[0], samples[1]])
losses = [trainer.train_step(batch).loss for _ in range(2)]
weights = [hashlib.sha256(p.detach().contiguous().numpy().tobytes()).hexdigest()
           for p in trainer.model.parameters()]
print(json.dumps({"applied": host_memory._applied, "losses": losses, "weights": weights}))
"""


def _run(code: str, *args: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    paths = [str(REPO), str(REPO / "tests"), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
    done = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    kept = _run(FAULTS, "keep")
    default = _run(FAULTS, "default")
    assert kept["applied"] is True and kept["again"] is True
    # 137 000 pages written a round: with the setting almost none is a fresh page
    assert kept["faults"] < 0.02 * kept["pages"], kept
    # glibc's default gives much of it back and faults it in again (31 000 a round measured)
    assert default["faults"] > 5 * max(kept["faults"], 100), (default, kept)


def test_the_training_is_the_same_bit_for_bit():
    kept = _run(STEPS, TINY_CONFIG, "true")
    default = _run(STEPS, TINY_CONFIG, "false")
    assert kept["applied"] is True and default["applied"] is None  # false: never called
    assert all(math.isfinite(v) for v in kept["losses"])  # real steps, not two NaNs
    assert kept["losses"] == default["losses"]
    assert kept["weights"] == default["weights"]
