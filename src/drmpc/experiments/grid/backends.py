"""Where jobs run: local worker processes or Ray tasks (files travel through Ray)."""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drmpc.core.threads import AUTO_TORCH_THREADS

if TYPE_CHECKING:
    pass
from drmpc.experiments.grid.jobs import _execute, _init_worker, _Job, _one_line, _write_outputs
from drmpc.experiments.grid.spec import CHECKPOINT_FILE, ERROR_FILE, RunResult


def available_cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _import_ray(address: str) -> Any:
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            f"--ray {address}: Ray is an optional extra that is not installed "
            "(pip install 'drmpc[ray]'); without --ray the grid runs in local processes"
        ) from None
    return ray


def _run_pool(
    jobs: list[_Job],
    workers: int,
    take: Callable[[_Job], _Job | None],
    record: Callable[[RunResult], None],
) -> None:
    """Run the jobs in ``workers`` processes, each taken (claimed) only as a worker frees up."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    n = min(workers, len(jobs))
    # Never more than the auto count: a worker beside other programs collapses otherwise.
    threads = min(max(1, available_cores() // n), AUTO_TORCH_THREADS)
    ctx = multiprocessing.get_context("spawn")
    queue = list(reversed(jobs))

    def died(job: _Job, exc: BaseException) -> None:
        line = f"worker process died: {_one_line(exc)}"
        job.path.mkdir(parents=True, exist_ok=True)
        (job.path / ERROR_FILE).write_text(line + "\n")
        record(RunResult(job.run_id, job.name, job.path, "failed", error=line))

    with ProcessPoolExecutor(
        n, mp_context=ctx, initializer=_init_worker, initargs=(threads,)
    ) as ex:
        running: dict[Future[RunResult], _Job] = {}

        def fill() -> None:
            while queue and len(running) < n:
                job = take(queue.pop())
                if job is None:
                    continue
                try:
                    running[ex.submit(_execute, job)] = job
                except Exception as exc:  # the pool broke: an earlier worker process died
                    died(job, exc)

        fill()
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = running.pop(fut)
                try:
                    record(fut.result())
                except Exception as exc:  # the worker process itself died (killed, out of memory)
                    died(job, exc)
            fill()


def _connect_ray(ray: Any, address: str) -> bool:
    """Connect to the cluster at ``address``; whether this call started the connection."""
    if ray.is_initialized():
        return False
    # The dashboard of a throw-away local instance only costs start-up time; a cluster's
    # settings are its own (Ray Client forwards unknown options to the server).
    extra = {"include_dashboard": False} if address == "local" else {}
    _check_reachable(address)
    try:
        ray.init(address=address, **extra)
    except Exception as exc:
        raise RuntimeError(f"--ray {address}: cannot connect to Ray: {_one_line(exc)}") from exc
    return True


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) that nothing answers at.

    ``ray.init`` retries an unreachable cluster for many minutes before it gives up; a
    mistyped address should be a one-line error at once. ``auto``, ``local`` and anything
    that is not ``host:port`` are left to Ray, which rejects them quickly itself.
    """
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise RuntimeError(
            f"--ray {address}: cannot connect to Ray: nothing answers at {host}:{port} ({reason})"
        ) from exc


def _run_ray(ray: Any, jobs: list[_Job], cpus: int, record: Callable[[RunResult], None]) -> None:
    """Run each job as a Ray task and record the results in the order they finish."""
    # One worker environment for every task, so that OpenMP (faiss, torch) starts with the
    # reserved CPUs; no retries, as a crash is recorded like a failure and re-running the
    # grid retries it from what reached the grid folder.
    task = ray.remote(_ray_execute).options(
        num_cpus=cpus,
        max_retries=0,
        runtime_env={"env_vars": {v: str(cpus) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}},
    )
    pending: dict[Any, _Job] = {}
    try:
        for job in jobs:
            pending[task.remote(job, _inputs(job), cpus)] = job
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    result, outputs = ray.get(ref)
                except Exception as exc:  # the task died (worker killed, node lost, OOM)
                    line = f"Ray task died: {_one_line(exc)}"
                    job.path.mkdir(parents=True, exist_ok=True)
                    (job.path / ERROR_FILE).write_text(f"{line}\n\n{exc}\n")
                    record(RunResult(job.run_id, job.name, job.path, "failed", error=line))
                    continue
                _write_outputs(job.path, outputs, failed=result.status == "failed")
                record(dataclasses.replace(result, path=job.path))
    finally:
        for ref in pending:  # interrupted: do not leave the cluster training for nobody
            with contextlib.suppress(Exception):  # already finished or gone
                ray.cancel(ref, force=True)


def _inputs(job: _Job) -> dict[str, bytes]:
    """The run folder's files a task needs: all of them to resume or evaluate, none else."""
    if job.action not in ("resume", "evaluate") or not job.path.is_dir():
        return {}
    return {
        str(p.relative_to(job.path)): p.read_bytes()
        for p in sorted(job.path.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }


def _ray_execute(
    job: _Job, inputs: Mapping[str, bytes], threads: int
) -> tuple[RunResult, dict[str, bytes]]:
    """A Ray task: run ``job`` in a private folder and return its result and new files."""
    import tempfile

    import torch

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory(prefix="drmpc-ray-") as tmp:
        work = Path(tmp) / job.path.name
        for rel, data in inputs.items():
            (work / rel).parent.mkdir(parents=True, exist_ok=True)
            (work / rel).write_bytes(data)
        before = {p: p.stat().st_mtime_ns for p in work.rglob("*") if p.is_file()}
        result = _execute(dataclasses.replace(job, path=work))
        finished = (work / "final.pt").is_file()
        outputs = {
            str(p.relative_to(work)): p.read_bytes()
            for p in sorted(work.rglob("*"))
            if p.is_file()
            and before.get(p) != p.stat().st_mtime_ns
            # The checkpoint (replay buffer included: tens of MB) only matters to a run
            # that did not finish.
            and not (finished and p.name == CHECKPOINT_FILE)
        }
    return result, outputs
