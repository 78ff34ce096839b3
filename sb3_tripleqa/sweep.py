"""
One way to run a grid of jobs (methods × settings × seeds): :func:`run_jobs`, in processes of this machine
(``backend="local"``) or as tasks of a `Ray <https://docs.ray.io>`_ cluster (``backend="ray"``). ``sb3-tripleqa
reproduce`` and ``sb3-tripleqa benchmark`` (``--backend``, ``--address``), :func:`sb3_tripleqa.experiments.run_seeds`,
:func:`sb3_tripleqa.benchmark.run_suite` and the tuning scripts in ``benchmarks/`` all go through it.

Ray is an optional extra: ``pip install "sb3-tripleqa[ray]"``. It is imported only when the Ray backend is used.

- **One machine** (``address=None``): a Ray instance is started for the call with ``workers`` CPUs (one per core by
  default) and shut down at its end. Its workers are processes of this machine started with this process's
  environment, so they import the same code (``PYTHONPATH`` and the installed packages); nothing is shipped.
  Starting Ray and its workers takes about 10 s (2 cores): for a few short jobs the local backend is faster.
- **A cluster** (``address="auto"``, ``"HOST:PORT"`` or ``"ray://HOST:10001"``, as ``ray.init(address=...)``): the
  jobs run where the cluster puts them. Every node needs the same version of sb3-tripleqa (and of its dependencies)
  installed, e.g. in the cluster's image or setup commands, and the module of the job's function importable there
  (a function of a script's ``__main__`` is shipped by value). Each task checks that its node runs this process's
  version of sb3-tripleqa. The connection is closed at the end of the call; the cluster keeps running.
- A process already connected to Ray (``ray.is_initialized()``, e.g. inside :func:`session`) uses that connection
  and keeps it.

Each job is one Ray task of one CPU, with PyTorch held to one thread (numba's code in this package is
single-threaded; Ray sets ``OMP_NUM_THREADS`` to the task's CPUs where the environment does not), so that
``workers`` tasks share ``workers`` cores without oversubscribing them. The workers' output (their prints and
warnings) is not forwarded and Ray's own log is kept to errors; a job's exception comes back as :class:`JobError`.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
import pickle
import signal
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext, suppress
from typing import Any

import numpy as np

from sb3_tripleqa.version import __version__

__all__ = ["BACKENDS", "RAY_INSTALL", "JobError", "check_backend", "import_ray", "run_jobs", "session"]

#: The backends of :func:`run_jobs` (``--backend`` of the command line): processes of this machine, or Ray tasks.
BACKENDS: tuple[str, ...] = ("local", "ray")

#: How to install the Ray backend's dependency.
RAY_INSTALL = 'pip install "sb3-tripleqa[ray]"'

#: Characters of a job's ``repr`` that :class:`JobError` quotes (a longer one loses its middle, not its end).
_JOB_TEXT = 600


class JobError(RuntimeError):
    """
    A job of :func:`run_jobs` raised an exception. The message names the job (its index and its value); the
    job's own exception is ``__cause__`` (from a worker process: with the worker's traceback chained to it).

    :param message: the message
    :param index: the job's index in ``jobs``
    :param job: the job
    """

    def __init__(self, message: str, index: int, job: Any):
        super().__init__(message)
        self.index = index
        self.job = job


def _job_error(index: int, jobs: Sequence[Any], error: BaseException, hint: str = "") -> JobError:
    text = repr(jobs[index])
    if len(text) > _JOB_TEXT:
        text = f"{text[: _JOB_TEXT * 2 // 3]} ... {text[-(_JOB_TEXT // 3) :]}"
    name = type(error).__name__
    return JobError(
        f"job {index} of {len(jobs)} failed with {name}: {error}{hint}; the job: {text}", index, jobs[index]
    )


def check_positive_int(value: Any, name: str) -> None:
    """
    Refuse what is not a positive integer (a count of workers, seeds, steps, agents), naming the parameter.

    :raises ValueError: ``"<name> must be a positive integer, got <value>"``
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


def _check_workers(workers: int | None) -> None:
    if workers is not None:
        check_positive_int(workers, "workers")


def import_optional(module: str, needed_by: str, install: str) -> Any:
    """
    Import an optional dependency (an extra of the package).

    :param module: its module's name
    :param needed_by: what needs it, for the message (``"the Ray backend"``)
    :param install: how to install it, for the message
    :return: the module
    :raises ImportError: when it is not installed, saying how to install it
    """
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(f"{needed_by} needs {module}, which is not installed here: {install}") from error


def import_ray() -> Any:
    """
    Import Ray, the Ray backend's optional dependency.

    :return: the ``ray`` module
    :raises ImportError: when Ray is not installed, saying how to install it
    """
    return import_optional("ray", "the Ray backend", RAY_INSTALL)


def check_backend(backend: str, address: str | None = None) -> None:
    """
    Check the arguments of a backend before any work: its name, an address only for Ray, Ray installed for Ray.

    :param backend: one of :data:`BACKENDS`
    :param address: the Ray cluster's address, or ``None``
    :raises ValueError: for an unknown backend, or an address with another backend than Ray or an empty one
    :raises ImportError: for the Ray backend without Ray installed
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if address is not None:
        if backend != "ray":
            raise ValueError(f"address is a Ray cluster's address, for backend 'ray' only; got backend {backend!r}")
        if not isinstance(address, str) or not address.strip():
            raise ValueError(f"address must be a Ray cluster's address such as 'auto' or 'HOST:6379', got {address!r}")
    if backend == "ray":
        import_ray()


@contextmanager
def session(backend: str = "local", *, workers: int | None = None, address: str | None = None) -> Iterator[None]:
    """
    Keep a backend's resources for several calls of :func:`run_jobs` (Ray: start or connect once, not per call).
    For ``"local"`` it does nothing (each call starts its own pool).

    :param backend: one of :data:`BACKENDS`
    :param workers: Ray started here: its CPUs (default: one per core)
    :param address: the Ray cluster's address; ``None``: start Ray on this machine
    """
    check_backend(backend, address)
    _check_workers(workers)
    with _ray_session(workers, address) if backend == "ray" else nullcontext():
        yield


@contextmanager
def _ray_session(workers: int | None, address: str | None) -> Iterator[None]:
    """Ray for the block: this process's connection if it has one (kept), else one started or opened here (closed)."""
    ray = import_ray()
    if ray.is_initialized():
        yield
        return
    quiet = {"log_to_driver": False, "logging_level": logging.ERROR}
    if address is None:
        ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, **quiet)
    else:
        ray.init(address=address, **quiet)
    try:
        yield
    finally:
        ray.shutdown()


def run_jobs(
    function: Callable[[Any], Any],
    jobs: Sequence[Any],
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """
    ``function(job)`` for every job, in processes of this machine or as Ray tasks, with the results in the order of
    ``jobs``. Ctrl-C (``KeyboardInterrupt``) stops the jobs that have not finished (local: the pool is
    terminated; Ray: the tasks are cancelled) and is raised again; so is an exception of a job (as
    :class:`JobError`) or of ``on_result``.

    :param function: a module-level function (the workers import it; Ray ships one of ``__main__`` by value)
    :param jobs: its arguments, one per call (picklable)
    :param backend: ``"local"``: ``workers`` processes of this machine, started with ``spawn`` (this process when one
        is enough); ``"ray"``: one Ray task of one CPU per job (see the module's documentation)
    :param workers: local: processes; Ray started here: its CPUs; an existing Ray connection or a cluster: at most
        this many jobs at a time; ``None``: one per core (a cluster: as many as it schedules)
    :param address: Ray only: the cluster's address (``ray.init(address=...)``: ``"auto"``, ``"HOST:PORT"``,
        ``"ray://HOST:10001"``); ``None``: start Ray on this machine for the call
    :param on_result: called in this process with ``(index, result)`` as each job finishes (in any order)
    :return: the results, in the order of ``jobs``
    :raises ValueError: for an unknown backend, an address without Ray, or ``workers`` that is not a positive integer
    :raises ImportError: for the Ray backend without Ray installed
    :raises JobError: when a job raises; it names the job and chains the job's exception
    """
    check_backend(backend, address)
    _check_workers(workers)
    jobs = list(jobs)
    if not jobs:
        return []
    if backend == "ray":
        return _run_ray(function, jobs, workers, address, on_result)
    return _run_local(function, jobs, workers, on_result)


# ----------------------------------------------------------------------------------------------- local
class _WorkerTraceback(Exception):
    """The traceback of an exception in a worker process, as text (chained to the exception in this process)."""


def _ignore_interrupts() -> None:
    # in the workers: Ctrl-C is the parent's to handle (it stops the pool); a worker stopped by it would
    # take its job with it
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed_call(function: Callable[[Any], Any], item: tuple[int, Any]) -> tuple[int, bool, Any]:
    """In a worker: ``(index, True, result)``, or ``(index, False, (exception, traceback text))`` for a failed job."""
    index, job = item
    try:
        return index, True, function(job)
    except Exception as error:
        text = traceback.format_exc()
        try:
            pickle.dumps(error)
        except Exception:  # an exception that cannot travel back: its type and message do
            error = RuntimeError(f"{type(error).__name__}: {error}")
        return index, False, (error, text)


def _run_local(
    function: Callable[[Any], Any], jobs: list[Any], workers: int | None, on_result: Callable[[int, Any], None] | None
) -> list[Any]:
    import multiprocessing as mp

    workers = min(workers or os.cpu_count() or 1, len(jobs))
    results: dict[int, Any] = {}

    def finish(index: int, result: Any) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    if workers == 1:
        for index, job in enumerate(jobs):
            try:
                result = function(job)
            except Exception as error:
                raise _job_error(index, jobs, error) from error
            finish(index, result)
    else:
        call = functools.partial(_indexed_call, function)
        with mp.get_context("spawn").Pool(workers, initializer=_ignore_interrupts) as pool:
            for index, ok, value in pool.imap_unordered(call, list(enumerate(jobs)), chunksize=1):
                if not ok:
                    error, text = value
                    error.__cause__ = _WorkerTraceback(f"in the worker process:\n{text}")
                    raise _job_error(index, jobs, error) from error
                finish(index, value)
    return [results[i] for i in range(len(jobs))]


# ------------------------------------------------------------------------------------------------- ray
def _ray_task(function: Callable[[Any], Any], job: Any, version: str) -> Any:
    """A job in a Ray worker: the driver's version of the package, one PyTorch thread, then ``function(job)``."""
    if version != __version__:
        raise RuntimeError(
            f"this Ray worker runs sb3-tripleqa {__version__}, the driver {version}: install the same version on "
            "every node of the cluster"
        )
    torch = sys.modules.get("torch")  # numba's code here has no threads; PyTorch's would take the node's cores
    if torch is None:  # not imported yet (``import sb3_tripleqa`` does not import it): it will start on one thread
        os.environ["OMP_NUM_THREADS"] = "1"
    elif torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return function(job)


def _run_ray(
    function: Callable[[Any], Any],
    jobs: list[Any],
    workers: int | None,
    address: str | None,
    on_result: Callable[[int, Any], None] | None,
) -> list[Any]:
    ray = import_ray()
    results: dict[int, Any] = {}
    with _ray_session(workers, address):
        task = ray.remote(num_cpus=1)(_ray_task)
        function_ref = ray.put(function)
        waiting = iter(range(len(jobs)))
        pending: dict[Any, int] = {}
        limit = workers or len(jobs)

        def submit() -> None:
            while len(pending) < limit:
                index = next(waiting, None)
                if index is None:
                    return
                pending[task.remote(function_ref, jobs[index], __version__)] = index

        try:
            submit()
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as error:  # the job's exception (RayTaskError), or its worker's or node's end
                    cause = getattr(error, "cause", None) or error
                    hint = ""
                    if isinstance(cause, ModuleNotFoundError):
                        hint = " (on a Ray cluster every node needs sb3-tripleqa and the job's module installed)"
                    raise _job_error(index, jobs, cause, hint) from error
                submit()  # the next job starts before on_result runs
                results[index] = result
                if on_result is not None:
                    on_result(index, result)
        except BaseException:  # Ctrl-C, a failed job, an error of on_result: the unfinished jobs stop
            for ref in pending:
                with suppress(Exception):  # best effort: the error on its way out is the one to see
                    ray.cancel(ref, force=True)
            raise
    return [results[i] for i in range(len(jobs))]
