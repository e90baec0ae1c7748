"""Scale-out: the processes of one run, started through torchrun and joined by `jax.distributed`.

A run of N processes is N copies of the same ``hexapod`` command. `launch` starts them on this
machine through torchrun's own API (`torch.distributed.launcher.api.elastic_launch`, the engine
behind ``torchrun --standalone``); on several machines ``torchrun`` (or SLURM's ``srun`` running
``torchrun`` once per node) starts them instead, with the same command line:

    hexapod --processes 2 tune --seed 0                       # this machine, two processes
    torchrun --nnodes 2 --node-rank K --nproc-per-node 16 --master-addr node0 \\
        --master-port 29500 -m hexapod_mjx.cli tune           # K = 0 on node0, 1 on node1

Every process reads its place from the variables torchrun sets (``MASTER_ADDR``, ``MASTER_PORT``,
``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``; `Place.from_environ`) and
`join` connects JAX's side: ``jax.distributed.initialize`` with gloo CPU collectives, its
coordinator on ``MASTER_ADDR`` at port ``HEXAPOD_JAX_PORT`` (default ``MASTER_PORT + 1``, since
``MASTER_PORT`` itself is torch.distributed's, which rsl-rl's PPO uses). The work is then split by
the commands: each process computes its share of a batch (`share`) and `allgather` gives every
process the whole result, so the optimizer state stays the same everywhere (`check_identical`).
Files and stdout are written by process 0 only (`is_main`); the other processes' stdout goes to
``os.devnull``, and what libraries print on file descriptor 1 goes to stderr.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import pickle
import socket
import sys
import uuid
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np

PROCESSES_ENV = "HEXAPOD_PROCESSES"
JAX_PORT_ENV = "HEXAPOD_JAX_PORT"
MAX_PROCESSES = 4096

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Place:
    """Where this process sits in its run (torchrun's variables).

    Attributes:
      rank: global process index, 0 to world_size - 1 (``RANK``).
      world_size: processes in the run (``WORLD_SIZE``).
      local_rank: index among this machine's processes (``LOCAL_RANK``).
      local_world_size: processes on this machine (``LOCAL_WORLD_SIZE``).
      master_addr: host of process 0 (``MASTER_ADDR``).
      jax_port: port of JAX's coordinator on that host (``HEXAPOD_JAX_PORT``, else
        ``MASTER_PORT + 1``).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    master_addr: str = "127.0.0.1"
    jax_port: int = 0

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] = os.environ) -> Place:
        """The place of a process started by torchrun (or SLURM with those variables); a lone
        process (no ``WORLD_SIZE``) is rank 0 of 1.

        Raises:
          ValueError: a variable out of range, named with the allowed range.
        """

        def integer(name: str, default: int, lo: int, hi: int) -> int:
            text = environ.get(name)
            if text is None:
                return default
            try:
                value = int(text)
            except ValueError:
                raise ValueError(f"{name}={text!r} is not an integer") from None
            if not lo <= value <= hi:
                raise ValueError(f"{name}={value}; allowed range {lo} to {hi}")
            return value

        world = integer("WORLD_SIZE", 1, 1, MAX_PROCESSES)
        if world == 1:
            return cls()
        rank = integer("RANK", 0, 0, world - 1)
        local_world = integer("LOCAL_WORLD_SIZE", world, 1, world)
        local_rank = integer("LOCAL_RANK", 0, 0, local_world - 1)
        master_port = integer("MASTER_PORT", 29500, 1, 65534)
        jax_port = integer(JAX_PORT_ENV, master_port + 1, 1, 65535)
        addr = environ.get("MASTER_ADDR", "127.0.0.1")
        return cls(rank, world, local_rank, local_world, addr, jax_port)


_place = Place()


def place() -> Place:
    """This process's `Place` (rank 0 of 1 until `join`)."""
    return _place


def is_main() -> bool:
    """Whether this process writes the run's files and stdout (process 0)."""
    return _place.rank == 0


def join(environ: Mapping[str, str] = os.environ, jax_collectives: bool = True) -> Place:
    """Joins this process to its run, before any JAX computation; a lone process changes nothing.

    With several processes: the stdout of processes other than 0 goes to ``os.devnull`` and,
    with `jax_collectives`, ``jax.distributed.initialize`` (gloo CPU collectives) connects the
    processes' JAX runtimes (`allgather`, `broadcast`). Without it (``hexapod train``: rsl-rl's
    PPO communicates through torch.distributed) each process's JAX stays on its own devices.
    Returns its `Place`.
    """
    global _place
    where = Place.from_environ(environ)
    if where.world_size == 1:
        return where
    _place = where
    _stdout_for_results_only(where.rank == 0)
    if not jax_collectives:
        return where
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=f"{where.master_addr}:{where.jax_port}",
        num_processes=where.world_size,
        process_id=where.rank,
        local_device_ids=_own_gpu(where),
    )
    _mjx_on_local_device(jax.local_devices()[0])
    return where


def _own_gpu(where: Place) -> list[int] | None:
    """``[LOCAL_RANK]`` where JAX has a CUDA plugin installed and the machine has a GPU for each
    of its processes, so that each process computes on its own GPU (without it every process
    would see all of them and compute on the first); None on CPU. Written to
    ``jax.distributed.initialize``'s documented ``local_device_ids``; not yet run on GPUs."""
    from importlib import metadata

    def installed(name: str) -> bool:
        try:
            metadata.version(name)
        except metadata.PackageNotFoundError:
            return False
        return True

    if not any(installed(p) for p in ("jax-cuda12-plugin", "jax-cuda13-plugin")):
        return None
    return [where.local_rank] if _cuda_devices() >= where.local_world_size else None


def _cuda_devices() -> int:
    """CUDA devices torch sees (0 without torch or CUDA)."""
    try:
        import torch
    except ImportError:
        return 0
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def _mjx_on_local_device(device: Any) -> None:
    """MJX's ``put_model``, ``put_data`` and ``make_data`` place their arrays on
    ``jax.devices()[0]`` when no device is given (mujoco 3.x/4.0 `mjx._src.io._resolve_device`):
    in a multi-process run that is process 0's device, which the other processes cannot address
    ("Closing over jax.Array that spans non-addressable devices"). Here they default to this
    process's first local device instead."""
    import functools

    from hexapod_mjx.mjx_import import mjx

    for name in ("put_model", "put_data", "make_data"):
        original = getattr(mjx, name)

        @functools.wraps(original)
        def placed(
            *args: Any,
            _original: Callable = original,
            _local: Any = device,
            device: Any = None,
            **kwargs: Any,
        ) -> Any:
            return _original(*args, device=device or _local, **kwargs)

        setattr(mjx, name, placed)


def _stdout_for_results_only(main: bool) -> None:
    """Python's stdout: the real one on process 0, ``os.devnull`` elsewhere; what the libraries
    print to file descriptor 1 (gloo's connection lines) goes to stderr, so stdout stays JSON."""
    sys.stdout.flush()
    real = os.dup(1)
    os.dup2(2, 1)
    # for the life of the process
    sys.stdout = os.fdopen(real, "w") if main else open(os.devnull, "w")  # noqa: SIM115


def fail_fast(fn: Callable[[], int]) -> int:
    """`fn()` in a process of a run: an exception is printed and ends this process at once with
    status 1 (no exit handlers: JAX's would wait for the other processes, which may wait for this
    one), so torchrun sees the failure and stops the others."""
    if _place.world_size == 1:
        return fn()
    try:
        return fn()
    except Exception:
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)


def usable_cores() -> int:
    """The CPU cores this process may use (its affinity; the CPU count where that is unknown)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def default_processes(environ: Mapping[str, str] = os.environ) -> int:
    """Processes of a run when ``--processes`` is not given: ``HEXAPOD_PROCESSES``, else one per
    GPU when torch sees CUDA devices, else one per CPU core this process may use."""
    text = environ.get(PROCESSES_ENV)
    if text:
        return processes_count(text, PROCESSES_ENV)
    gpus = _cuda_devices()
    if gpus:
        return gpus
    return usable_cores()


def processes_count(text: str, name: str = "--processes") -> int:
    """Parses a process count, 1 to `MAX_PROCESSES`.

    Raises:
      ValueError: naming `name` and the allowed range.
    """
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name} {text!r} is not an integer") from None
    if not 1 <= value <= MAX_PROCESSES:
        raise ValueError(f"{name} {value}; allowed range 1 to {MAX_PROCESSES}")
    return value


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(argv: Sequence[str], processes: int, program: Sequence[str] = ("-m", "hexapod_mjx.cli")) -> int:
    """Runs ``python PROGRAM ARGV`` (by default the ``hexapod`` command) as `processes` processes
    on this machine through torchrun's API (standalone c10d rendezvous on localhost, no
    restarts) and waits for them.

    Returns:
      0 when every process succeeded, else the exit status of the first process that failed.
    """
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    os.environ[JAX_PORT_ENV] = str(_free_port())  # the children inherit the environment
    # the failed process reports its own error; torchrun's log lines about it would only repeat it
    logging.getLogger("torch.distributed.elastic").setLevel(logging.CRITICAL)
    config = LaunchConfig(
        min_nodes=1,
        max_nodes=1,
        nproc_per_node=processes,
        run_id=str(uuid.uuid4()),
        rdzv_backend="c10d",
        rdzv_endpoint="localhost:0",
        max_restarts=0,
        monitor_interval=0.1,
        start_method="spawn",
    )
    try:
        elastic_launch(config, sys.executable)(*program, *argv)
    except ChildFailedError as e:
        codes = [f.exitcode for _, f in sorted(e.failures.items())]
        return next((c for c in codes if c and c > 0), 1)
    return 0


# --- the work of a run, split and gathered ---------------------------------------------------
def share(n: int, rank: int | None = None, count: int | None = None) -> np.ndarray:
    """The indices into a batch of `n` items that process `rank` of `count` computes: a
    contiguous chunk of ceil(n / count), the last chunks padded with item n - 1 (so every process
    compiles one shape). `gather_share` undoes it."""
    rank = _place.rank if rank is None else rank
    count = _place.world_size if count is None else count
    chunk = -(-n // count)
    return np.minimum(np.arange(rank * chunk, (rank + 1) * chunk), n - 1)


def allgather(tree: Any) -> Any:
    """Every process's `tree` (same structure and shapes everywhere), concatenated along axis 0
    in rank order, on every process (numpy leaves). One process: the tree as numpy."""
    import jax

    if _place.world_size == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def gather_share(tree: Any, n: int) -> Any:
    """The whole batch of `n` items from every process's `share` of it (leading axis)."""
    import jax

    return jax.tree_util.tree_map(lambda x: x[:n], allgather(tree))


def broadcast(obj: T) -> T:
    """Process 0's `obj` (any picklable value) on every process."""
    if _place.world_size == 1:
        return obj
    return gather_objects(obj if is_main() else None)[0]


def gather_objects(obj: Any) -> list[Any]:
    """Every process's `obj` (any picklable value), in rank order, on every process."""
    if _place.world_size == 1:
        return [obj]
    payload = np.frombuffer(pickle.dumps(obj), np.uint8)
    sizes = allgather(np.array([payload.size], np.int32))
    padded = np.zeros((1, int(sizes.max())), np.uint8)
    padded[0, : payload.size] = payload
    rows = allgather(padded)
    return [pickle.loads(rows[r, : sizes[r]].tobytes()) for r in range(len(sizes))]


def from_main(fn: Callable[[], T]) -> T:
    """`fn()` computed by process 0 (reading files only it may see), returned on every process;
    an exception it raises is raised on every process."""
    if _place.world_size == 1:
        return fn()
    outcome: tuple[bool, Any] = (True, None)
    if is_main():
        try:
            outcome = (True, fn())
        except Exception as e:  # re-raised below, on every process
            outcome = (False, e)
    ok, value = broadcast(outcome)
    if not ok:
        raise value
    return value


_barriers = [0]


def barrier(timeout_s: float = 3600.0) -> None:
    """Waits until every process of the run reaches its matching `barrier` call (JAX's
    coordination service: a blocking RPC, no CPU spent while waiting, unlike a collective)."""
    if _place.world_size == 1:
        return
    from jax._src import distributed

    _barriers[0] += 1
    distributed.global_state.client.wait_at_barrier(f"hexapod-{_barriers[0]}", int(timeout_s * 1000))


def digest(tree: Any) -> bytes:
    """SHA-256 of a pytree's leaves (dtype, shape and bytes), for comparing states exactly."""
    import jax

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(tree):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.digest()


def _allgather_bytes(value: bytes) -> list[bytes]:
    return [row.tobytes() for row in allgather(np.frombuffer(value, np.uint8)[None])]


def check_identical(tree: Any, what: str, gather: Callable[[bytes], list[bytes]] | None = None) -> None:
    """Raises RuntimeError unless `tree` is bit-for-bit the same on every process.

    Args:
      tree: a pytree of arrays. what: its name in the error.
      gather: every process's digest in rank order from this one's (default: JAX's all-gather;
        ``hexapod train``, whose processes talk through torch.distributed, passes its own).

    Raises:
      RuntimeError: naming `what` and the processes that differ from process 0.
    """
    if _place.world_size == 1:
        return
    digests = (gather or _allgather_bytes)(digest(tree))
    differ = [r for r in range(len(digests)) if digests[r] != digests[0]]
    if differ:
        raise RuntimeError(f"{what} differs between process 0 and processes {differ}")
