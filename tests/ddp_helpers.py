"""Two-process gloo jobs for tests: a free port and the process-group join of one rank."""

from __future__ import annotations

import os
import socket
import sys

import torch


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def join(rank: int, port: int, world_size: int = 2, timeout_s: int = 60):
    """Join the gloo group of a spawned test worker (one thread); returns its DistInfo."""
    sys.path.insert(0, os.path.dirname(__file__))  # the spawned process imports test helpers
    from monopp.utils.distributed import init_distributed

    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world_size),
    )
    torch.set_num_threads(1)
    return init_distributed("cpu", timeout_s=timeout_s)
