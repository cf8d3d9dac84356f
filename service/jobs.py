"""The job table: which requests wait for which task, and what to send when something happens.

A `JobTable` is the service's job logic and nothing else: no threads, no clock of its own, no
Zenoh, no I/O. Each operation takes the time it happens at (`now`, seconds on any monotonic
clock) where time matters, changes the table, and returns the effects to carry out as typed
values, in order:

- `StartTask` / `StopTask`: hand a task to the process pool, or stop it there;
- `Progress`: publish an event on `synth/jobs/<job>/progress` for the jobs named;
- `Reply` / `ReplyError`: answer one waiting request (its opaque `handle`, a Zenoh query in the
  server) with a payload or a `ServiceError`;
- `Drop`: finalise a request without an answer (its requester is gone).

The server holds one lock around each operation and carries out what it returns; the unit tests
(`tests/test_jobs.py`) call the operations with a fake clock and read the effects.

Vocabulary
----------
task
    One unit of work for a solver process: a solve or a verification of one digest. The table
    holds at most one task per `(action, digest)`: identical requests share it (coalescing).
waiter
    One request waiting for a task's result, with its job id, its reply handle and its
    deadline. A task has one or more waiters; when the last one leaves (deadline, cancel) the
    task is stopped, since nobody would receive its result.
job id
    Chosen by the client (or made up by the server) so that it can subscribe to progress before
    it asks, and cancel. A job id names one task at a time.

Rules (each a test in `tests/test_jobs.py`)
-------------------------------------------
- `submit` of a digest in flight joins its task (`source` "joined"); otherwise it queues a new
  task, unless `queue_limit` tasks already wait for a process, or `client_share` tasks that the
  same client started do: then `busy`, with the queue length (and the client's). Joins are
  never busy. A task counts against the client whose request created it.
- a job id already used by another task is `bad_request` (field `job`).
- `expire(now)` answers `deadline` to every waiter whose deadline (`now` at submit +
  `deadline_s`) is at or before `now`; a task left without waiters is stopped.
- `cancel(job, secret_sha256)` answers `cancelled` to that job's waiters, if the sha256 of the
  secret sent with the cancel equals the one sent with the request; otherwise nothing changes
  and the cancel is `forbidden` (a request sent without a secret cannot be cancelled by anyone).
  The task is stopped only if no other job waits for it. A job this table does not hold is not
  found (another worker may hold it).
- `abandon(job)`: the requester of that job is gone; its waiters are dropped without an answer
  and the task is stopped if nobody else waits for it.
- `finish` answers every waiter still waiting, once, and forgets the task; a result for a task
  already forgotten (stopped, drained) sends nothing.
"""
from __future__ import annotations

import dataclasses
import heapq
import hmac
import itertools
from collections.abc import Mapping
from typing import Any

from service.protocol import ErrorCode, ProgressStage, ReplyMeta, ServiceError, Source

SOLVE, VERIFY = "solve", "verify"
_RUNNING_STAGE = {SOLVE: ProgressStage.SOLVING, VERIFY: ProgressStage.VERIFYING}


# ----------------------------------------------------------------------------------------------
# what goes in
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Request:
    """A request for a task's result.

    Attributes
    ----------
    action : str
        `SOLVE` or `VERIFY`.
    digest : str
        The digest of the spec (solve) or of the stored artifact (verify).
    problem : str
        The problem name it was asked under (informational).
    job : str
        The request's job id.
    handle : object
        How to answer it (opaque to the table; the server's Zenoh query).
    reply_key : str
        The key expression to answer on.
    deadline_s : float
        Seconds from `now` at submit until the answer is `deadline`.
    args : mapping
        What the solver process needs for a new task (see `service.pool.Task`).
    client : str
        Who asks, for the per-client queue share ("" for a requester that names none).
    cancel_sha256 : str or None
        The sha256 of the request's cancel secret; None: nobody may cancel it.
    """
    action: str
    digest: str
    problem: str
    job: str
    handle: Any
    reply_key: str
    deadline_s: float
    args: Mapping = dataclasses.field(default_factory=dict)
    client: str = ""
    cancel_sha256: str | None = None


@dataclasses.dataclass(frozen=True)
class TaskDone:
    """A task's successful result: the payload to answer with, and the seconds it took."""
    payload: Any
    elapsed_s: float = 0.0


# ----------------------------------------------------------------------------------------------
# what comes out
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StartTask:
    task_id: str
    action: str
    args: Mapping
    client: str = ""       # whose request created it (the pool takes clients in turn)


@dataclasses.dataclass(frozen=True)
class StopTask:
    task_id: str


@dataclasses.dataclass(frozen=True)
class Progress:
    jobs: tuple[str, ...]
    stage: str
    done: int
    total: int


@dataclasses.dataclass(frozen=True)
class Reply:
    handle: Any
    key: str
    payload: Any
    meta: ReplyMeta


@dataclasses.dataclass(frozen=True)
class ReplyError:
    handle: Any
    error: ServiceError


@dataclasses.dataclass(frozen=True)
class Drop:
    handle: Any


Action = StartTask | StopTask | Progress | Reply | ReplyError | Drop


@dataclasses.dataclass(frozen=True)
class Cancellation:
    """What `JobTable.cancel` did.

    Attributes
    ----------
    found : bool
        Whether this table held the job (if not, the table is unchanged and nothing is sent).
    forbidden : bool
        The job is here but the secret was not its secret: the table is unchanged.
    state : str or None
        The task's state at the cancel: ``queued``, ``solving`` or ``verifying``.
    stop : StopTask or None
        The task to stop, when no other job waits for it.
    replies : tuple of ReplyError
        ``cancelled`` to each waiter of the job.
    """
    found: bool
    state: str | None = None
    stop: StopTask | None = None
    replies: tuple[ReplyError, ...] = ()
    forbidden: bool = False


# ----------------------------------------------------------------------------------------------
# the table
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(eq=False)
class _Waiter:
    job: str
    handle: Any
    reply_key: str
    deadline: float
    source: str
    cancel_sha256: str | None = None
    answered: bool = False


@dataclasses.dataclass(eq=False)
class _Task:
    task_id: str
    action: str
    digest: str
    problem: str
    waiters: list[_Waiter]
    client: str = ""
    state: str = ProgressStage.QUEUED

    def waiting_jobs(self) -> tuple[str, ...]:
        return tuple(sorted({w.job for w in self.waiters if not w.answered}))


class JobTable:
    """Tasks in flight and the requests waiting for them (module docstring).

    Parameters
    ----------
    queue_limit : int
        How many tasks may wait for a process; one more distinct task is `busy`.
    worker : str or None
        This worker's id, put in every reply's `ReplyMeta`.
    client_share : int or None
        How many queued tasks one client's requests may have created; None: no share (only
        `queue_limit`).
    """

    def __init__(self, queue_limit: int, worker: str | None = None, client_share: int | None = None):
        if queue_limit < 0:
            raise ValueError(f"queue_limit must be >= 0, got {queue_limit}")
        if client_share is not None and client_share < 1:
            raise ValueError(f"client_share must be >= 1, got {client_share}")
        self.queue_limit = queue_limit
        self.client_share = client_share
        self.worker = worker
        self._by_key: dict[tuple[str, str], _Task] = {}     # (action, digest) -> task
        self._by_id: dict[str, _Task] = {}                  # task id -> task
        self._by_job: dict[str, _Task] = {}                 # job id -> task
        self._deadlines: list[tuple[float, int, _Waiter, _Task]] = []
        self._sequence = itertools.count()
        self._task_ids = itertools.count(1)
        self.counters = {"joined": 0, "busy": 0, "deadline": 0, "cancelled": 0, "abandoned": 0,
                         "forbidden": 0}

    # -- reading -------------------------------------------------------------------------------
    def queue_length(self) -> int:
        """Tasks waiting for a process."""
        return sum(task.state == ProgressStage.QUEUED for task in self._by_id.values())

    def queued_by(self, client: str) -> int:
        """Tasks waiting for a process that this client's requests created."""
        return sum(task.state == ProgressStage.QUEUED and task.client == client for task in self._by_id.values())

    def running_count(self) -> int:
        """Tasks a process is running."""
        return sum(task.state != ProgressStage.QUEUED for task in self._by_id.values())

    def in_flight(self) -> int:
        """Tasks queued or running."""
        return len(self._by_id)

    def running_jobs(self) -> list[str]:
        """Job ids waiting for a running task."""
        return sorted(job for task in self._by_id.values() if task.state != ProgressStage.QUEUED
                      for job in task.waiting_jobs())

    def digest_of(self, task_id: str) -> str | None:
        """The digest a task works on (None if the table forgot the task)."""
        task = self._by_id.get(task_id)
        return task.digest if task is not None else None

    def next_deadline(self) -> float | None:
        """The earliest deadline of a waiter still waiting: when `expire` has work next."""
        while self._deadlines and self._deadlines[0][2].answered:
            heapq.heappop(self._deadlines)
        return self._deadlines[0][0] if self._deadlines else None

    # -- operations ----------------------------------------------------------------------------
    def submit(self, request: Request, now: float) -> list[Action]:
        """Join the task in flight for this digest, or queue a new one, or refuse.

        Returns `[Progress(queued), StartTask]` for a new task, `[Progress(joined or the task's
        stage)]` for a join, `[ReplyError(busy | bad_request)]` for a refusal.
        """
        task = self._by_key.get((request.action, request.digest))
        holder = self._by_job.get(request.job)
        if holder is not None and holder is not task:
            return [ReplyError(request.handle, ServiceError(
                ErrorCode.BAD_REQUEST, f"job: id {request.job!r} is already in use by another request",
                field="job"))]
        actions: list[Action]
        if task is not None:
            source = Source.JOINED
            self.counters["joined"] += 1
            stage = ProgressStage.JOINED if task.state == ProgressStage.QUEUED else task.state
            actions = [Progress((request.job,), stage, 0, 1)]
        else:
            queue_length = self.queue_length()
            if queue_length >= self.queue_limit:
                self.counters["busy"] += 1
                return [ReplyError(request.handle, ServiceError(
                    ErrorCode.BUSY, f"{queue_length} tasks are waiting for a worker process (limit "
                    f"{self.queue_limit}); retry later", queue_length=queue_length,
                    queue_limit=self.queue_limit))]
            if self.client_share is not None:
                own = self.queued_by(request.client)
                if own >= self.client_share:
                    self.counters["busy"] += 1
                    return [ReplyError(request.handle, ServiceError(
                        ErrorCode.BUSY, f"{own} tasks of this client are waiting for a worker process "
                        f"(its share of the queue is {self.client_share}); retry later",
                        queue_length=queue_length, queue_limit=self.queue_limit,
                        client_queue_length=own, client_share=self.client_share))]
            source = Source.SOLVED
            task = _Task(f"task-{next(self._task_ids)}", request.action, request.digest,
                         request.problem, [], request.client)
            self._by_key[(task.action, task.digest)] = task
            self._by_id[task.task_id] = task
            actions = [Progress((request.job,), ProgressStage.QUEUED, 0, 1),
                       StartTask(task.task_id, task.action, request.args, request.client)]
        waiter = _Waiter(request.job, request.handle, request.reply_key, now + request.deadline_s, source,
                         request.cancel_sha256)
        task.waiters.append(waiter)
        self._by_job[request.job] = task
        heapq.heappush(self._deadlines, (waiter.deadline, next(self._sequence), waiter, task))
        return actions

    def started(self, task_id: str) -> list[Action]:
        """A process took the task: its stage becomes `solving` or `verifying`."""
        task = self._by_id.get(task_id)
        if task is None:
            return []
        task.state = _RUNNING_STAGE[task.action]
        return [Progress(task.waiting_jobs(), task.state, 0, 1)]

    def progress(self, task_id: str, stage: str, done: int, total: int) -> list[Action]:
        """A stage reported by the kind, for every job waiting for the task."""
        task = self._by_id.get(task_id)
        if task is None:
            return []
        return [Progress(task.waiting_jobs(), stage, done, total)]

    def finish(self, task_id: str, result: TaskDone | ServiceError) -> list[Action]:
        """The task ended: answer each waiter still waiting, once, and forget the task.

        The caller keeps a successful result (store, publication) before it calls this, so a
        request for the same digest finds either this task or the stored result.
        """
        task = self._by_id.get(task_id)
        if task is None:
            return []
        self._forget(task)
        actions: list[Action] = []
        answered = [w for w in task.waiters if not w.answered]
        for w in answered:
            w.answered = True
            if isinstance(result, ServiceError):
                actions.append(ReplyError(w.handle, result))
            else:
                solve_s = result.elapsed_s if task.action == SOLVE else None
                actions.append(Reply(w.handle, w.reply_key, result.payload,
                                     ReplyMeta(w.job, self.worker, w.source, solve_s)))
        if answered:
            stage = ProgressStage.FAILED if isinstance(result, ServiceError) else ProgressStage.DONE
            actions.append(Progress(tuple(sorted({w.job for w in answered})), stage, 1, 1))
        return actions

    def cancel(self, job: str, secret_sha256: str | None) -> Cancellation:
        """Answer `cancelled` to a job's waiters if `secret_sha256` is theirs; stop the task if
        nobody else waits for it."""
        task = self._by_job.get(job)
        if task is None:
            return Cancellation(False)
        own = [w for w in task.waiters if w.job == job and not w.answered]
        if secret_sha256 is None or not own or not all(
                w.cancel_sha256 is not None and hmac.compare_digest(w.cancel_sha256, secret_sha256) for w in own):
            self.counters["forbidden"] += 1
            return Cancellation(True, task.state, forbidden=True)
        del self._by_job[job]
        replies = []
        for w in task.waiters:
            if w.job == job and not w.answered:
                w.answered = True
                replies.append(ReplyError(w.handle, ServiceError(
                    ErrorCode.CANCELLED, f"job {job} was cancelled", job=job)))
        self.counters["cancelled"] += len(replies)
        task.waiters = [w for w in task.waiters if not w.answered]
        stop = None
        if not task.waiters:
            self._forget(task)
            stop = StopTask(task.task_id)
        return Cancellation(True, task.state, stop, tuple(replies))

    def abandon(self, job: str) -> list[Action]:
        """The requester of `job` is gone: drop its waiters unanswered (`Drop`), and stop the
        task (`StopTask`) if nobody else waits for it."""
        task = self._by_job.pop(job, None)
        if task is None:
            return []
        actions: list[Action] = []
        for w in task.waiters:
            if w.job == job and not w.answered:
                w.answered = True
                actions.append(Drop(w.handle))
        self.counters["abandoned"] += len(actions)
        task.waiters = [w for w in task.waiters if not w.answered]
        if not task.waiters:
            self._forget(task)
            actions.append(StopTask(task.task_id))
        return actions

    def expire(self, now: float) -> list[Action]:
        """Answer `deadline` to every waiter whose deadline is at or before `now`; stop the
        tasks that nobody waits for any more."""
        actions: list[Action] = []
        while self._deadlines and self._deadlines[0][0] <= now:
            _, _, waiter, task = heapq.heappop(self._deadlines)
            if waiter.answered:
                continue
            waiter.answered = True
            self.counters["deadline"] += 1
            actions.append(ReplyError(waiter.handle, ServiceError(
                ErrorCode.DEADLINE, f"job {waiter.job} was not done within its deadline", job=waiter.job)))
            task.waiters = [w for w in task.waiters if w is not waiter]
            if self._by_job.get(waiter.job) is task and not any(w.job == waiter.job for w in task.waiters):
                del self._by_job[waiter.job]
            if not task.waiters and self._by_id.get(task.task_id) is task:
                self._forget(task)
                actions.append(StopTask(task.task_id))
        return actions

    def drain(self, error: ServiceError) -> list[Action]:
        """Answer every waiter with `error` and empty the table (the server is closing)."""
        actions: list[Action] = []
        for task in self._by_id.values():
            for w in task.waiters:
                if not w.answered:
                    w.answered = True
                    actions.append(ReplyError(w.handle, error))
        self._by_key.clear(), self._by_id.clear(), self._by_job.clear(), self._deadlines.clear()
        return actions

    def _forget(self, task: _Task) -> None:
        if self._by_key.get((task.action, task.digest)) is task:
            del self._by_key[(task.action, task.digest)]
        self._by_id.pop(task.task_id, None)
        for w in task.waiters:
            if self._by_job.get(w.job) is task:
                del self._by_job[w.job]
