"""Running study cases in worker processes, one per core, without losing a result to one bad case.

Each worker is started with ``spawn`` (not ``fork``: the parent may hold numba or zenoh
threads that a fork would copy mid-state), builds its own simulator, and loads the
numba-compiled code from the on-disk cache (``cache=True``), so compilation is paid once.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from cellctl.validation.study import CaseFn, CaseResult, StudyCase


def run_cases(
    cases: Sequence[StudyCase],
    case_fn: CaseFn | None = None,
    *,
    workers: int | None = None,
    on_done: Callable[[CaseResult], None] | None = None,
    client=None,
) -> list[CaseResult]:
    """Run every case, in parallel when ``workers > 1``; results in the order of ``cases``.

    Longest sweeps are submitted first, so the last worker to finish is not stuck
    with a 120 s ramp while the other idles. A case that raises becomes a
    ``CaseResult`` with ``failure`` set; the study goes on. ``client``: a Dask
    ``distributed.Client``; the cases then run on its cluster
    (:mod:`cellctl.validation.distributed`) and ``workers`` is not used.
    """
    from cellctl.validation.study import CaseResult, simulate_case

    case_fn = case_fn or simulate_case
    if client is not None:
        from cellctl.validation.distributed import run_cases_on_dask

        return run_cases_on_dask(client, cases, case_fn, on_done)
    workers = default_workers() if workers is None else max(1, int(workers))
    order = sorted(range(len(cases)), key=lambda i: -cases[i].sweep_s)
    results: list[CaseResult | None] = [None] * len(cases)
    if workers == 1 or len(cases) <= 1:
        for i in order:
            results[i] = _guarded(case_fn, cases[i])
            if on_done:
                on_done(results[i])
        return results  # type: ignore[return-value]
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
    try:
        futures = {pool.submit(_guarded, case_fn, cases[i]): i for i in order}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # worker died (BrokenProcessPool, pickling)
                results[i] = CaseResult(cases[i], failure=f"worker failed: {exc!r}")
            if on_done:
                on_done(results[i])
    except BaseException:  # Ctrl-C (KeyboardInterrupt), SystemExit: stop now
        _stop_now(pool)
        raise
    pool.shutdown(wait=True)
    return results  # type: ignore[return-value]


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it stops the workers itself),
    so a worker is not torn down mid-case with a traceback of its own."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_now(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the running cases now: ``shutdown(wait=True)``
    would wait for every running sweep (tens of seconds) before Ctrl-C took effect. The
    finished cases are already logged (``on_done``), so nothing done is lost."""
    processes = list(getattr(pool, "_processes", {}).values())  # no public handle on them
    # The pool's queue feeder thread may still be writing a task to a worker we are about
    # to terminate; it prints that write's EBADF/EPIPE as a traceback unless multiprocessing
    # believes it is exiting (the flag it sets itself at interpreter exit). We are.
    import multiprocessing.util

    multiprocessing.util._exiting = True
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=5.0)


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _guarded(case_fn: CaseFn, case: StudyCase) -> CaseResult:
    from cellctl.validation.study import CaseResult

    t0 = time.perf_counter()
    try:
        res = case_fn(case)
    except Exception as exc:  # one bad case must not lose the other results
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{os.path.basename(last.filename)}:{last.lineno}"
        return CaseResult(case, wall_s=time.perf_counter() - t0,
                          failure=f"{type(exc).__name__}: {exc} ({where})".replace("\n", " "))
    if not isinstance(res, CaseResult):
        raise TypeError(f"case function returned {type(res).__name__}, not CaseResult")
    if res.wall_s != res.wall_s:  # NaN: the case function did not time itself
        res.wall_s = time.perf_counter() - t0
    return res
