"""Running study cases on a Dask distributed cluster (``cellctl validate --scheduler ADDRESS``).

Each case is one task (``_guarded`` of :mod:`cellctl.validation.parallel`, so a case that
raises becomes a ``CaseResult`` with ``failure`` set, exactly as in the process pool).
Longest sweeps get the highest priority, as the pool submits them first. A worker that is
lost mid-case (killed, out of memory, its machine gone) does not lose the case: the
scheduler re-runs every task the worker held on another worker (up to Dask's
``distributed.scheduler.allowed-failures`` times, default 3; beyond that the case is
reported failed with the reason, and ``--resume`` runs it again). Results come back to
this process as they finish, so ``cases.jsonl`` is written here as before.

The workers must import the same cellctl (and the case function's module): start them
from the same installation, one thread per worker process (the simulator's control loop
holds the GIL), e.g. ``dask worker tcp://HOST:8786 --nworkers 4 --nthreads 1``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from distributed import Client

    from cellctl.validation.study import CaseFn, CaseResult, StudyCase

#: how long to wait for the scheduler before giving up [s]
CONNECT_TIMEOUT_S = 10.0


@contextmanager
def dask_client(address: str) -> Iterator["Client"]:
    """A Dask client connected to the scheduler at ``address`` (``tcp://host:port``).

    Raises
    ------
    cellctl.errors.UserError
        When the scheduler cannot be reached (one line, exit 2).
    """
    from distributed import Client

    from cellctl.errors import UserError

    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S:g}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise UserError(f"--scheduler: cannot reach a Dask scheduler at {address!r}: "
                        f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    try:
        yield client
    finally:
        client.close()


def worker_count(client: "Client") -> int:
    """Worker processes the scheduler knows of now (at least 1, for the report)."""
    return max(1, len(client.scheduler_info().get("workers", {})))


def run_cases_on_dask(
    client: "Client",
    cases: Sequence["StudyCase"],
    case_fn: "CaseFn",
    on_done: Callable[["CaseResult"], None] | None = None,
) -> list["CaseResult"]:
    """Run every case as a task on ``client``'s cluster; results in the order of ``cases``.

    Ctrl-C (or any error here) cancels the cases not yet finished and re-raises, as the
    process pool does.
    """
    import uuid

    from distributed import as_completed

    from cellctl.validation.parallel import _guarded
    from cellctl.validation.study import CaseResult

    run = uuid.uuid4().hex[:8]  # task keys unique per call: never a stale result of another study
    futures = {client.submit(_guarded, case_fn, c, key=f"cellctl-case-{run}-{i}",
                             priority=int(c.sweep_s), pure=False): i for i, c in enumerate(cases)}
    results: list[CaseResult | None] = [None] * len(cases)
    try:
        for fut in as_completed(list(futures), loop=client.loop):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # KilledWorker after too many lost workers, unpicklable
                results[i] = CaseResult(cases[i], failure=f"worker failed: {type(exc).__name__}: "
                                                          f"{exc}".replace("\n", " "))
            if on_done:
                on_done(results[i])
    except BaseException:
        client.cancel(list(futures))
        raise
    return results  # type: ignore[return-value]
