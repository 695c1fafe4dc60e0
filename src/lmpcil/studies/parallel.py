"""Independent tasks in this process, in local worker processes or on Ray: the one executor of
sweeps and reproductions.

``Executor(workers=1)`` runs the calls one after another in this process and never imports Ray.
More workers start a local Ray instance with that many CPUs when Ray is installed (the
``sweep`` extra), else a pool of that many local worker processes (the standard library's,
started fresh, not forked); ``address`` connects to a running Ray cluster
(``ray start --head``). Every call is one task on one CPU with one torch intra-op thread (the
tensors are tiny: more threads only add overhead). If a local Ray instance fails to start, the
executor says so and runs in process; a cluster address without Ray installed is an error that
names the ``sweep`` extra.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from .._io import one_thread
from ..errors import InvalidInputError, LmpcilError

Call = tuple[Callable[..., Any], tuple, dict]


@dataclass
class TaskFailure:
    """A call that raised (or whose worker died): its error text."""

    error: str


def ray_available() -> bool:
    """Whether Ray can be imported (the ``sweep`` extra)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def default_workers() -> int:
    """The machine's cores (Ray's local instance if installed, else local processes)."""
    return os.cpu_count() or 1


def ray_session(workers: int, address: str | None):
    """``(ray, started)``: Ray initialised for ``workers`` local CPUs or the cluster at
    ``address``; ``started`` is True when this call started it (and should shut it down)."""
    try:
        import ray
    except ImportError as exc:
        raise InvalidInputError(
            "more than one worker or --address needs Ray: pip install 'lmpcil[sweep]' "
            "(or run with --workers 1, in this process)"
        ) from exc
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=workers, **kwargs)
    return ray, started


def _call(fn: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    with one_thread():  # in process, the caller's thread count comes back after the call
        return fn(*args, **kwargs)


class Executor:
    """Run independent calls in process or on Ray (see the module docstring).

    Use as a context manager (a Ray instance it started is shut down on exit).
    """

    def __init__(self, workers: int = 1, address: str | None = None, name: str = "lmpcil"):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InvalidInputError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers, self.address = workers, address
        self.backend = "in-process"
        self._ray, self._started = None, False
        self._pool: Any = None
        if workers > 1 and not address and not ray_available():
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context("spawn")
            )
            self.backend = f"processes (local, {workers})"
        elif workers > 1 or address:
            try:
                self._ray, self._started = ray_session(workers, address)
                self.backend = f"ray ({address or f'local, {workers} CPUs'})"
            except InvalidInputError:
                raise
            except Exception as exc:  # noqa: BLE001 - Ray's daemons did not start
                if address:
                    raise LmpcilError(
                        f"could not connect to the Ray cluster at {address}: {exc}"
                    ) from exc
                print(
                    f"{name}: Ray did not start ({type(exc).__name__}: {exc}); "
                    "running in this process instead"
                )
                self.backend = "in-process (Ray failed to start)"

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut down the Ray instance or the worker processes this executor started."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._started and self._ray is not None:
            self._ray.shutdown()
        self._started = False

    def map(
        self,
        calls: Sequence[Call],
        capture: bool = False,
        on_result: Callable[[int, Any], None] | None = None,
    ) -> list:
        """Results of ``calls`` (``(fn, args, kwargs)``) in their order.

        ``capture``: a call that raises gives a :class:`TaskFailure` instead of raising.
        ``on_result(i, result)`` is called as each finishes (in completion order).
        """
        results: list[Any] = [None] * len(calls)
        if self._pool is not None:
            return self._map_pool(calls, capture, on_result, results)
        if self._ray is None:
            for i, (fn, args, kwargs) in enumerate(calls):
                try:
                    results[i] = _call(fn, args, kwargs)
                except Exception as exc:  # noqa: BLE001
                    if not capture:
                        raise
                    results[i] = TaskFailure(f"{type(exc).__name__}: {exc}"[:500])
                if on_result is not None:
                    on_result(i, results[i])
            return results
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        pending = {remote.remote(fn, args, kwargs): i for i, (fn, args, kwargs) in enumerate(calls)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    results[i] = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a raising call or a killed worker
                    cause = getattr(exc, "cause", None) or exc
                    if not capture:
                        for other in pending:
                            ray.cancel(other, force=True)
                        if isinstance(cause, LmpcilError):
                            raise cause from exc
                        raise
                    results[i] = TaskFailure(f"{type(cause).__name__}: {cause}"[:500])
                if on_result is not None:
                    on_result(i, results[i])
        return results

    def _map_pool(self, calls, capture, on_result, results) -> list:
        from concurrent.futures import as_completed

        futures = {
            self._pool.submit(_call, fn, args, kwargs): i
            for i, (fn, args, kwargs) in enumerate(calls)
        }
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # noqa: BLE001 - a raising call or a dead worker
                if not capture:
                    for other in futures:
                        other.cancel()
                    raise
                results[i] = TaskFailure(f"{type(exc).__name__}: {exc}"[:500])
            if on_result is not None:
                on_result(i, results[i])
        return results


__all__ = ["Executor", "TaskFailure", "default_workers", "ray_available", "ray_session"]
