"""Executors: local worker processes or a Dask cluster, both running :func:`worker.run_task`.

Both take the same task dicts and yield the same record dicts as runs finish (in completion
order); the sweep writes nothing but what the task function writes, so the summary does not
depend on the executor.

- :class:`LocalExecutor`: a ``ProcessPoolExecutor`` with the *spawn* start method (no forked
  copies of Dr.Jit/LLVM state), one run per worker at a time, thread counts pinned in the
  initializer; ``max_runs_per_worker`` restarts the workers after that many runs each. A
  worker that dies (killed, out of memory) breaks the pool: it is restarted, the runs that were
  in flight are run again one at a time, and the one that kills its worker alone is recorded
  as failed.
- :class:`DaskExecutor`: ``--dask local`` starts a ``LocalCluster`` of worker processes
  (one thread each, memory limit per worker); ``--dask tcp://host:8786`` connects to a running
  scheduler, whose workers must see the sweep folder at the same path (a shared file system).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Iterable, Iterator

from ..geometry import InputError
from .storage import write_failure
from .worker import init_local_worker, probe, run_task


def default_threads(workers: int) -> int:
    """Threads per worker when not given: the cores shared out, at least one."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _crash_record(task: dict, why: str) -> dict:
    write_failure(task["run_dir"], error=why, traceback=why + "\n", scenario=task["scenario"],
                  wall_s=None, where="(worker lost)")
    return dict(run_id=task["run_id"], status="failed", error=why, wall_s=None,
                worker=None, skipped=False)


class LocalExecutor:
    """``workers`` local processes (spawn), ``threads`` compute threads each."""

    def __init__(self, workers: int, *, threads: int | None = None,
                 max_runs_per_worker: int | None = None):
        if workers < 1:
            raise InputError("--workers", f"{workers} workers", "give 1 or more")
        self.workers = int(workers)
        self.threads = threads if threads is not None else default_threads(self.workers)
        self.max_runs_per_worker = max_runs_per_worker
        self._pool = None

    def describe(self) -> str:
        return f"{self.workers} local worker process(es) x {self.threads} thread(s)"

    def _new_pool(self):
        import multiprocessing as mp  # noqa: PLC0415
        from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415

        # Not max_tasks_per_child: it can deadlock on Python 3.11-3.13 (cpython gh-115634);
        # map_unordered recycles the whole pool instead.
        self._submitted = 0
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=init_local_worker,
                                   initargs=(self.threads, os.getpid()))

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[tuple[dict, dict]]:
        """Yield ``(task, record)`` as runs finish; at most ``workers`` runs in flight.

        A dying worker breaks the whole pool, so every run in flight is a suspect: suspects are
        run again one at a time, and one that kills its worker while running alone is recorded
        as failed (the innocent ones just finish).
        """
        from concurrent.futures import FIRST_COMPLETED, wait  # noqa: PLC0415
        from concurrent.futures.process import BrokenProcessPool  # noqa: PLC0415

        todo = list(tasks)[::-1]  # a stack: pop() takes the next run
        suspects: set[str] = set()
        inflight: dict = {}
        self._pool = self._new_pool()
        budget = (self.max_runs_per_worker * self.workers if self.max_runs_per_worker
                  else None)
        while todo or inflight:
            if budget is not None and self._submitted >= budget and not inflight:
                self._pool.shutdown(wait=True)  # fresh processes: bounds memory growth
                self._pool = self._new_pool()
            while todo and len(inflight) < self.workers and (budget is None
                                                              or self._submitted < budget):
                alone = todo[-1]["run_id"] in suspects
                if (alone and inflight) or any(t["run_id"] in suspects
                                               for t in inflight.values()):
                    break
                t = todo.pop()
                inflight[self._pool.submit(run_task, t)] = t
                self._submitted += 1
                if alone:
                    break
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            broken = False
            for f in done:
                t = inflight.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool:
                    broken = True
                    inflight[f] = t  # handled below with the other runs in flight
                    continue
                except Exception as exc:  # noqa: BLE001 -- e.g. the failure record itself failed
                    rec = _crash_record(t, f"{type(exc).__name__}: {exc}".splitlines()[0][:500])
                suspects.discard(t["run_id"])
                yield t, rec
            if broken:
                victims = list(inflight.values())
                inflight.clear()
                self._pool.shutdown(wait=True, cancel_futures=True)
                for t in victims:
                    if t["run_id"] in suspects:  # it ran alone: it killed its worker
                        suspects.discard(t["run_id"])
                        yield t, _crash_record(
                            t, "the worker process died while running this alone (killed by "
                               "a signal or out of memory)")
                    else:
                        suspects.add(t["run_id"])
                        todo.append(t)
                self._pool = self._new_pool()
        self._pool.shutdown(wait=True)
        self._pool = None

    def abort(self) -> None:
        """Stop now (Ctrl-C): cancel queued runs and end the workers (their runs leave only
        temporary folders, removed on the next start)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())  # no public handle
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)

    def close(self) -> None:
        self.abort()


class DaskExecutor:
    """Runs on a Dask cluster: ``address="local"`` starts a ``LocalCluster``."""

    def __init__(self, address: str, sweep_dir: Path, *, workers: int | None = None,
                 threads: int | None = None, memory_limit: str | None = None,
                 connect_timeout_s: float = 10.0):
        try:
            from distributed import Client, LocalCluster  # noqa: PLC0415
        except ImportError:  # pragma: no cover - a dependency of isac-sim
            raise InputError("--dask", "dask.distributed is not installed",
                             "pip install 'dask[distributed]'") from None
        self.address = address
        self.cluster = None
        if address == "local":
            n = workers or max(1, os.cpu_count() or 1)
            self.threads = threads if threads is not None else default_threads(n)
            env = {v: str(self.threads) for v in
                   ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
            import logging  # noqa: PLC0415

            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR,
                                        memory_limit=memory_limit or "auto", env=env)
            self.client = Client(self.cluster)
        else:
            if not address.startswith(("tcp://", "tls://", "ucx://", "inproc://", "ws://",
                                       "wss://")) and ":" not in address:
                raise InputError("--dask", f"{address!r} is not a scheduler address",
                                 "give tcp://HOST:8786, or local")
            self.threads = threads if threads is not None else 1
            try:
                self.client = Client(address, timeout=f"{connect_timeout_s}s")
            except (OSError, TimeoutError) as exc:
                raise InputError("--dask", f"no Dask scheduler answers at {address} "
                                 f"({type(exc).__name__})",
                                 f"start one with `dask scheduler` and workers with "
                                 f"`dask worker {address}`, check host/port/firewall, "
                                 "or use --dask local") from None
            try:
                self.client.wait_for_workers(1, timeout=connect_timeout_s)
            except (OSError, TimeoutError):
                self.close()
                raise InputError("--dask", f"the scheduler at {address} has no workers",
                                 f"start some: `dask worker {address} --nworkers N "
                                 "--nthreads 1`") from None
        self._check_workers(Path(sweep_dir))
        self._futures: list = []

    def _check_workers(self, sweep_dir: Path) -> None:
        token = uuid.uuid4().hex
        sweep_dir.mkdir(parents=True, exist_ok=True)
        f = sweep_dir / ".dask-probe"
        f.write_text(token + "\n")
        try:
            info = self.client.run(probe, str(sweep_dir.resolve()), token)
        except Exception as exc:  # noqa: BLE001 -- e.g. isac_sim not importable there
            self.close()
            raise InputError("--dask", f"Dask workers could not run isac-sim "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})",
                             "install the same isac-sim environment on every worker") from None
        finally:
            f.unlink(missing_ok=True)
        blind = [f"{w} ({i['host']})" for w, i in info.items() if not i["sees_folder"]]
        if blind:
            self.close()
            raise InputError("--out", f"{sweep_dir.resolve()} is not visible on Dask worker(s) "
                             + ", ".join(blind[:3]),
                             "put the sweep folder on a file system every worker mounts at the "
                             "same path (e.g. NFS), and pass that path as --out")
        self.num_workers = len(info)

    def describe(self) -> str:
        where = "LocalCluster" if self.cluster is not None else self.address
        return f"Dask ({where}, {self.num_workers} worker(s) x {self.threads} thread(s))"

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[tuple[dict, dict]]:
        from distributed import as_completed  # noqa: PLC0415

        tasks = [dict(t, threads=self.threads) for t in tasks]
        tag = uuid.uuid4().hex[:8]
        futs = {}
        for t in tasks:
            f = self.client.submit(run_task, t, key=f"isac-sim-run-{t['run_id']}-{tag}",
                                   pure=False)
            futs[f] = t
        self._futures = list(futs)
        for f in as_completed(list(futs)):
            t = futs[f]
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 -- KilledWorker, lost connection, ...
                rec = _crash_record(t, f"Dask could not run this: {type(exc).__name__}: {exc}"
                                       .splitlines()[0][:500])
            yield t, rec

    def abort(self) -> None:
        if self._futures:
            try:
                self.client.cancel(self._futures)
            except Exception:  # noqa: BLE001 -- best effort on the way out
                pass
            self._futures = []

    def close(self) -> None:
        self.abort()
        try:
            self.client.close()
        except Exception:  # noqa: BLE001
            pass
        if self.cluster is not None:
            try:
                self.cluster.close()
            except Exception:  # noqa: BLE001
                pass
            self.cluster = None
