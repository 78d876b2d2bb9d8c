"""Step time of a training config under several override sets, timed side by side.

    python scripts/step_time.py --config configs/synthetic_demo.yaml [--config MORE.yaml]
        [--stage 2] [--steps 10] [--warmup 2] [--threads 2] [--json FILE] [--processes R]
        --variant native= --variant gemm=train.conv_weight_grad=gemm
        --variant both=train.conv_weight_grad=gemm,model.stack_sources=true
        [KEY=VALUE ...]

Each ``--variant NAME=K=V[,K=V...]`` builds its own :class:`monopp.trainer.Trainer` from the
config plus the shared ``KEY=VALUE`` overrides plus its own, all with the same seed, enters
stage ``--stage`` (1 warm-up, 2 homography, 3 distillation: the teacher frozen, as the
schedule does it), and runs ``--warmup`` untimed steps. Then every timed batch is run by every
variant in turn, so a shared machine's slow phases hit all of them alike; the script prints
the median, mean and every step time per variant, the ratio of medians to the first
variant and the median of the process's minor page faults during a timed step. The batches
are the config's training set in order (``data.num_workers`` is not used: no loader in the
timing). A machine running other work gives other numbers: name the CPU and the threads with
the result.

A process-wide setting (``train.keep_freed_memory``: the first trainer built applies it to
the whole process) cannot be compared in one process. ``--processes R`` times every variant
in a fresh interpreter of its own instead, R rounds of them in turn (variant A, B, ..., then A,
B, ... again), each process running ``--warmup`` untimed and ``--steps`` timed steps; a
variant's step times are pooled over its rounds.

A variant's entry ``env:VAR=VALUE`` sets an environment variable in that variant's processes
only (it needs ``--processes``: what the environment selects, such as the CPU kernels, is fixed
when the interpreter starts). ``env:ONEDNN_MAX_CPU_ISA=AVX2,env:ATEN_CPU_CAPABILITY=avx2``
runs an AVX-512 CPU's kernels as an AVX2-only CPU's (README "The AVX2 code path on an
AVX-512 CPU"); each variant's JSON entry records the precision it trained in.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from monopp.batch import collate  # noqa: E402
from monopp.config import ConfigError, load_config  # noqa: E402
from monopp.data import build_dataset  # noqa: E402
from monopp.schedule import stage_at  # noqa: E402
from monopp.trainer import Trainer  # noqa: E402


class StepTimeError(ValueError):
    """A bad argument: names it and what was expected."""


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME=K=V,K=V`` (or ``NAME=`` for the config as it is) -> (NAME, [K=V, ...])."""
    name, sep, rest = text.partition("=")
    if not sep or not name:
        raise StepTimeError(f"--variant {text!r}: expected NAME=KEY=VALUE[,KEY=VALUE] or NAME=")
    overrides = [o for o in rest.split(",") if o]
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise StepTimeError(f"--variant {name}: {bad[0]!r} is not KEY=VALUE")
    try:
        split_env(overrides)  # a malformed env: entry is named with its variant here
    except StepTimeError as e:
        raise StepTimeError(f"--variant {name}: {e}") from e
    return name, overrides


ENV_PREFIX = "env:"


def split_env(overrides: list[str]) -> tuple[list[str], dict[str, str]]:
    """A variant's entries -> (config overrides, {VAR: VALUE} of its ``env:VAR=VALUE`` ones)."""
    config, env = [], {}
    for entry in overrides:
        if entry.startswith(ENV_PREFIX):
            var, _, value = entry[len(ENV_PREFIX) :].partition("=")
            if not var:
                raise StepTimeError(f"{entry!r}: expected env:VAR=VALUE")
            env[var] = value
        else:
            config.append(entry)
    return config, env


STAGES = ("warmup", "homography", "distill")


def first_epoch_of_stage(cfg, stage: int) -> int:
    """The first epoch of stage ``stage`` (1 warmup, 2 homography, 3 distill) in the schedule."""
    sched = cfg.schedule
    for epoch in range(sched.total_epochs):
        if stage_at(sched, epoch)[0] == STAGES[stage - 1]:
            return epoch
    raise StepTimeError(f"--stage {stage}: the config's schedule has no {STAGES[stage - 1]} epoch")


def time_variants(configs, shared, variants, stage=2, steps=10, warmup=2):
    """Each (name, overrides) of ``variants`` timed in this process.

    Returns:
        ({name: [seconds per timed step]}, {name: [the process's minor page faults during
        each timed step]}, {name: the precision its trainer resolved}).
    """
    if steps < 1 or warmup < 0:
        raise StepTimeError(f"--steps must be >= 1 and --warmup >= 0, got {steps}, {warmup}")
    trainers, data = {}, None
    for name, overrides in variants:
        overrides, env = split_env(overrides)
        if env:
            raise StepTimeError(
                f"--variant {name} sets {ENV_PREFIX}{next(iter(env))}: an environment "
                "variable takes effect only in a fresh interpreter; add --processes R"
            )
        try:
            cfg = load_config(configs, [*shared, *overrides])
        except ConfigError as e:
            raise StepTimeError(f"--variant {name}: {e}") from e
        data = data or build_dataset(cfg.data, mode="train")
        torch.manual_seed(cfg.train.seed)
        trainer = Trainer(cfg, data, None, run_dir=None)
        trainer.epoch = first_epoch_of_stage(cfg, stage)
        trainer._enter_stage(trainer.epoch)
        trainers[name] = trainer
    B = next(iter(trainers.values())).cfg.optim.batch_size
    n = warmup + steps
    if len(data) < B:
        raise StepTimeError(f"the training set has {len(data)} samples, fewer than a batch ({B})")
    batches = [collate([data[(i * B + j) % len(data)] for j in range(B)]) for i in range(n)]
    for trainer in trainers.values():
        for b in batches[:warmup]:
            trainer.train_step(b)
    times: dict[str, list[float]] = {name: [] for name in trainers}
    faults: dict[str, list[int]] = {name: [] for name in trainers}
    for b in batches[warmup:]:
        for name, trainer in trainers.items():
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            t0 = time.perf_counter()
            trainer.train_step(b)
            times[name].append(time.perf_counter() - t0)
            faults[name].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
    return times, faults, {name: trainer.precision for name, trainer in trainers.items()}


def time_in_processes(configs, shared, variants, stage, steps, warmup, threads, rounds):
    """As :func:`time_variants`, each variant in its own interpreter, ``rounds`` times."""
    if rounds < 1:
        raise StepTimeError(f"--processes must be >= 1, got {rounds}")
    times: dict[str, list[float]] = {name: [] for name, _ in variants}
    faults: dict[str, list[int]] = {name: [] for name, _ in variants}
    precisions: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as folder:
        for r in range(rounds):
            for name, entries in variants:
                overrides, env = split_env(entries)
                out = Path(folder) / f"{name}_{r}.json"
                command = [sys.executable, __file__, "--stage", str(stage), "--steps", str(steps)]
                command += ["--warmup", str(warmup), "--threads", str(threads), "--json", str(out)]
                command += [a for c in configs for a in ("--config", str(c))]
                command += ["--variant", f"{name}={','.join(overrides)}", *shared]
                done = subprocess.run(
                    command, capture_output=True, text=True, env={**os.environ, **env}
                )
                if done.returncode != 0:
                    tail = (done.stderr.strip().splitlines() or ["no message"])[-1]
                    raise StepTimeError(f"--variant {name} (round {r + 1}) failed: {tail}")
                step = json.loads(out.read_text())["steps"][name]
                times[name] += step["all_s"]
                faults[name] += step["faults"]
                precisions[name] = step["precision"]
    return times, faults, precisions


def summarise(
    times: dict[str, list[float]], faults: dict[str, list[int]], precisions: dict[str, str]
) -> dict[str, dict[str, float | list[float]]]:
    """Median, mean, all, the ratio of medians, the page faults and precision per variant."""
    first = statistics.median(next(iter(times.values())))
    return {
        name: {
            "median_s": statistics.median(v),
            "mean_s": statistics.fmean(v),
            "ratio_to_first": statistics.median(v) / first,
            "all_s": [round(x, 4) for x in v],
            "faults": faults[name],
            "faults_median": statistics.median(faults[name]),
            "precision": precisions[name],
        }
        for name, v in times.items()
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", action="append", required=True, help="YAML (repeatable)")
    parser.add_argument("--variant", action="append", required=True, metavar="NAME=K=V,...")
    parser.add_argument("--stage", type=int, default=2, choices=(1, 2, 3))
    parser.add_argument("--steps", type=int, default=10, help="timed steps per variant")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per variant")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: as set)")
    parser.add_argument("--json", metavar="FILE", help="also write the result here")
    parser.add_argument(
        "--processes", type=int, default=0, metavar="R",
        help="time each variant in a fresh process, R rounds (0: all in this process)",
    )  # fmt: skip
    args, shared = parser.parse_known_args(argv)
    try:
        bad = [s for s in shared if "=" not in s]
        if bad:
            raise StepTimeError(f"unknown argument {bad[0]!r} (overrides are KEY=VALUE)")
        variants = [parse_variant(v) for v in args.variant]
        names = [n for n, _ in variants]
        if len(set(names)) != len(names):
            raise StepTimeError(f"--variant names must differ, got {names}")
        if args.threads:
            torch.set_num_threads(args.threads)
        if args.processes:
            times, faults, precisions = time_in_processes(
                args.config, shared, variants, args.stage, args.steps, args.warmup,
                torch.get_num_threads(), args.processes,
            )  # fmt: skip
        else:
            times, faults, precisions = time_variants(
                args.config, shared, variants, args.stage, args.steps, args.warmup
            )
    except StepTimeError as e:
        print(f"step_time: error: {e}", file=sys.stderr)
        return 2
    result = {
        "cpu": platform.processor() or platform.machine(),
        "threads": torch.get_num_threads(),
        "stage": args.stage,
        "processes": args.processes,
        "variants": dict(variants),
        "steps": summarise(times, faults, precisions),
    }
    for name, s in result["steps"].items():
        print(
            f"{name}: median {s['median_s']:.3f} s, mean {s['mean_s']:.3f} s, "
            f"x{s['ratio_to_first']:.3f} of the first, {s['faults_median']:.0f} page faults, "
            f"{s['precision']}; "
            f"all {s['all_s']}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
