"""A bounded pool of solver PROCESSES, one task at a time per process, each one killable.

Why not `concurrent.futures.ProcessPoolExecutor`: it cannot stop one running task (killing one
of its processes breaks the whole pool), and a runaway solve must be stoppable (deadline,
cancel). Why not threads: a CPU-bound solve in a thread raised the other queries' p99 latency
from 3 ms to 10 ms (measured with zenoh-python 1.10.2) and cannot be stopped at all.

Each slot owns one process and one duplex pipe, and one thread in the server that feeds the
process and reads everything it sends back. Killing a slot's process only breaks that slot's
pipe (a shared `multiprocessing.Queue` can be left locked by a writer killed mid-write), the
thread sees end-of-file, reports the task as cancelled or crashed, and starts a new process.

Bounds on each solver process (`ProcessLimits`): an address-space limit (`RLIMIT_AS`) set once
when it starts, a CPU-time budget per task (`RLIMIT_CPU`, its soft limit moved to the CPU time
used so far plus the budget before each task: the kernel sends SIGXCPU when a task overruns),
and a lower scheduling priority (`nice`), so that solves never starve the server's own threads
(which answer store hits) of a core. A process killed by a signal is reported with the signal's
name and, for SIGXCPU and the signals an allocation failure ends in, the limit that was hit.

Pending tasks are taken by client in turn (the client with the fewest tasks running, then the
oldest task): one client's many tasks cannot keep another's from the next free process.

Messages from a worker process:
    ("ready",)                                   after the imports, once
    ("progress", task_id, stage, done, total)    SolveOptions.progress of the kind
    ("done", task_id, text)                      artifact (solve) or report (verify) as JSON
    ("failed", task_id, error, detail, field)    the task raised; error is a service error code
"""
from __future__ import annotations

import collections
import dataclasses
import multiprocessing
import os
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from service.jobs import SOLVE, VERIFY
from service.protocol import ErrorCode


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of work, named by `task_id`. `args` for SOLVE: {"problem": key chunk, "payload":
    the request's bytes} (what the server received) or {"target": name or spec dict,
    "overrides": dict|None}; for VERIFY: {"artifact": artifact dict}. `client`: whose request
    created it (pending tasks are taken by client in turn)."""
    task_id: str
    action: str
    args: dict
    client: str = ""


@dataclasses.dataclass(frozen=True)
class ProcessLimits:
    """What one solver process may use.

    Attributes
    ----------
    memory_mib : int or None
        Address-space limit of the process (`RLIMIT_AS`), imports included; None: unlimited.
        An allocation beyond it fails: numpy raises MemoryError (reported as such), a native
        solver may abort (reported with its signal).
    cpu_s_per_task : float or None
        CPU seconds one task may use (all its threads together); None: unlimited.
    nice : int
        Added to the process's scheduling niceness (0: as the server).
    """
    memory_mib: int | None = 4096
    cpu_s_per_task: float | None = 3600.0
    nice: int = 10

    def __post_init__(self):
        if self.memory_mib is not None and self.memory_mib < 256:
            raise ValueError(f"memory_mib must be >= 256 (the imports alone need that), got {self.memory_mib}")
        if self.cpu_s_per_task is not None and self.cpu_s_per_task <= 0:
            raise ValueError(f"cpu_s_per_task must be > 0, got {self.cpu_s_per_task}")


def _apply_memory_limit(limits: ProcessLimits) -> None:
    if limits.memory_mib is not None:
        size = int(limits.memory_mib) << 20
        resource.setrlimit(resource.RLIMIT_AS, (size, size))
    if limits.nice:
        try:
            os.nice(limits.nice)
        except OSError:
            pass


def _cpu_used_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _set_cpu_budget(limits: ProcessLimits) -> None:
    """Move the CPU-time soft limit to what this process used so far plus one task's budget (the
    hard limit stays where it is, so the next task can move it again)."""
    if limits.cpu_s_per_task is None:
        return
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    soft = int(_cpu_used_s() + limits.cpu_s_per_task) + 1
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))


def describe_exit(exitcode: int | None, limits: ProcessLimits) -> str:
    """Why a solver process ended, for a person: the signal's name, and the limit it means."""
    if exitcode is None:
        return "the worker process died (its exit status could not be read)"
    if exitcode >= 0:
        return f"the worker process exited with code {exitcode}"
    number = -exitcode
    try:
        name = signal.Signals(number).name
    except ValueError:
        name = f"signal {number}"
    text = f"the worker process was killed by {name} (signal {number})"
    if number == signal.SIGXCPU and limits.cpu_s_per_task is not None:
        text += f": the task used its CPU-time limit of {limits.cpu_s_per_task:g} s"
    elif number in (signal.SIGABRT, signal.SIGSEGV, signal.SIGBUS) and limits.memory_mib is not None:
        text += f" (an allocation beyond the memory limit of {limits.memory_mib} MiB ends this way)"
    elif number == signal.SIGKILL:
        text += " (by someone other than this server: the kernel's out-of-memory killer, or a person)"
    return text


@dataclasses.dataclass(frozen=True)
class TaskOutcome:
    """What became of a task: `text` is set when ok; otherwise `error` names why (a
    `service.protocol.ErrorCode`: `bad_request`, `solve_failed`, `verify_failed`,
    `worker_crashed`, `cancelled`, `unavailable`)."""
    task_id: str
    action: str
    ok: bool
    text: str | None = None
    error: str | None = None
    detail: str | None = None
    field: str | None = None
    elapsed_s: float = 0.0
    signal: int | None = None     # the signal that killed the process (worker_crashed)


# ------------------------------------------------------------------------------------------
# The worker process
# ------------------------------------------------------------------------------------------
def _die_with_parent(parent_pid: int) -> None:
    """A worker must not outlive a SIGKILLed server (an orphan solve would eat a core).

    On Linux the kernel sends SIGKILL when the parent dies (prctl PR_SET_PDEATHSIG), which works
    even while a solver holds the GIL; elsewhere a thread polls the parent id every 0.5 s.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0:   # PR_SET_PDEATHSIG = 1
                if os.getppid() != parent_pid:   # the parent died before prctl took effect
                    os._exit(0)
                return
        except (OSError, AttributeError):
            pass
    threading.Thread(target=_poll_parent, args=(parent_pid,), daemon=True).start()


def name_process(name: bytes) -> None:
    """Set the process's name as `ps` and /proc/<pid>/comm show it (Linux; at most 15 bytes), so
    that solver and reader processes can be told apart from outside."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None).prctl(15, ctypes.c_char_p(name[:15]), 0, 0, 0)   # PR_SET_NAME = 15
        except (OSError, AttributeError):
            pass


def receive(conn):
    """The messages a worker or reader process gets, until the server closes the pipe or sends None."""
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        yield message


def _poll_parent(parent_pid: int) -> None:
    while True:
        time.sleep(0.5)
        if os.getppid() != parent_pid:
            os._exit(0)


def _worker_main(conn, parent_pid: int, limits: ProcessLimits = ProcessLimits()) -> None:
    """Loop of one worker process: receive a task, run it through the spine, send the result."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the server handles Ctrl-C and stops us
    name_process(b"synth-solver")
    _die_with_parent(parent_pid)
    _apply_memory_limit(limits)
    import json

    from synth.backends import SolveOptions
    from problems.catalog import names, resolve
    from service.protocol import RequestLimits, ServiceError, read_solve_body, target_and_overrides
    unbounded = RequestLimits(max_payload_bytes=1 << 40)   # the server checked the size
    from synth.errors import SpecError
    from synth.pipeline import solve
    from verify import verify_artifact
    try:   # warm the modelling layer so the first solve does not pay for the imports
        import cvxpy  # noqa: F401
    except ImportError:
        pass
    conn.send(("ready",))
    for task_id, action, args in receive(conn):

        def progress(stage: str, done: int, total: int, _task_id=task_id) -> None:
            conn.send(("progress", _task_id, str(stage), int(done), int(total)))

        _set_cpu_budget(limits)
        try:
            if action == SOLVE:
                if "payload" in args:   # the request's bytes, as the server received them
                    body = read_solve_body(args["problem"], args["payload"], unbounded, names())
                    target, overrides = target_and_overrides(args["problem"], body)
                else:
                    target, overrides = args["target"], args.get("overrides")
                problem, raw = resolve(target, overrides)
                artifact = solve(raw, SolveOptions(progress=progress), problem=problem, allow_local_files=False)
                conn.send(("done", task_id, artifact.to_json() + "\n"))
            elif action == VERIFY:
                report = verify_artifact(args["artifact"])
                conn.send(("done", task_id, json.dumps(report.to_dict(), indent=2, allow_nan=False)))
            else:
                conn.send(("failed", task_id, ErrorCode.BAD_REQUEST.value, f"unknown action {action!r}",
                           "action"))
        except SpecError as exc:
            conn.send(("failed", task_id, ErrorCode.BAD_REQUEST.value, str(exc), exc.field))
        except ServiceError as exc:
            conn.send(("failed", task_id, exc.error, exc.detail, exc.extra.get("field")))
        except MemoryError:
            error = ErrorCode.SOLVE_FAILED if action == SOLVE else ErrorCode.VERIFY_FAILED
            limit = f"the memory limit of {limits.memory_mib} MiB" if limits.memory_mib else "the memory available"
            conn.send(("failed", task_id, error.value, f"MemoryError: the {action} needed more than {limit}", None))
        except Exception as exc:  # a bug or a solver crash: report it, keep the process
            detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:2000]
            error = ErrorCode.SOLVE_FAILED if action == SOLVE else ErrorCode.VERIFY_FAILED
            conn.send(("failed", task_id, error.value, detail, None))


# ------------------------------------------------------------------------------------------
# The pool, in the server process
# ------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Slot:
    index: int
    process: Any = None
    conn: Any = None
    task: Task | None = None
    started_at: float = 0.0
    kill_reason: str | None = None   # set by cancel(): the death of the process was ours
    thread: threading.Thread | None = None


class WorkerPool:
    """`workers` solver processes fed from one FIFO of pending tasks.

    `on_progress(task_id, stage, done, total)` and `on_outcome(TaskOutcome)` are called on the slot
    threads (never on a Zenoh callback thread); `on_start(task)` when a task is handed to a
    process. The pool never rejects: the server decides when the queue is full.
    """

    def __init__(self, workers: int, *, on_outcome: Callable[[TaskOutcome], None],
                 on_progress: Callable[[str, str, int, int], None] | None = None,
                 on_start: Callable[[Task], None] | None = None, ready_timeout_s: float = 120.0,
                 limits: ProcessLimits = ProcessLimits()):
        if workers < 1:
            raise ValueError("workers must be >= 1")
        self.workers = workers
        self.limits = limits
        self._on_outcome = on_outcome
        self._on_progress = on_progress or (lambda *a: None)
        self._on_start = on_start or (lambda task: None)
        self._context = multiprocessing.get_context("spawn")   # never fork a process running zenoh
        self._pending: collections.deque[Task] = collections.deque()
        self._condition = threading.Condition()
        self._stopping = False
        self._slots = [_Slot(i) for i in range(workers)]
        self._ready = threading.Semaphore(0)
        self._ready_timeout_s = ready_timeout_s
        self.processes_started = 0
        self.stopped = {"pending": 0, "running": 0}   # what cancel() stopped, by the task's state

    # -- life cycle ----------------------------------------------------------------------------
    def start(self, wait_ready: bool = True) -> None:
        for slot in self._slots:
            slot.thread = threading.Thread(target=self._run_slot, args=(slot,), daemon=True,
                                           name=f"synth-pool-slot-{slot.index}")
            slot.thread.start()
        if wait_ready:
            deadline = time.monotonic() + self._ready_timeout_s
            for _ in self._slots:
                if not self._ready.acquire(timeout=max(0.0, deadline - time.monotonic())):
                    raise RuntimeError(f"worker processes not ready after {self._ready_timeout_s} s")

    def close(self, timeout_s: float = 5.0) -> list[Task]:
        """Stop every process; returns the tasks that never ran (the caller answers them)."""
        with self._condition:
            self._stopping = True
            never_ran = list(self._pending)
            self._pending.clear()
            self._condition.notify_all()
        for slot in self._slots:
            if slot.task is not None:
                self._kill(slot, ErrorCode.UNAVAILABLE.value)
        deadline = time.monotonic() + timeout_s
        for slot in self._slots:
            if slot.thread is not None:
                slot.thread.join(max(0.1, deadline - time.monotonic()))
            self._stop_process(slot)
        return never_ran

    # -- work ----------------------------------------------------------------------------------
    def submit(self, task: Task) -> None:
        with self._condition:
            if self._stopping:
                raise RuntimeError("pool is closed")
            self._pending.append(task)
            self._condition.notify()

    def queue_length(self) -> int:
        """Tasks waiting for a free process (the running ones are not counted)."""
        return len(self._pending)

    def running(self) -> list[str]:
        return [slot.task.task_id for slot in self._slots if slot.task is not None]

    def cancel(self, task_id: str) -> str | None:
        """Stop a task: 'pending' (removed from the queue), 'running' (its process killed) or None."""
        with self._condition:
            for task in self._pending:
                if task.task_id == task_id:
                    self._pending.remove(task)
                    self.stopped["pending"] += 1
                    return "pending"
            for slot in self._slots:
                if slot.task is not None and slot.task.task_id == task_id:
                    self._kill(slot, ErrorCode.CANCELLED.value)
                    self.stopped["running"] += 1
                    return "running"
        return None

    # -- internals -----------------------------------------------------------------------------
    def _spawn(self, slot: _Slot) -> bool:
        parent_conn, child_conn = self._context.Pipe(duplex=True)
        process = self._context.Process(target=_worker_main, args=(child_conn, os.getpid(), self.limits),
                                        name=f"synth-worker-{slot.index}", daemon=True)
        process.start()
        child_conn.close()   # so that the death of the child reads as end-of-file here
        self.processes_started += 1
        slot.process, slot.conn, slot.kill_reason = process, parent_conn, None
        try:
            if parent_conn.poll(self._ready_timeout_s) and parent_conn.recv() == ("ready",):
                return True
        except (EOFError, OSError):
            pass
        print(f"synth serve: worker process {slot.index} failed to start", file=sys.stderr)
        self._stop_process(slot)
        return False

    def _stop_process(self, slot: _Slot) -> None:
        process, conn = slot.process, slot.conn
        slot.process = slot.conn = None
        if conn is not None:
            try:
                conn.send(None)
            except (OSError, ValueError):
                pass
            conn.close()
        if process is not None:
            process.join(1.0)
            if process.is_alive():
                process.kill()
                process.join(1.0)

    def _kill(self, slot: _Slot, reason: str) -> None:
        slot.kill_reason = reason
        if slot.process is not None and slot.process.is_alive():
            slot.process.kill()

    def _next_task(self, slot: _Slot) -> Task | None:
        with self._condition:
            while not self._pending and not self._stopping:
                self._condition.wait()
            if self._stopping:
                return None
            task = self._fair_next()
            self._pending.remove(task)
            slot.task, slot.started_at = task, time.monotonic()
            return task

    def _fair_next(self) -> Task:
        """The oldest pending task of the client with the fewest tasks running (lock held)."""
        running = collections.Counter(s.task.client for s in self._slots if s.task is not None)
        return min(enumerate(self._pending), key=lambda item: (running[item[1].client], item[0]))[1]

    def _run_slot(self, slot: _Slot) -> None:
        first = True
        while not self._stopping:
            if slot.process is not None and (slot.kill_reason is not None or not slot.process.is_alive()):
                self._stop_process(slot)   # killed just after its last task ended: start afresh
            if slot.process is None:
                if not self._spawn(slot):
                    time.sleep(1.0)   # a broken environment: retry, do not spin
                    continue
                if first:
                    self._ready.release()
                    first = False
            task = self._next_task(slot)
            if task is None:
                return
            self._on_start(task)
            outcome = self._run_task(slot, task)
            with self._condition:
                slot.task = None
            self._on_outcome(outcome)

    def _run_task(self, slot: _Slot, task: Task) -> TaskOutcome:
        start = time.monotonic()
        try:
            slot.conn.send((task.task_id, task.action, task.args))
            while True:
                message = slot.conn.recv()
                if message[0] == "progress":
                    self._on_progress(*message[1:])
                elif message[0] == "done":
                    return TaskOutcome(task.task_id, task.action, True, text=message[2],
                                       elapsed_s=time.monotonic() - start)
                elif message[0] == "failed":
                    _, _, error, detail, field = message
                    return TaskOutcome(task.task_id, task.action, False, error=error, detail=detail,
                                       field=field, elapsed_s=time.monotonic() - start)
        except (EOFError, OSError, BrokenPipeError):
            reason = slot.kill_reason
            exitcode = None
            if slot.process is not None:
                slot.process.join(5.0)   # end-of-file comes before the exit status can be read
                exitcode = slot.process.exitcode
            self._stop_process(slot)   # the slot thread spawns a fresh process next round
            if reason is not None:
                return TaskOutcome(task.task_id, task.action, False, error=reason,
                                   detail=f"the {task.action} was stopped", elapsed_s=time.monotonic() - start)
            return TaskOutcome(task.task_id, task.action, False, error=ErrorCode.WORKER_CRASHED.value,
                               detail=describe_exit(exitcode, self.limits), elapsed_s=time.monotonic() - start,
                               signal=-exitcode if exitcode is not None and exitcode < 0 else None)
