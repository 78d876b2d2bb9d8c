"""Faults while training: kill -9, a kill inside a checkpoint write, a full disk, a dead worker.

The training runs are real ``python -m monopp.train`` processes on a tiny synthetic world
(docs/reliability.md lists the cases).
"""

import errno
import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from monopp.data import synthetic
from monopp.train import main
from monopp.utils import checkpoint as ckpt
from monopp.utils.checkpoint import (
    CheckpointWriteError,
    link_or_copy,
    load_checkpoint,
    save_checkpoint,
)

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
EVERY = 2  # train.checkpoint_every_steps: step 2 is inside epoch 0
STEPS = 4  # train.max_steps: epoch 0 = steps 1-3 (3 batches of 2), epoch 1 = step 4


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """One training drive of 8 frames (6 targets, 3 batches of 2) at 128x64."""
    root = tmp_path_factory.mktemp("faults") / "synthetic"
    args = ["--out", str(root), "--sequences", "3", "--frames", "8", "--width", "128",
            "--height", "64", "--moving-objects", "1", "--quiet"]  # fmt: skip
    assert synthetic.main(args) == 0
    return root


def train_args(world: Path, run: Path, *extra) -> list[str]:
    return [
        "--config", str(REPO / "configs/synthetic_tiny.yaml"),
        "data.dataset=kitti", f"data.data_path={world}", f"data.splits_dir={world / 'splits'}",
        "model.teacher=false", "model.num_scales=1", "train.val_every_epochs=0",
        "train.image_log_every_steps=0", "train.device=cpu",
        f"train.checkpoint_every_steps={EVERY}", f"train.max_steps={STEPS}",
        "--run-dir", str(run), *extra,
    ]  # fmt: skip


def log(run: Path) -> list[dict]:
    path = run / "train_log.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


def resume(run: Path, capsys) -> str:
    """``monopp.train --resume run`` (in this process: a second start-up would double the
    time); returns its stdout."""
    capsys.readouterr()
    assert main(["--resume", str(run)]) == 0
    return capsys.readouterr().out


def assert_resumed_to_the_end(run: Path, out: str, at_step: int, before: dict[int, float]) -> None:
    """The resumed run started at ``at_step``, redid the lost steps and finished."""
    assert f"at epoch 0, step {at_step}" in out
    records = log(run)
    assert [r["step"] for r in records] == list(range(1, STEPS + 1))  # each step logged once
    redone = {r["step"]: r["loss"] for r in records if r["step"] in before}
    # The same batches give the same losses (up to the thread count's float rounding).
    assert redone == pytest.approx(before, rel=1e-4)
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    assert (state["step"], state["epoch"]) == (STEPS, 1)
    assert not list((run / "checkpoints").glob(".*.tmp"))


STOP_AFTER_STEP_3 = """
import os, signal, sys
from monopp import trainer

log_step = trainer.Trainer._log_step

def log_and_stop(self, result):
    log_step(self, result)  # written and flushed
    if self.step == 3:  # after the step-2 checkpoint, before the end of epoch 0 writes one
        os.kill(os.getpid(), signal.SIGSTOP)

trainer.Trainer._log_step = log_and_stop
from monopp.train import main
sys.exit(main(sys.argv[1:]))
"""


def wait_until_stopped(proc: subprocess.Popen, timeout_s: float) -> None:
    """Block until ``proc`` is stopped (SIGSTOP); fail if it exits first or never stops.

    ``waitid`` with WNOWAIT only looks: the process stays for Popen to reap.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        info = os.waitid(os.P_PID, proc.pid, os.WSTOPPED | os.WEXITED | os.WNOHANG | os.WNOWAIT)
        if info is not None and info.si_code == os.CLD_STOPPED:
            return
        if info is not None:  # exited or was killed
            pytest.fail(f"training exited with {proc.wait()} before stopping after step 3")
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    pytest.fail(f"training did not reach step 3 within {timeout_s} s")


def test_kill_9_mid_epoch_loses_at_most_the_steps_since_the_checkpoint(world, tmp_path, capsys):
    """kill -9 one step after the step-2 checkpoint, at a point fixed by the run itself (it
    stops itself with SIGSTOP; the kill comes from outside): no race with the machine's speed."""
    run = tmp_path / "run"
    with open(tmp_path / "stderr.txt", "wb") as stderr:  # a file: a full pipe cannot block it
        proc = subprocess.Popen(
            [sys.executable, "-c", STOP_AFTER_STEP_3, *train_args(world, run)],
            stdout=subprocess.DEVNULL, stderr=stderr, cwd=REPO, env=ENV,
        )  # fmt: skip
        try:
            wait_until_stopped(proc, timeout_s=300)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    err = (tmp_path / "stderr.txt").read_bytes().decode(errors="replace")
    assert proc.returncode == -signal.SIGKILL, err[-2000:]
    last = run / "checkpoints" / "last.pt"
    done = log(run)
    state = load_checkpoint(last)  # the last checkpoint loads
    assert (state["step"], state["epoch"], state["epoch_step"]) == (EVERY, 0, EVERY)
    assert [r["step"] for r in done] == [1, 2, 3]  # step 3 is lost: after the checkpoint
    lost = {r["step"]: r["loss"] for r in done if r["step"] > state["step"]}
    assert_resumed_to_the_end(run, resume(run, capsys), state["step"], lost)


DYING_SAVE = """
import io, os, signal, sys
import torch
real_save, calls = torch.save, []

def dying_save(obj, f, *args, **kwargs):
    calls.append(1)
    if len(calls) < 2:
        return real_save(obj, f, *args, **kwargs)
    buffer = io.BytesIO()
    real_save(obj, buffer, *args, **kwargs)
    f.write(buffer.getvalue()[: buffer.tell() // 2])  # half of the second checkpoint
    f.flush()
    os.fsync(f.fileno())
    os.kill(os.getpid(), signal.SIGKILL)

torch.save = dying_save
from monopp.train import main
sys.exit(main(sys.argv[1:]))
"""


def test_kill_9_while_writing_a_checkpoint_keeps_the_previous_one(world, tmp_path, capsys):
    run = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-c", DYING_SAVE, *train_args(world, run)],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=ENV,
    )  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    (partial,) = (run / "checkpoints").glob(".last.pt.*.tmp")  # the write that was cut off
    assert partial.stat().st_size > 0
    state = load_checkpoint(run / "checkpoints" / "last.pt")  # the first checkpoint, whole
    assert (state["step"], state["epoch"], state["epoch_step"]) == (EVERY, 0, EVERY)
    done = log(run)
    assert [r["step"] for r in done] == [1, 2, 3]  # killed saving the end of epoch 0
    lost = {r["step"]: r["loss"] for r in done if r["step"] > EVERY}
    assert_resumed_to_the_end(run, resume(run, capsys), EVERY, lost)
    assert not partial.exists()  # the resumed run cleared the leftover


def test_disk_full_while_saving_stops_with_one_line_and_keeps_the_checkpoint(
    world, tmp_path, monkeypatch, capsys
):
    run = tmp_path / "run"
    real_save, seen = torch.save, {}

    def full_disk(obj, f, *args, **kwargs):
        if "first" not in seen:
            seen["first"] = True
            return real_save(obj, f, *args, **kwargs)
        seen["last.pt"] = hashlib.sha256((run / "checkpoints" / "last.pt").read_bytes()).digest()
        f.write(b"\0" * 4096)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt.torch, "save", full_disk)
    code = main(train_args(world, run, "train.checkpoint_every_steps=1"))
    err = [line.rsplit("\r", 1)[-1] for line in capsys.readouterr().err.split("\n")]
    err = [line for line in err if line.strip()]
    assert code == 1 and len(err) == 1, err
    last = run / "checkpoints" / "last.pt"
    assert err[0] == (
        f"monopp.train: error: cannot write checkpoint '{last}': No space left on device; "
        "the previous last.pt is intact"
    )
    assert hashlib.sha256(last.read_bytes()).digest() == seen["last.pt"]
    assert load_checkpoint(last)["step"] == 1
    assert not list(last.parent.glob(".*.tmp"))


def test_unwritable_checkpoint_folder_is_a_clear_error(tmp_path, monkeypatch):
    path = save_checkpoint({"step": 1}, tmp_path / "last.pt")
    before = path.read_bytes()

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(ckpt.tempfile, "mkstemp", denied)
    with pytest.raises(CheckpointWriteError) as info:
        save_checkpoint({"step": 2}, path)
    assert str(info.value) == (
        f"cannot write checkpoint '{path}': Permission denied; the previous last.pt is intact"
    )
    assert path.read_bytes() == before
    with pytest.raises(CheckpointWriteError, match="no other.pt was written"):
        save_checkpoint({"step": 2}, tmp_path / "other.pt")


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_read_only_checkpoint_folder(tmp_path):
    path = save_checkpoint({"step": 1}, tmp_path / "checkpoints" / "last.pt")
    before = path.read_bytes()
    path.parent.chmod(0o555)
    try:
        with pytest.raises(CheckpointWriteError, match="Permission denied; the previous"):
            save_checkpoint({"step": 2}, path)
    finally:
        path.parent.chmod(0o755)
    assert path.read_bytes() == before and os.listdir(path.parent) == ["last.pt"]


def test_failed_copy_to_best_leaves_no_partial_file(tmp_path, monkeypatch):
    last = save_checkpoint({"step": 1}, tmp_path / "last.pt")
    best = save_checkpoint({"step": 0}, tmp_path / "best.pt")
    before = best.read_bytes()

    def no_link(*args):
        raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))

    def full_copy(source, target):
        Path(target).write_bytes(b"\0" * 10)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt.os, "link", no_link)
    monkeypatch.setattr("shutil.copyfile", full_copy)
    with pytest.raises(CheckpointWriteError, match="No space left on device; the previous"):
        link_or_copy(last, best)
    assert best.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.pt", "last.pt"]


# ---------------------------------------------------------------------------------------------
# A distributed worker that dies or hangs

WORKER = """
import os, sys, time
from monopp import trainer

if os.environ["RANK"] == "1":
    def broken_step(self, batch):
        if os.environ["FAULT"] == "exit":
            os._exit(3)  # the worker dies (an OOM kill, a crashed node)
        time.sleep(600)  # the worker hangs (a deadlock, a stuck file system)
    trainer.Trainer.train_step = broken_step
from monopp.train import main
sys.exit(main(sys.argv[1:]))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    "fault",
    ["exit", pytest.param("hang", marks=pytest.mark.slow)],  # hang: ddp_timeout_s + 10 s
)
def test_a_dead_or_hung_ddp_worker_stops_the_run_with_a_clear_message(world, tmp_path, fault):
    timeout_s = 10
    port = _free_port()
    procs = []
    for rank in (0, 1):
        env = {**ENV, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "RANK": str(rank),
               "LOCAL_RANK": str(rank), "WORLD_SIZE": "2", "FAULT": fault}  # fmt: skip
        args = train_args(world, tmp_path / "run", f"train.ddp_timeout_s={timeout_s}")
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", WORKER, *args],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                cwd=REPO,
                env=env,
            )  # fmt: skip
        )
    try:
        # bytes: text mode would turn the progress bar's \r (a redraw) into line breaks
        err = procs[0].communicate(timeout=180)[1].decode()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    lines = [line.rsplit("\r", 1)[-1] for line in err.split("\n")]
    lines = [line for line in lines if line.strip()]
    assert procs[0].returncode == 1, err[-3000:]
    assert len(lines) == 1 and "Traceback" not in err, err[-3000:]
    assert lines[0].startswith("monopp.train: error: distributed training failed on rank 0 of 2")
    assert f"train.ddp_timeout_s = {timeout_s} s" in lines[0]
    # No wall-clock bound here (it flakes on a loaded machine): communicate's timeout above
    # is the hang guard, and the message names train.ddp_timeout_s as what ended the run.
