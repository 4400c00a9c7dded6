"""Scale-out on JAX's own multi-process runtime (``jax.distributed``): one global mesh over every
process's devices, on one host or several.

A run over P processes starts the same command in every process with the address of process 0 (the
coordinator), P and the process's own index; each process joins with :func:`initialize` before its
first JAX computation, after which ``jax.devices()`` lists every process's devices and
:func:`global_mesh` spans them.  A batch whose leading axis is independent (the tuner's training
scenarios, the poses of a verification grid) is placed on that mesh with :func:`shard`: every process
holds the same host data (drawn from the same seed), keeps only its own rows on its own devices, and a
jitted computation runs each device's share in place; XLA inserts the collectives a mean over the batch
needs (CPU collectives by gloo over TCP, part of ``jaxlib``).  :func:`gather` brings a sharded result
back to every process.  Every process must run the same jitted computations in the same order (the
tuner's steps depend only on values every process receives alike); only the primary process (index 0)
writes files and prints.

The options are parsed and checked without importing JAX (:func:`cluster_from`, :func:`cli_options`),
so the command line answers at once; :func:`initialize` imports JAX.

Public API
----------
- :class:`Cluster` (frozen): ``coordinator`` ("HOST:PORT"), ``num_processes``, ``process_id``,
  ``timeout_s``; :func:`cluster_from` builds and checks one from options or the environment
  (``REDPAR_COORDINATOR``, ``REDPAR_NUM_PROCESSES``, ``REDPAR_PROCESS_ID``), ``None`` for a
  single process.
- :func:`initialize` (join; idempotent for the same cluster), :func:`is_primary`,
  :func:`process_count`, :func:`process_index`.
- :func:`global_mesh`, :func:`shard`, :func:`gather`, :func:`check_same` (refuse processes whose
  inputs differ, e.g. different parameter files).
- :func:`cli_options`: the ``--coordinator``, ``--num-processes``, ``--process-id`` options of
  ``redpar tune`` and ``redpar verify``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from .errors import InvalidInputError

__all__ = [
    "ENV_COORDINATOR",
    "ENV_NUM_PROCESSES",
    "ENV_PROCESS_ID",
    "MAX_PROCESSES",
    "Cluster",
    "check_same",
    "cli_options",
    "cluster_from",
    "cluster_from_cli",
    "gather",
    "global_mesh",
    "initialize",
    "is_primary",
    "parse_address",
    "process_count",
    "process_index",
    "shard",
]

ENV_COORDINATOR = "REDPAR_COORDINATOR"
ENV_NUM_PROCESSES = "REDPAR_NUM_PROCESSES"
ENV_PROCESS_ID = "REDPAR_PROCESS_ID"
#: Largest process count accepted (a sanity bound on a typo, far above any lab cluster).
MAX_PROCESSES = 4096

_F = TypeVar("_F", bound=Callable[..., Any])
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)$")


@dataclasses.dataclass(frozen=True)
class Cluster:
    """Where a process stands in a multi-process run (checked by :func:`cluster_from`).

    - ``coordinator``: "HOST:PORT" of process 0's coordinator service (every process the same).
    - ``num_processes`` P ≥ 1 and ``process_id`` i ∈ [0, P).
    - ``timeout_s``: how long :func:`initialize` waits for every process to join.
    """

    coordinator: str
    num_processes: int
    process_id: int
    timeout_s: int = 300

    @property
    def primary(self) -> bool:
        """True for process 0, the one that writes files and prints."""
        return self.process_id == 0


def _int(name: str, value: Any) -> int:
    if isinstance(value, bool):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, int):
        return value
    try:
        return int(str(value).strip(), 10)
    except ValueError:
        raise InvalidInputError(f"{name} must be an integer, got {value!r}") from None


def parse_address(address: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (an IPv6 host in brackets: ``"[::1]:1234"``) as (host, port), or
    :class:`InvalidInputError` saying what is wrong."""
    text = str(address).strip()
    host, sep, port_s = text.rpartition(":")
    if not sep or not host or not port_s:
        raise InvalidInputError(f"--coordinator must be HOST:PORT (e.g. node0:12345), got {address!r}")
    if not _HOST.match(host):
        raise InvalidInputError(f"--coordinator: {host!r} is not a host name or address (in {address!r})")
    if not port_s.isdigit() or not 1 <= int(port_s) <= 65535:
        raise InvalidInputError(f"--coordinator: the port must be an integer in [1, 65535], got {port_s!r}")
    return host, int(port_s)


def cluster_from(coordinator: str | None = None, num_processes: Any = None, process_id: Any = None,
                 environ: Mapping[str, str] | None = None, timeout_s: int = 300) -> Cluster | None:
    """The :class:`Cluster` the options (or, where an option is ``None``, the environment variables
    ``REDPAR_COORDINATOR``, ``REDPAR_NUM_PROCESSES``, ``REDPAR_PROCESS_ID``) describe, checked; ``None``
    when none of the three is given (a single process, as without the options).

    :class:`InvalidInputError` when only some are given, the address is not HOST:PORT, P is not in
    [1, :data:`MAX_PROCESSES`] or i not in [0, P).  Imports nothing heavy (no JAX).
    """
    env = os.environ if environ is None else environ
    vals = {"--coordinator": coordinator if coordinator is not None else env.get(ENV_COORDINATOR),
            "--num-processes": num_processes if num_processes is not None else env.get(ENV_NUM_PROCESSES),
            "--process-id": process_id if process_id is not None else env.get(ENV_PROCESS_ID)}
    vals = {k: (None if v is None or (isinstance(v, str) and not v.strip()) else v) for k, v in vals.items()}
    given = [k for k, v in vals.items() if v is not None]
    if not given:
        return None
    missing = [k for k, v in vals.items() if v is None]
    if missing:
        raise InvalidInputError(f"a multi-process run needs --coordinator, --num-processes and --process-id "
                                f"together: {', '.join(given)} given without {', '.join(missing)}")
    host, port = parse_address(str(vals["--coordinator"]))
    n = _int("--num-processes", vals["--num-processes"])
    if not 1 <= n <= MAX_PROCESSES:
        raise InvalidInputError(f"--num-processes must be an integer in [1, {MAX_PROCESSES}], got {n}")
    i = _int("--process-id", vals["--process-id"])
    if not 0 <= i < n:
        raise InvalidInputError(f"--process-id must be an integer in [0, {n - 1}] for {n} processes, got {i}")
    if not (isinstance(timeout_s, int) and timeout_s >= 1):
        raise InvalidInputError(f"timeout_s must be a positive integer, got {timeout_s!r}")
    return Cluster(coordinator=f"{host}:{port}", num_processes=n, process_id=i, timeout_s=timeout_s)


_joined: Cluster | None = None


def initialize(cluster: Cluster | None) -> None:
    """Join the multi-process run ``cluster`` (``None``: nothing to do, a single process).

    Call it before the first JAX computation of the process (after any ``XLA_FLAGS`` set-up such as
    :func:`redpar.use_all_cores`): it selects the gloo CPU collectives and calls
    ``jax.distributed.initialize``, which waits up to ``cluster.timeout_s`` for every process.  A
    second call with the same cluster does nothing; with another, or once JAX's backend has started,
    :class:`InvalidInputError`.
    """
    global _joined
    if cluster is None:
        return
    if not isinstance(cluster, Cluster):
        raise InvalidInputError(f"cluster must be a redpar.distributed.Cluster, got {type(cluster).__name__}")
    if _joined is not None:
        if _joined == cluster:
            return
        raise InvalidInputError(f"this process already joined {_joined}; it cannot join {cluster}")
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise InvalidInputError("redpar.distributed.initialize must run before the first JAX computation "
                                "of the process (JAX's backend has started)")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=cluster.coordinator, num_processes=cluster.num_processes,
                               process_id=cluster.process_id, initialization_timeout=cluster.timeout_s)
    _joined = cluster


def process_count() -> int:
    """P, the number of processes of the run (1 without :func:`initialize`)."""
    return 1 if _joined is None else _joined.num_processes


def process_index() -> int:
    """This process's index i (0 without :func:`initialize`)."""
    return 0 if _joined is None else _joined.process_id


def is_primary() -> bool:
    """True in process 0 (and in a single process): the one that writes files and prints."""
    return process_index() == 0


def global_mesh(axis: str = "batch", devices: Any = None) -> Any:
    """A one-axis :class:`jax.sharding.Mesh` named ``axis`` over ``devices`` (default every device of
    every process, ``jax.devices()``, in JAX's global order)."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    devs = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devs), (axis,))


def shard(tree: Any, mesh: Any, axis: str | None = None) -> Any:
    """Every leaf of ``tree`` as a global array whose leading axis is split over the mesh axis
    ``axis`` (default the mesh's first); the leading size must be a multiple of the axis size.

    Every process passes the same values (host data, or arrays local to the process); each one
    places only its own rows, on its own devices, so nothing is sent between processes.  In a single
    process this is ``jax.device_put`` onto the sharding.
    """
    import jax
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec

    name = mesh.axis_names[0] if axis is None else axis
    sharding = NamedSharding(mesh, PartitionSpec(name))
    size = mesh.shape[name]
    if sharding.is_fully_addressable:
        return jax.device_put(tree, sharding)

    def place(x: Any) -> Any:
        host = np.asarray(x)
        if host.ndim == 0 or host.shape[0] % size:
            raise InvalidInputError(f"shard: a leading axis of {host.shape[:1]} does not split over "
                                    f"{size} devices")
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree_util.tree_map(place, tree)


def gather(tree: Any) -> Any:
    """Every leaf of ``tree`` (JAX arrays, sharded or not) as a NumPy array with its full value, in
    every process (an all-gather across the processes where a leaf spans other processes' devices;
    every process must call it, in the same order)."""
    import jax
    import numpy as np

    def one(x: Any) -> Any:
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree_util.tree_map(one, tree)


def check_same(label: str, *values: Any) -> None:
    """Refuse a run whose processes were given different inputs: a digest of ``values`` (arrays,
    numbers, strings; PyTrees of them) is compared across the processes (one small all-gather;
    every process must call it).  :class:`InvalidInputError` naming ``label`` and the processes
    that differ from process 0.  Nothing to do in a single process."""
    if process_count() == 1:
        return
    import jax
    import numpy as np
    from jax.experimental import multihost_utils

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(values):
        arr = np.asarray(leaf)
        h.update(str((arr.dtype.str, arr.shape)).encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    mine = np.frombuffer(h.digest()[:8], dtype=np.uint32).copy()
    every = np.asarray(multihost_utils.process_allgather(mine)).reshape(process_count(), -1)
    differ = [i for i in range(every.shape[0]) if not np.array_equal(every[i], every[0])]
    if differ:
        raise InvalidInputError(f"the processes of this run were given different {label}: processes "
                                f"{differ} differ from process 0 (start every process with the same "
                                f"options and files)")


def cli_options(command: _F) -> _F:
    """Add ``--coordinator HOST:PORT``, ``--num-processes N`` and ``--process-id I`` (each with its
    ``REDPAR_*`` environment variable) to a click command.  The command receives them as
    ``coordinator``, ``num_processes``, ``process_id`` and turns them into a :class:`Cluster` with
    :func:`cluster_from` (a problem is a usage error there, before JAX is imported)."""
    import click

    help_text = {
        "coordinator": "Multi-process run: HOST:PORT of process 0's coordinator (the same in every "
                       f"process; also ${ENV_COORDINATOR}).  The batch is sharded over every process's "
                       "devices (docs/architecture.md).",
        "num_processes": f"Multi-process run: the number of processes (also ${ENV_NUM_PROCESSES}).",
        "process_id": f"Multi-process run: this process's index in [0, N) (also ${ENV_PROCESS_ID}); "
                      "process 0 writes the outputs.",
    }
    command = click.option("--process-id", "process_id", type=str, default=None, envvar=ENV_PROCESS_ID,
                           metavar="I", help=help_text["process_id"])(command)
    command = click.option("--num-processes", "num_processes", type=str, default=None,
                           envvar=ENV_NUM_PROCESSES, metavar="N", help=help_text["num_processes"])(command)
    command = click.option("--coordinator", "coordinator", type=str, default=None, envvar=ENV_COORDINATOR,
                           metavar="HOST:PORT", help=help_text["coordinator"])(command)
    return command


def cluster_from_cli(coordinator: str | None, num_processes: str | None,
                     process_id: str | None) -> Cluster | None:
    """:func:`cluster_from` for a command's options (the environment already merged by click): a
    problem is a usage error (exit 2), reported before anything is computed."""
    import click

    try:
        return cluster_from(coordinator, num_processes, process_id, environ={})
    except InvalidInputError as e:
        raise click.UsageError(str(e)) from None
