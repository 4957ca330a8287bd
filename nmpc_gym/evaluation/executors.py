"""Where the episodes of a run execute: in this process, in a local process pool, or on a Ray cluster.

An executor takes ``(key, job)`` items and a picklable function ``fn(job)`` and yields ``(key, outcome)``
as results arrive (in any order), where the outcome is ``fn(job)`` or a ``Lost`` when the worker running
it died (killed, out of memory, node lost) even after one retry. The runner writes each outcome as it
arrives, so a killed driver loses nothing that was reported, and knows nothing of the executor's kind.
Ray is imported only inside ``RayExecutor``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_all_start_methods, get_context
from typing import Any

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Lost:
    """A job without a result: its worker died twice (the first loss is retried), or the executor could not
    run it or return its result."""

    message: str


class InlineExecutor:
    """Runs the jobs one after another in this process."""

    def map(self, fn: Callable[[Any], Any], items: Iterable[tuple[str, Any]]) -> Iterator[tuple[str, Any]]:
        for key, job in items:
            yield key, fn(job)


class LocalPoolExecutor:
    """A local process pool (fork where available: workers start with the compiled kernels loaded).

    At most ``workers`` jobs are in flight, so a worker that dies takes down only the jobs running beside
    it. Each of those is retried once, alone in a fresh pool: an innocent neighbour then finishes, and a job
    that kills its worker again is reported as ``Lost``.
    """

    def __init__(self, workers: int) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers

    def _pool(self) -> ProcessPoolExecutor:
        method = "fork" if "fork" in get_all_start_methods() else "spawn"
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context(method))

    def map(self, fn: Callable[[Any], Any], items: Iterable[tuple[str, Any]]) -> Iterator[tuple[str, Any]]:
        queue: deque[tuple[str, Any]] = deque(items)
        retry: deque[tuple[str, Any]] = deque()
        inflight: dict[Any, tuple[str, Any]] = {}
        pool = self._pool()
        try:
            while queue or retry or inflight:
                if retry and not inflight:  # a retry runs alone
                    key, job = retry.popleft()
                    try:
                        yield key, pool.submit(fn, job).result()
                    except BrokenProcessPool as exc:
                        yield key, Lost(f"worker process died twice ({exc})")
                        pool.shutdown(wait=True)
                        pool = self._pool()
                    continue
                broken = False
                while queue and not retry and len(inflight) < self.workers:
                    key, job = queue[0]
                    try:
                        inflight[pool.submit(fn, job)] = (key, job)
                    except BrokenProcessPool:  # a worker died since the last wait: the job was not started
                        broken = True
                        break
                    queue.popleft()
                if not broken:
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for fut in done:
                        key, job = inflight.pop(fut)
                        error = fut.exception()
                        if isinstance(error, BrokenProcessPool):
                            retry.append((key, job))
                            broken = True
                        elif error is not None:  # e.g. a result that cannot be pickled: that job fails alone
                            yield key, Lost(f"{type(error).__name__}: {error}")
                        else:
                            yield key, fut.result()
                if broken:  # the pool is unusable: every job still in flight died with it
                    wait(inflight)  # the pool marks them all broken
                    for fut, (key, job) in inflight.items():
                        if fut.exception() is None:
                            yield key, fut.result()
                        else:
                            retry.append((key, job))
                    inflight.clear()
                    pool.shutdown(wait=True)
                    pool = self._pool()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks, one per episode, on an existing cluster (``address``) or a local one started here.

    Each task asks for one CPU; a task whose worker dies is retried once by Ray (``max_retries=1``) and
    then reported as ``Lost``. Results are collected with ``ray.wait`` as they finish.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError as exc:
            raise ImportError('the Ray executor needs ray: pip install "nmpc_gym[ray]"') from exc
        self.ray = ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": num_cpus}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)

    def map(self, fn: Callable[[Any], Any], items: Iterable[tuple[str, Any]]) -> Iterator[tuple[str, Any]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=1)(_call)
        fn_ref = ray.put(fn)  # shipped to the object store once, not with every task
        refs = {remote.remote(fn_ref, job): key for key, job in items}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                key = refs.pop(ref)
                try:
                    yield key, ray.get(ref)
                except (
                    ray.exceptions.WorkerCrashedError,
                    ray.exceptions.NodeDiedError,
                    ray.exceptions.OutOfMemoryError,
                    ray.exceptions.TaskCancelledError,
                ) as exc:
                    yield key, Lost(f"Ray worker lost twice: {type(exc).__name__}: {str(exc)[:300]}")


def _call(fn: Callable[[Any], Any], job: Any) -> Any:
    return fn(job)


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None) -> Any:
    """``"local"``: this process (workers = 1) or a process pool; ``"ray"``: Ray (``address`` or a local
    cluster with ``workers`` CPUs)."""
    if kind == "local":
        return InlineExecutor() if workers == 1 else LocalPoolExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, num_cpus=None if address else workers)
    raise ValueError(f"unknown executor {kind!r}; valid: {list(EXECUTORS)}")
