"""Executors: run sweep tasks somewhere and hand back each row as its episode finishes.

``local`` is a process pool on this machine; ``ray`` sends the same tasks to a Ray cluster
(or a local Ray instance). Either way each worker is a separate single-threaded process
that compiles the kernels once and then runs task after task; results depend only on the
task, never on the worker, so the executors are interchangeable.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import multiprocessing
import os
import queue
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from dualctrl_sim import compile_notice
from dualctrl_sim.experiments.spec import EpisodeTask
from dualctrl_sim.scenario import ConfigError

BACKENDS = ("local", "ray")
HEARTBEAT_S = 1.0  # the longest a local sweep's parent waits without a word to its caller
# Called with the workers' compile notices since the last call (often none).
Heartbeat = Callable[[list[str]], None]

# One thread per worker: the workers are the parallelism, and BLAS threads on top of them
# would only contend for the same cores.
SINGLE_THREADED = {
    name: "1"
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
}


@dataclass(frozen=True)
class TaskOutcome:
    """What came back for one task: its row, or the error that stopped it, or that it was
    interrupted (Ctrl-C reached the worker)."""

    task: EpisodeTask
    row: dict[str, Any] | None
    error: str = ""
    interrupted: bool = False


def run_safely(task: EpisodeTask) -> TaskOutcome:
    """Run one task in a worker; an unexpected exception comes back as text instead of
    ending the sweep, so the other episodes still run and are stored. An interrupt comes
    back as such: raised out of a pool's task it would end the worker without an answer,
    and the pool would wait for that task for ever."""
    from dualctrl_sim.experiments.tasks import run_task

    try:
        return TaskOutcome(task, run_task(task))
    except Exception as exc:
        return TaskOutcome(task, None, f"{type(exc).__name__}: {exc}")
    except KeyboardInterrupt:
        return TaskOutcome(task, None, "interrupted", interrupted=True)


def _delivered(outcome: TaskOutcome) -> TaskOutcome:
    """``outcome``, or KeyboardInterrupt in the parent if the task was interrupted: Ctrl-C
    stops the whole command, wherever it was caught, and the interrupted episode is not a
    result."""
    if outcome.interrupted:
        raise KeyboardInterrupt
    return outcome


def _worker_init(parent_pid: int, notices: Any) -> None:
    """Leave Ctrl-C to the parent, and die with the parent even if it is killed outright
    (``kill -9``), instead of living on as an orphan holding a core. (OSQP takes SIGINT
    over while it solves all the same: the MPC on OSQP raises it as KeyboardInterrupt, and
    ``run_safely`` hands that back as an interrupted task.) The worker's compile notices go
    to the parent through the queue ``notices``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the line above
        os._exit(1)
    worker = multiprocessing.current_process().name.rpartition("-")[2]
    compile_notice.install(say=notices.put, prefix=f"worker {worker}: ")


def run_local(
    tasks: Sequence[EpisodeTask], workers: int, heartbeat: Heartbeat | None = None
) -> Iterator[TaskOutcome]:
    """Run ``tasks`` on a pool of ``workers`` processes, yielding in order of completion;
    ``heartbeat`` gets the workers' compile notices at least every ``HEARTBEAT_S``."""
    for name, value in SINGLE_THREADED.items():
        os.environ.setdefault(name, value)
    context = multiprocessing.get_context("spawn")  # no inherited locks or compiled state
    notices = context.Queue()
    pool = context.Pool(workers, initializer=_worker_init, initargs=(os.getpid(), notices))
    try:
        outcomes = pool.imap_unordered(run_safely, tasks, chunksize=1)
        while True:
            try:
                outcome = outcomes.next(timeout=HEARTBEAT_S)
            except multiprocessing.TimeoutError:
                _beat(heartbeat, notices)
                continue
            except StopIteration:
                break
            _beat(heartbeat, notices)
            yield _delivered(outcome)
        pool.close()
    finally:
        pool.terminate()  # on Ctrl-C or an error in the parent: stop the workers now
        pool.join()
        notices.close()


def _beat(heartbeat: Heartbeat | None, notices: Any) -> None:
    """Hand ``heartbeat`` the notices the workers have sent since the last beat."""
    messages = []
    with contextlib.suppress(queue.Empty):
        while True:
            messages.append(notices.get_nowait())
    if heartbeat is not None:
        heartbeat(messages)


def run_ray(
    tasks: Sequence[EpisodeTask], workers: int, address: str | None
) -> Iterator[TaskOutcome]:
    """Run ``tasks`` on Ray: the cluster at ``address``, or a local instance of ``workers``
    CPUs. Every machine of a cluster needs this package installed, as here."""
    check_backend("ray")
    import ray

    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    if address:
        options["address"] = address
    else:
        options["num_cpus"] = workers
    try:
        ray.init(runtime_env={"env_vars": SINGLE_THREADED}, configure_logging=False, **options)
    except ConnectionError as exc:
        raise ConfigError(f"cannot reach the Ray cluster at {address!r}: {exc}") from None
    pending: list[Any] = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_safely)
        pending = [remote.remote(task) for task in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield _delivered(ray.get(done[0]))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()


def check_backend(backend: str) -> None:
    """Fail now, before a store is touched, if ``backend`` is unknown or not installed."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: expected one of {list(BACKENDS)}, got {backend!r}")
    if backend == "ray" and importlib.util.find_spec("ray") is None:
        raise ConfigError("--backend ray needs Ray: pip install -e '.[ray]'")


def check_options(workers: int, backend: str, address: str | None) -> None:
    """Fail now, before a store is touched, on options no executor can run with."""
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    check_backend(backend)
    if address and backend != "ray":
        raise ConfigError("--address names a Ray cluster; add --backend ray")


def run_tasks(
    tasks: Sequence[EpisodeTask],
    workers: int,
    backend: str = "local",
    address: str | None = None,
    heartbeat: Heartbeat | None = None,
) -> Iterator[TaskOutcome]:
    """Run ``tasks`` with the named backend; ``heartbeat`` (local backend) is called at
    least every ``HEARTBEAT_S`` with the workers' compile notices since the last call (Ray
    keeps its workers' output in its own logs)."""
    check_options(workers, backend, address)
    if backend == "ray":
        return run_ray(tasks, workers, address)
    return run_local(tasks, workers, heartbeat)
