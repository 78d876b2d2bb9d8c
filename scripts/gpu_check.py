"""GPU readiness check: every path of a first CUDA run, in one script and one table.

On one GPU (at most ~8 minutes)::

    python scripts/gpu_check.py --out runs/gpu_check

trains each stage (warm-up, homography, distillation) for ``--steps`` steps at 640x192 on the
synthetic world, once per precision (fp32, bf16, fp16), with ``data.num_workers=4`` under
``torchrun --standalone --nproc_per_node 1``; each run validates after every stage. The fp32
run also writes a mid-stage checkpoint, which a second run continues with ``--resume``; its
losses and final weights are compared with the uninterrupted run. Then ``monopp.infer``
(the automatic path and plain fp32), ``monopp.export`` (ONNX, checked with onnxruntime) and
the inference section of ``monopp.benchmark`` run on the fp32 checkpoint. It prints one
table (step time, peak memory, losses finite, resume equal, the inference and export
results) and writes it with every measurement to ``OUT/gpu_check.md`` and
``OUT/gpu_check.json``. Exit status 0 when every check passed, 1 otherwise.

On a CPU, as a smoke test of the same code (``tests/scripts/test_gpu_check.py``)::

    python scripts/gpu_check.py --device cpu --steps 2 --size 128x64 --precisions fp32

(defaults on a CPU: 128x64, 2 steps per stage, fp32 and bf16, 2 loader workers, ResNet-18
everywhere, batch 2, no benchmark). fp16 needs CUDA.

What it cannot check: at world size 1 ``monopp.utils.distributed.init_distributed`` joins no
process group, so neither NCCL/gloo nor DistributedDataParallel take part (one GPU cannot
hold two NCCL ranks). On CUDA, backward kernels with atomic adds (grid_sample, some
convolutions) are not bitwise reproducible, so after a resume only the first resumed step's
loss can be bitwise equal (it is computed from the restored weights and the restored data
order); the later differences are reported as numbers.

Internally each training process is this script in ``--worker`` mode: it runs
``monopp.train``'s command line in-process with ``Trainer.train_step``, ``validate`` and
``_log_step`` wrapped to time each step (synchronising CUDA), read the peak memory of each
stage and write the mid-stage checkpoint, and writes those records to a JSON file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BASE_CONFIG = REPO / "configs" / "synthetic_tiny.yaml"
STAGES = ("warmup", "homography", "distill")
MAX_FRAMES = 60  # frames per synthetic sequence at most (more sequences instead)


# ---------------------------------------------------------------------------- the worker
def worker(argv: list[str]) -> int:
    """``--worker OUT.json SAVE_AT -- TRAIN ARGS``: train, recording every step into OUT."""
    out_path, save_at = Path(argv[0]), int(argv[1])
    train_args = argv[3:] if len(argv) > 2 and argv[2] == "--" else argv[2:]
    import resource

    import torch

    import monopp.trainer as trainer_module
    from monopp.train import main as train_main

    Trainer = trainer_module.Trainer
    steps: list[dict[str, Any]] = []
    validations: list[dict[str, Any]] = []
    state = {"stage": None, "last_end": None, "saved": None}

    def sync(trainer) -> None:
        if trainer.device.type == "cuda":
            torch.cuda.synchronize(trainer.device)

    def peak_mib(trainer) -> float:
        if trainer.device.type == "cuda":
            return torch.cuda.max_memory_allocated(trainer.device) / 2**20
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

    original_step = Trainer.train_step

    def train_step(self, batch):
        stage = self.stage_name
        if stage != state["stage"]:
            state["stage"] = stage
            if self.device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(self.device)
        sync(self)
        start = time.perf_counter()
        wait = None if state["last_end"] is None else start - state["last_end"]
        result = original_step(self, batch)
        sync(self)
        end = time.perf_counter()
        state["last_end"] = end
        steps.append(
            {
                "step": self.step,
                "stage": result.stage,
                "seconds": end - start,
                "loader_wait": wait,
                "loss": result.loss,
                "terms": result.terms,
                "skipped": result.skipped,
                "bad_terms": result.bad_terms,
                "peak_mib": peak_mib(self),
            }
        )
        return result

    original_validate = Trainer.validate

    def validate(self):
        sync(self)
        start = time.perf_counter()
        values = original_validate(self)
        sync(self)
        validations.append({"seconds": time.perf_counter() - start, "values": values})
        state["last_end"] = None  # the next step's loader wait is not the loader's
        return values

    original_log_step = Trainer._log_step

    def log_step(self, result):
        original_log_step(self, result)
        # where the trainer writes its own checkpoints: after the step is counted and logged
        if save_at and self.step == save_at and not result.skipped and self.main:
            path = self.run_dir / "checkpoints" / f"resume_at_{save_at}.pt"
            self.save(path)
            state["saved"] = str(path)

    Trainer.train_step = train_step
    Trainer.validate = validate
    Trainer._log_step = log_step
    start = time.perf_counter()
    rc = train_main(train_args)
    record = {
        "rc": rc,
        "seconds": time.perf_counter() - start,
        "steps": steps,
        "validations": validations,
        "saved": state["saved"],
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "device_name": torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu",
    }
    out_path.write_text(json.dumps(record, indent=1, default=_json_default) + "\n")
    return rc


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return str(value)


# ---------------------------------------------------------------------------- the driver
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Parse the command line and fill the per-device defaults."""
    parser = argparse.ArgumentParser(
        prog="gpu_check.py",
        description="Train every stage in every precision, validate, resume, infer and export "
        "on the synthetic world; print one table.",
    )
    parser.add_argument("--device", choices=("cuda", "cpu"), default="cuda")
    parser.add_argument("--out", default="runs/gpu_check", help="folder for data, runs, table")
    parser.add_argument("--steps", type=int, help="steps per stage (cuda 20, cpu 2)")
    parser.add_argument("--size", help="WIDTHxHEIGHT, multiples of 32 (cuda 640x192, cpu 128x64)")
    parser.add_argument(
        "--precisions", help="comma-separated subset of fp32,bf16,fp16 (cuda all, cpu fp32,bf16)"
    )
    parser.add_argument("--batch-size", type=int, help="samples per step (cuda 12, cpu 2)")
    parser.add_argument(
        "--layers",
        help="mono,warp,pose encoder depths (cuda 50,50,18 as configs/kitti_monopp.yaml; cpu "
        "18,18,18)",
    )
    parser.add_argument("--num-workers", type=int, help="loader workers (cuda 4, cpu 2)")
    parser.add_argument(
        "--benchmark",
        action=argparse.BooleanOptionalAction,
        help="run monopp.benchmark's inference section (default: on with cuda)",
    )
    parser.add_argument("--no-resume", action="store_true", help="skip the resume check")
    parser.add_argument(
        "--budget-s", type=float, default=480.0, help="stop starting new checks after this"
    )
    args = parser.parse_args(argv)
    cuda = args.device == "cuda"
    args.steps = args.steps or (20 if cuda else 2)
    args.size = args.size or ("640x192" if cuda else "128x64")
    try:
        args.width, args.height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        parser.error(f"--size must be WIDTHxHEIGHT, e.g. 640x192, got {args.size!r}")
    args.precisions = (args.precisions or ("fp32,bf16,fp16" if cuda else "fp32,bf16")).split(",")
    bad = [p for p in args.precisions if p not in ("fp32", "bf16", "fp16")]
    if bad:
        parser.error(f"--precisions: unknown {bad}; choose from fp32, bf16, fp16")
    if not cuda and "fp16" in args.precisions:
        parser.error("--precisions: fp16 needs CUDA (train.precision fp16 refuses a CPU)")
    args.batch_size = args.batch_size or (12 if cuda else 2)
    args.layers = [int(v) for v in (args.layers or ("50,50,18" if cuda else "18,18,18")).split(",")]
    if len(args.layers) != 3:
        parser.error("--layers needs three depths: mono,warp,pose")
    args.num_workers = 4 if cuda and args.num_workers is None else (args.num_workers or 2)
    args.benchmark = cuda if args.benchmark is None else args.benchmark
    if args.steps < 2:
        parser.error("--steps must be >= 2 (the resume check stops half-way through a stage)")
    return args


def dataset_shape(steps: int, batch: int) -> tuple[int, int]:
    """(training sequences, frames per sequence) giving exactly ``steps`` batches per epoch.

    A sequence of F frames gives F - 2 training triplets; the loader drops the last partial
    batch, so the count must lie in [steps * batch, (steps + 1) * batch).
    """
    need = steps * batch
    for sequences in range(1, need + 1):
        per = -(-need // sequences)
        if per + 2 <= MAX_FRAMES and sequences * per < need + batch:
            return sequences, per + 2
    raise ValueError(f"no synthetic dataset shape gives {steps} steps of batch {batch}")


def overrides(args: argparse.Namespace, data: Path, precision: str) -> list[str]:
    """The ``monopp.train`` overrides of one run."""
    sequences, frames = dataset_shape(args.steps, args.batch_size)
    mono, warp, pose = args.layers
    return [
        f"data.data_path={data}",
        f"data.splits_dir={data / 'splits'}",
        f"data.width={args.width}",
        f"data.height={args.height}",
        f"data.num_workers={args.num_workers}",
        f"data.synthetic.sequences={sequences + 2}",
        f"data.synthetic.frames={frames}",
        "data.synthetic.val_sequences=1",
        "data.synthetic.test_sequences=1",
        f"model.mono_encoder_layers={mono}",
        f"model.warp_encoder_layers={warp}",
        f"model.pose_encoder_layers={pose}",
        f"optim.batch_size={args.batch_size}",
        f"train.device={args.device}",
        f"train.precision={precision}",
        "train.log_every_steps=1",
        "train.image_log_every_steps=0",
        "train.val_every_epochs=1",
    ]


class Driver:
    """Runs the checks one after the other within the time budget, collecting the results."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.out = Path(args.out).resolve()
        self.start = time.perf_counter()
        self.results: dict[str, Any] = {"args": {k: v for k, v in vars(args).items()}}

    def left(self) -> float:
        """Seconds of the budget left."""
        return self.args.budget_s - (time.perf_counter() - self.start)

    def run(self, name: str, cmd: list[str], timeout: float | None = None) -> dict[str, Any]:
        """Run a command with its output in ``OUT/logs/NAME.log``; never raises."""
        timeout = max(10.0, min(timeout or self.left(), self.left() + 60.0))
        log = self.out / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get(
            "PYTHONPATH", "")]))  # fmt: skip
        start = time.perf_counter()
        with open(log, "w") as handle:
            try:
                proc = subprocess.run(
                    cmd, stdout=handle, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                    timeout=timeout,
                )  # fmt: skip
                rc = proc.returncode
            except subprocess.TimeoutExpired:
                rc = "timeout"
        seconds = time.perf_counter() - start
        if rc != 0:
            tail = log.read_text(errors="replace").splitlines()[-15:]
            print(f"[{name}] exit {rc} after {seconds:.0f} s; last lines of {log}:", flush=True)
            print("\n".join("    " + line for line in tail), flush=True)
        else:
            print(f"[{name}] ok in {seconds:.0f} s", flush=True)
        return {"rc": rc, "seconds": seconds, "log": str(log)}

    # ---------------------------------------------------------------- data
    def data(self) -> Path:
        """Generate the synthetic dataset (parallel), in the form ``ensure_dataset`` reuses."""
        from monopp.config import load_config
        from monopp.data.synthetic import ensure_dataset

        data = self.out / "data"
        cfg = load_config([BASE_CONFIG], overrides(self.args, data, "fp32"))
        d, sy = cfg.data, cfg.data.synthetic
        info = data / "synthetic_info.json"
        if not (info.is_file() and json.loads(info.read_text()).get("complete")):
            cmd = [
                sys.executable, "-m", "monopp.data.synthetic", "--out", str(data),
                "--layout", "kitti", "--sequences", str(sy.sequences),
                "--frames", str(sy.frames), "--width", str(d.width), "--height", str(d.height),
                "--camera-height", repr(d.camera_height), "--pitch", repr(d.camera_pitch_deg),
                "--roll", repr(d.camera_roll_deg), "--seed", str(sy.seed),
                "--moving-objects", str(sy.moving_objects),
                "--lead-car-fraction", repr(sy.lead_car_fraction),
                "--standstill-fraction", repr(sy.standstill_fraction),
                "--creep-fraction", repr(sy.creep_fraction),
                "--val-sequences", str(sy.val_sequences),
                "--test-sequences", str(sy.test_sequences),
                "--workers", str(max(1, min(sy.sequences, (os.cpu_count() or 2) // 2))),
                "--quiet", "--overwrite",
            ]  # fmt: skip
            self.results["data"] = self.run("data", cmd, timeout=300)
        ensure_dataset(d, quiet=True)  # raises if monopp.train would not reuse it
        return data

    # ---------------------------------------------------------------- training
    def train(self, precision: str, data: Path, save_at: int = 0) -> dict[str, Any]:
        """Train every stage in one precision under torchrun (checkpoint at ``save_at``)."""
        name = f"train_{precision}"
        run_dir = self.out / "runs" / name
        record_path = self.out / "logs" / f"{name}.json"
        record_path.unlink(missing_ok=True)
        cmd = [
            *torchrun(), str(Path(__file__).resolve()), "--worker", str(record_path),
            str(save_at), "--", "--config", str(BASE_CONFIG), "--run-dir", str(run_dir),
            "--overwrite", *overrides(self.args, data, precision),
        ]  # fmt: skip
        result = self.run(name, cmd)
        result["run_dir"] = str(run_dir)
        if record_path.is_file():
            result.update(json.loads(record_path.read_text()))
        return result

    def resume(self, reference: dict[str, Any]) -> dict[str, Any]:
        """Continue the fp32 run from its mid-stage checkpoint; compare with the reference."""
        checkpoint = reference.get("saved")
        if not checkpoint:
            return {"rc": "no checkpoint", "equal": False}
        run_dir = self.out / "runs" / "resume_fp32"
        shutil.rmtree(run_dir, ignore_errors=True)
        record_path = self.out / "logs" / "resume_fp32.json"
        cmd = [
            *torchrun(), str(Path(__file__).resolve()), "--worker", str(record_path), "0",
            "--", "--resume", checkpoint, "--run-dir", str(run_dir),
        ]  # fmt: skip
        result = self.run("resume_fp32", cmd)
        if not record_path.is_file():
            return {**result, "equal": False}
        resumed = json.loads(record_path.read_text())
        result.update(resumed)
        ref = {s["step"]: s["loss"] for s in reference["steps"] if not s["skipped"]}
        got = {s["step"]: s["loss"] for s in resumed["steps"] if not s["skipped"]}
        common = sorted(set(ref) & set(got))
        diffs = [abs(got[k] - ref[k]) / max(abs(ref[k]), 1e-12) for k in common]
        first = common[0] if common else None
        result.update(
            saved_step=reference["saved_step"],
            compared_steps=len(common),
            expected_steps=len([s for s in ref if s > int(reference["saved_step"])]),
            first_step=first,
            first_equal=bool(common) and got[first] == ref[first],
            max_rel_diff=max(diffs) if diffs else None,
            weights_max_abs_diff=weights_diff(
                Path(reference["run_dir"]) / "checkpoints" / "last.pt",
                run_dir / "checkpoints" / "last.pt",
            ),
        )
        result["equal"] = (
            result["rc"] == 0
            and result["compared_steps"] == result["expected_steps"] > 0
            and result["first_equal"]
        )
        return result

    # ---------------------------------------------------------------- inference
    def inference(self, checkpoint: Path, data: Path) -> dict[str, Any]:
        """``monopp.infer`` with the automatic path and with plain fp32 on the test frames."""
        import numpy as np

        drive = (data / "splits" / "synthetic" / "test_files.txt").read_text().split()[0]
        frames = data / drive / "image_02" / "data"
        out: dict[str, Any] = {}
        depths = {}
        for path in ("auto", "fp32"):
            folder = self.out / "infer" / path
            shutil.rmtree(folder, ignore_errors=True)
            cmd = [
                sys.executable, "-m", "monopp.infer", "--checkpoint", str(checkpoint),
                "--input", str(frames), "--output", str(folder), "--device", self.args.device,
                "--path", path, "--ply", "--quiet",
            ]  # fmt: skip
            result = self.run(f"infer_{path}", cmd, timeout=240)
            summary = folder / "summary.json"
            if result["rc"] == 0 and summary.is_file():
                info = json.loads(summary.read_text())
                result["frames"] = info.get("num_frames")
                result["path"] = info.get("path", info.get("inference_path", path))
                arrays = [np.load(f) for f in sorted(folder.glob("*_depth.npy"))]
                depths[path] = np.stack(arrays) if arrays else None
                result["finite"] = bool(arrays) and all(np.isfinite(a).all() for a in arrays)
            out[path] = result
        if depths.get("auto") is not None and depths.get("fp32") is not None:
            a, b = depths["auto"], depths["fp32"]
            out["auto_vs_fp32_median_rel"] = float(np.median(np.abs(a - b) / np.abs(b)))
        return out

    def export(self, checkpoint: Path) -> dict[str, Any]:
        """``monopp.export`` to ONNX, checked against PyTorch with onnxruntime."""
        target = self.out / "export" / "monopp.onnx"
        target.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "monopp.export", "--checkpoint", str(checkpoint),
               "--output", str(target)]  # fmt: skip
        result = self.run("export", cmd, timeout=300)
        result["bytes"] = target.stat().st_size if target.is_file() else 0
        return result

    def benchmark(self, checkpoint: Path) -> dict[str, Any]:
        """``monopp.benchmark``'s inference section (every path) on the checkpoint."""
        target = self.out / "benchmark.json"
        cmd = [
            sys.executable, "-m", "monopp.benchmark", "--quick", "--sections", "inference",
            "--no-compile", "--device", self.args.device, "--checkpoint", str(checkpoint),
            "--height", str(self.args.height), "--width", str(self.args.width),
            "--json", str(target), "--quiet",
        ]  # fmt: skip
        result = self.run("benchmark", cmd, timeout=300)
        if target.is_file():
            result["json"] = str(target)
        return result


def torchrun() -> list[str]:
    """The torchrun command line for one process on this machine."""
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "1"]


def weights_diff(a: Path, b: Path) -> float | None:
    """Largest absolute difference between two checkpoints' model tensors (None: missing)."""
    if not (a.is_file() and b.is_file()):
        return None
    import torch

    from monopp.utils.checkpoint import load_checkpoint

    sa, sb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    if sa.keys() != sb.keys():
        return math.inf
    worst = 0.0
    for k, v in sa.items():
        if v.is_floating_point():
            worst = max(worst, float((v.double() - sb[k].double()).abs().max()))
        elif not torch.equal(v, sb[k]):
            worst = math.inf
    return worst


# ---------------------------------------------------------------------------- the table
def stage_rows(precision: str, result: dict[str, Any], steps_per_stage: int) -> list[list[str]]:
    """Table rows of one training run: one per stage."""
    rows = []
    steps = result.get("steps", [])
    for stage in STAGES:
        mine = [s for s in steps if s["stage"] == stage]
        timed = [s["seconds"] for s in mine[1:]] or [s["seconds"] for s in mine]  # no warm-up
        waits = [s["loader_wait"] for s in mine[1:] if s["loader_wait"] is not None]
        finite = bool(mine) and all(
            not s["skipped"] and s["loss"] is not None and math.isfinite(s["loss"]) for s in mine
        )
        rows.append(
            [
                precision,
                stage,
                f"{len(mine)}/{steps_per_stage}",
                f"{1000 * statistics.median(timed):.0f}" if timed else "-",
                f"{1000 * statistics.median(waits):.0f}" if waits else "-",
                f"{max(s['peak_mib'] for s in mine):.0f}" if mine else "-",
                "yes" if finite else "NO",
            ]
        )
    return rows


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)])


def report(driver: Driver) -> tuple[str, bool]:
    """The table (markdown) and whether every check passed."""
    args, res = driver.args, driver.results
    ok = True
    memory = "peak MiB (CUDA allocated)" if args.device == "cuda" else "max RSS MiB"
    header = ["precision", "stage", "steps", "step ms (median)", "ms between steps", memory,
              "losses finite"]  # fmt: skip
    rows = []
    for precision in args.precisions:
        result = res.get(f"train_{precision}")
        if result is None:
            rows.append([precision, "-", "not run (time budget)", "", "", "", "NO"])
            ok = False
            continue
        stage_table = stage_rows(precision, result, args.steps)
        rows += stage_table
        ok &= result.get("rc") == 0 and all(r[-1] == "yes" for r in stage_table)
        ok &= all(r[2] == f"{args.steps}/{args.steps}" for r in stage_table)
    device = next((r.get("device_name") for r in res.values() if isinstance(r, dict) and
                   r.get("device_name")), args.device)  # fmt: skip
    text = [
        f"gpu_check on {device} ({args.device}), {args.width}x{args.height}, batch "
        f"{args.batch_size}, encoders {args.layers}, {args.num_workers} loader workers, "
        f"torchrun world size 1",
        "",
        markdown(header, rows),
        "",
    ]
    checks = []
    for precision in args.precisions:
        vals = res.get(f"train_{precision}", {}).get("validations", [])
        finite = bool(vals) and all(
            all(v is not None and math.isfinite(v) for v in x["values"].values()) and x["values"]
            for x in vals
        )
        seconds = sum(x["seconds"] for x in vals)
        checks.append([f"validation ({precision})", f"{len(vals)} passes, {seconds:.1f} s",
                       "yes" if finite and len(vals) == len(STAGES) else "NO"])  # fmt: skip
    r = res.get("resume")
    if r is not None:
        detail = (
            f"checkpoint at step {r.get('saved_step')}; {r.get('compared_steps')}/"
            f"{r.get('expected_steps')} steps compared; first resumed step loss "
            f"{'bitwise equal' if r.get('first_equal') else 'DIFFERENT'}; max rel loss diff "
            f"{_num(r.get('max_rel_diff'))}; final weights max |diff| "
            f"{_num(r.get('weights_max_abs_diff'))}"
        )
        checks.append(["resume (fp32)", detail, "yes" if r.get("equal") else "NO"])
    elif not args.no_resume:
        checks.append(["resume (fp32)", "not run", "NO"])
    inf = res.get("inference")
    if inf is not None:
        for path in ("auto", "fp32"):
            x = inf.get(path, {})
            checks.append([f"infer --path {path}", f"{x.get('frames')} frames, path "
                           f"{x.get('path')}, {x.get('seconds', 0):.1f} s",
                           "yes" if x.get("rc") == 0 and x.get("finite") else "NO"])  # fmt: skip
        if "auto_vs_fp32_median_rel" in inf:
            checks.append(["infer auto vs fp32", f"median rel depth diff "
                           f"{inf['auto_vs_fp32_median_rel']:.2e}",
                           "yes" if inf["auto_vs_fp32_median_rel"] <= 0.01 else "NO"])  # fmt: skip
    elif "train_fp32" in res:
        checks.append(["infer", "not run", "NO"])
    e = res.get("export")
    if e is not None:
        checks.append(["export ONNX (+ onnxruntime check)",
                       f"{e.get('bytes', 0) / 2**20:.1f} MiB, {e.get('seconds', 0):.1f} s",
                       "yes" if e.get("rc") == 0 else "NO"])  # fmt: skip
    b = res.get("benchmark")
    if b is not None:
        checks.append(["benchmark inference", f"{b.get('seconds', 0):.1f} s, {b.get('json')}",
                       "yes" if b.get("rc") == 0 else "NO"])  # fmt: skip
    ok &= all(c[-1] == "yes" for c in checks)
    text += [markdown(["check", "result", "ok"], checks), ""]
    paths = benchmark_rows(b.get("json") if b else None)
    if paths:
        head = ["inference path", "ms (batch 1)", "ms (batch 8)", "median rel diff", "valid"]
        text += [markdown(head, paths), ""]
    text.append(f"total {time.perf_counter() - driver.start:.0f} s; "
                f"{'all checks passed' if ok else 'SOME CHECKS FAILED'}")  # fmt: skip
    return "\n".join(text) + "\n", ok


def benchmark_rows(path: str | None) -> list[list[str]]:
    """One row per inference path of a ``monopp.benchmark --json`` file (none if absent)."""
    if not path or not Path(path).is_file():
        return []
    inference = json.loads(Path(path).read_text()).get("inference") or {}
    rows = [["baseline (Monodepth2-style fp32)", _num(inference.get("baseline_ms")),
             _num(inference.get("baseline_ms_b8")), "-", "-"]]  # fmt: skip
    for name, p in (inference.get("paths") or {}).items():
        rows.append([name, _num(p.get("ms")), _num(p.get("ms_b8")), _num(p.get("rel_diff")),
                     "yes" if p.get("valid") else "no"])  # fmt: skip
    return rows


def _num(value: Any) -> str:
    return "-" if value is None else f"{value:.3g}"


def main(argv: list[str] | None = None) -> int:
    """Run every check and print the table; 0 when all passed."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        return worker(argv[1:])
    args = parse_args(argv)
    driver = Driver(args)
    driver.out.mkdir(parents=True, exist_ok=True)
    res = driver.results
    data = driver.data()
    total = args.steps * len(STAGES)
    save_at = 0 if args.no_resume else args.steps + args.steps // 2  # mid-stage 2
    for precision in args.precisions:
        if driver.left() <= 0:
            break
        first = precision == "fp32"
        res[f"train_{precision}"] = driver.train(precision, data, save_at if first else 0)
        if first and save_at:
            res["train_fp32"]["saved_step"] = save_at
        if first and res["train_fp32"].get("rc") == 0:
            checkpoint = Path(res["train_fp32"]["run_dir"]) / "checkpoints" / "last.pt"
            if not args.no_resume and driver.left() > 0:
                res["resume"] = driver.resume(res["train_fp32"])
            if driver.left() > 0:
                res["inference"] = driver.inference(checkpoint, data)
            if driver.left() > 0:
                res["export"] = driver.export(checkpoint)
    fp32_done = res.get("train_fp32", {}).get("rc") == 0
    if args.benchmark and fp32_done and driver.left() > 0:
        checkpoint = Path(res["train_fp32"]["run_dir"]) / "checkpoints" / "last.pt"
        res["benchmark"] = driver.benchmark(checkpoint)
    res["total_steps_per_run"] = total
    table, ok = report(driver)
    print(table, end="")
    (driver.out / "gpu_check.md").write_text(table)
    (driver.out / "gpu_check.json").write_text(
        json.dumps(res, indent=1, default=_json_default) + "\n"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
