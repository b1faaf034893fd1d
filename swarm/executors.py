"""Where an experiment's work runs: the local process pool (the default) or a Ray cluster.

Both are ``concurrent.futures.Executor``s, so the sweep, the evaluation and the optimum
precompute submit work and gather futures the same way whichever runs it. The work units
are module-level functions that return their results; only the calling process writes
files (one writer per folder), so a Ray worker on another machine needs nothing but the
package installed there.

Ray is an optional extra (``pip install 'swarm-auction[ray]'``). ``address`` is a running
cluster (``ray start --head`` prints it; ``auto`` finds the local one); without one, a
private local instance is started for the run and stopped after it (``RAY_ADDRESS``, when
set, names the cluster instead; ``auto`` finds the one ``ray start`` left running here).
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, Future, as_completed

from .errors import UserError
from .options import one_of
from .processes import worker_pool

#: the values of ``--executor``
EXECUTORS = ("local", "ray")


def add_executor_options(parser) -> None:
    """``--executor`` and ``--address``, the same on every command that fans work out."""
    parser.add_argument("--executor", type=one_of(lambda: EXECUTORS, "executor"), default="local",
                        help="where the work runs: local (a process pool, the default) or ray")
    parser.add_argument("--address", default=None, metavar="HOST:PORT",
                        help="with --executor ray: the cluster to join (what `ray start --head` "
                             "printed, or auto); default: a private local Ray instance")


def executor_options(args) -> dict:
    """The parsed ``--executor``/``--address``, checked before any work starts, as keyword
    arguments of ``open_executor``."""
    executor, address = getattr(args, "executor", "local"), getattr(args, "address", None) or None
    if address and executor != "ray":
        raise UserError("--address: only with --executor ray")
    if executor == "ray":
        _import_ray()
        _cluster(address)
    return {"executor": executor, "address": address}


def open_executor(executor: str = "local", *, workers: int | None = None,
                  address: str | None = None) -> Executor:
    """An executor to use in a ``with`` block. ``workers`` bounds the local pool (default:
    CPU count); Ray runs as many tasks as the cluster has CPUs."""
    if executor == "local":
        if address:
            raise UserError("--address: only with --executor ray")
        return worker_pool(max(1, int(workers or os.cpu_count() or 1)))
    if executor == "ray":
        return RayExecutor(address)
    raise UserError(f"--executor: {executor!r} is not one of {', '.join(EXECUTORS)}")


def runs_here(executor: str, workers: int | None, jobs: int) -> bool:
    """Whether ``completed`` runs the jobs in this process: a local pool of one worker, or
    a single job, is not worth starting."""
    return executor == "local" and (workers == 1 or jobs <= 1)


def completed(fn, jobs: list[tuple], *, executor: str = "local", workers: int | None = None,
              address: str | None = None):
    """``fn(*job)`` of every job, yielded as each finishes: here (``runs_here``) or on
    ``open_executor``. When the caller stops early (an error, Ctrl-C), the jobs not started
    are cancelled."""
    if runs_here(executor, workers, len(jobs)):
        for job in jobs:
            yield fn(*job)
        return
    if not jobs:
        return
    with open_executor(executor, workers=workers, address=address) as ex:
        futures = [ex.submit(fn, *job) for job in jobs]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            for f in futures:
                f.cancel()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray: Ray is not installed; "
                        "pip install 'swarm-auction[ray]' (or 'ray>=2.9')") from None
    return ray


def _cluster(address: str | None) -> str:
    """The cluster to join: ``address``, else ``RAY_ADDRESS``, else a private local instance
    ("local"), refused at once if nothing answers there. Ray's own default would also try
    the last ``ray start`` of this machine, and wait minutes on it if that cluster is gone;
    "auto" asks for that one explicitly."""
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    if address not in ("auto", "local"):
        _probe(address)
    return address


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """Refuse an address no cluster answers on at once (Ray itself retries for minutes)."""
    import socket
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--address: {address!r} is not HOST:PORT (what `ray start --head` printed)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise UserError(f"--address: no Ray cluster at {address} ({exc.strerror or exc})") from None


def _call(fn, args):
    return fn(*args)


class RayExecutor(Executor):
    """``submit`` runs ``fn(*args)`` as a Ray task of one CPU and returns a concurrent
    future; leaving the ``with`` block cancels what has not finished and disconnects."""

    def __init__(self, address: str | None = None):
        self._ray = ray = _import_ray()
        self._refs: list = []
        address = _cluster(address)
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False,
                     logging_level="WARNING", configure_logging=True)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise UserError(f"--address: no Ray cluster at {address}: "
                            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        self._remote = ray.remote(num_cpus=1, max_retries=2)(_call)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if kwargs:
            raise TypeError("RayExecutor.submit takes positional arguments only")
        ref = self._remote.remote(fn, args)
        self._refs.append(ref)
        return ref.future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        ray = self._ray
        if not ray.is_initialized():
            return
        _, pending = ray.wait(self._refs, num_returns=len(self._refs), timeout=0) if self._refs else ([], [])
        for ref in pending:
            ray.cancel(ref, force=True)
        self._refs = []
        ray.shutdown()
