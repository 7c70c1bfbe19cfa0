"""The variants of a sweep as Dask tasks: one task per variant, run in a worker process.

Contract:
* `run_variant` (in a worker) runs one variant's scenario file with cosim.runner.run_scenario
  into its results directory, as `cosim run` would, and returns its outcome (status, error,
  wall time, summary); it never raises: a refused or failing variant is an outcome;
* a variant past the sweep's timeout, or every running variant once the sweep is asked to
  stop (`Sweep.stop`, a distributed.Event), ends at its next base step with what it
  computed, written as an incomplete run (its status: timeout / interrupted); an FMU call
  that never returns is not interrupted (the master only stops between steps);
* `execute` submits the variants, collects their outcomes as they come, reports progress
  and returns the outcomes by variant id; a task whose worker died (KilledWorker, after
  Dask's retries) is `lost`, one cancelled before it started `not run`.
pythonfmu FMUs run inside the interpreter that loads them, so workers are processes (one
thread each), never threads of the client.
"""
from __future__ import annotations

import signal
import threading
import time
import uuid
from pathlib import Path

from ..signals import StopFlag

TOPIC = "cosim-sweep"          # the workers' events: a variant started
POLL_S = 0.2                   # s: the client's watch interval (outcomes, progress)
WATCH_S = 1.0                  # s: each task's (its timeout, the sweep's stop: one scheduler request)


class TaskStop(StopFlag):
    """What stops a variant in its worker: its timeout or the sweep's stop event."""

    def __init__(self) -> None:
        super().__init__()
        self.reason = ""

    def set(self, reason: str, signum: int) -> None:
        if not self.signum:
            self.reason, self.signum = reason, signum

    @property
    def name(self) -> str:
        return self.reason or super().name


def _watch(flag: TaskStop, done: threading.Event, timeout: float | None, ev) -> None:
    start = time.monotonic()
    while not done.wait(WATCH_S):
        if timeout is not None and time.monotonic() - start > timeout:
            flag.set(f"timeout after {timeout:g} s", signal.SIGALRM)
        try:
            if ev is not None and ev.is_set():
                flag.set("the sweep was stopped", signal.SIGINT)
        except Exception:       # the scheduler is gone: the run goes on to its end
            ev = None


def run_variant(file: str, out: str, timeout: float | None, event_name: str | None, plots: bool,
                sweep: str = "") -> dict:
    """In a worker: run the variant's scenario `file` into `out` (see the module's contract)."""
    from ..config import ScenarioError
    from ..observers import SpooledResult
    from ..results_dir import FallbackWritten
    from ..runner import run_scenario
    t0, started, cpu0 = time.perf_counter(), time.time(), time.thread_time()
    worker = ""
    try:
        from distributed import get_worker
        w = get_worker()
        worker = w.address
        w.log_event(TOPIC, {"sweep": sweep, "file": file, "start": started})
    except Exception:           # not in a worker (a direct call)
        pass
    flag, finished = TaskStop(), threading.Event()
    ev = None
    if event_name:
        try:                    # the worker's client is found from the task's thread only
            from distributed import Event, get_client
            ev = Event(event_name, client=get_client())
        except Exception:       # not in a worker (a direct call): only the timeout stops it
            ev = None
    watcher = threading.Thread(target=_watch, args=(flag, finished, timeout, ev), daemon=True)
    watcher.start()
    summary, status, error = None, "error", ""
    scenario_error = None
    try:
        summary, result = run_scenario(Path(file), Path(out), force=True, plots=plots, stop=flag)
        if isinstance(result, SpooledResult):
            result.close()
        if summary["complete"]:
            status = "done"
        else:
            status = ("timeout" if flag.signum == signal.SIGALRM else "interrupted") if flag else "failed"
            error = (summary.get("error") or {}).get("message", "stopped early")
    except ScenarioError as e:   # refused at initialisation: the client names the sweep's key
        error = str(e)
        scenario_error = (e.file, e.key, e.message)
    except FallbackWritten as e:
        error = str(e)
    except Exception as e:      # a bug or an unforeseen failure: this variant's row, not the sweep's end
        error = f"{type(e).__name__}: {e}"
    finally:
        finished.set()
        watcher.join()
    return {"status": status, "error": error, "scenario_error": scenario_error, "wall_time_s": time.perf_counter() - t0,
            "cpu_time_s": time.thread_time() - cpu0, "summary": summary,
            "worker": worker, "started": started, "ended": time.time()}


class Sweep:
    """One execution of variants on a Dask client."""

    def __init__(self, client, name: str):
        from distributed import Event
        self.client = client
        self.tag = f"{name}-{uuid.uuid4().hex[:8]}"
        self.event_name = f"cosim-sweep-stop-{self.tag}"
        self.event = Event(self.event_name, client=client)
        self.started: dict[str, float] = {}         # variant file -> wall-clock start (workers' events)
        client.subscribe_topic(TOPIC, self._on_event)

    def _on_event(self, event) -> None:
        _, msg = event
        if isinstance(msg, dict) and msg.get("sweep") == self.tag:
            self.started[msg["file"]] = msg["start"]

    def execute(self, jobs: list[tuple[str, str, str]], timeout: float | None, plots: bool, stop=None,
                on_outcome=None, on_tick=None, grace: float = 120.0) -> dict[str, dict]:
        """Run `jobs` (variant id, scenario file, results dir); outcomes by id. `stop`: a flag
        (truthy once set) that asks every running variant to end and the rest not to start;
        `on_outcome(id, outcome)` as each comes; `on_tick(done, running, failed)` every poll."""
        from distributed import CancelledError
        from distributed.scheduler import KilledWorker
        futures = {}
        for vid, file, out in jobs:
            f = self.client.submit(run_variant, file, out, timeout, self.event_name, plots, self.tag,
                                   key=f"cosim-sweep-{self.tag}-{vid}", pure=False)
            futures[f] = (vid, file)
        outcomes: dict[str, dict] = {}
        failed, stopping_since = 0, None
        pending = dict(futures)
        while pending:
            for f in [f for f in pending if f.done()]:
                vid, _ = pending.pop(f)
                try:
                    o = f.result()
                except KilledWorker as e:
                    o = {"status": "lost", "error": f"its worker died ({e})", "wall_time_s": None, "summary": None}
                except CancelledError:
                    o = {"status": "not run", "error": "the sweep was stopped before it started",
                         "wall_time_s": None, "summary": None}
                except Exception as e:
                    o = {"status": "lost", "error": f"{type(e).__name__}: {e}", "wall_time_s": None,
                         "summary": None}
                failed += o["status"] != "done"
                outcomes[vid] = o
                if on_outcome:
                    on_outcome(vid, o)
            if stop and stopping_since is None:
                stopping_since = time.monotonic()
                self.event.set()
                queued = [f for f, (_, file) in pending.items() if file not in self.started]
                self.client.cancel(queued)
            if stopping_since is not None and time.monotonic() - stopping_since > grace:
                for vid, _ in pending.values():
                    outcomes[vid] = {"status": "lost", "error": f"no answer {grace:g} s after the stop",
                                     "wall_time_s": None, "summary": None}
                    if on_outcome:
                        on_outcome(vid, outcomes[vid])
                self.client.cancel(list(pending))
                break
            if on_tick:
                running = sum(1 for f, (_, file) in pending.items() if file in self.started)
                on_tick(len(outcomes), running, failed)
            if pending:
                time.sleep(POLL_S)
        if on_tick:
            on_tick(len(outcomes), 0, failed)
        return outcomes

    def close(self) -> None:
        try:
            self.client.unsubscribe_topic(TOPIC)
        except Exception:
            pass
