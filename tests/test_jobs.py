"""The service's job logic, `service.jobs.JobTable`, with a fake clock: coalescing, the queue
limit and the per-client share, deadlines, cancel of a pending and of a running task (only with
the job's secret), a requester that left, finish, drain. No sockets, no threads, no sleeps: each
test reads the effects the table returns."""
from __future__ import annotations

import pytest

from service.jobs import (SOLVE, VERIFY, Drop, JobTable, Progress, Reply, ReplyError, Request, StartTask,
                          StopTask, TaskDone)
from service.protocol import ErrorCode, ReplyMeta, ServiceError

WORKER = "w1"


class Clock:
    """A fake monotonic clock: time moves only when the test says so."""

    def __init__(self, now: float = 1000.0):
        self.now = now

    def advance(self, seconds: float) -> float:
        self.now += seconds
        return self.now


def secret_of(job: str) -> str:
    return f"sha256-of-the-secret-of-{job}"


def request(job: str, digest: str = "d1", *, deadline_s: float = 60.0, action: str = SOLVE,
            client: str = "", secret: str | None = "default") -> Request:
    """A request whose reply handle is its own job id (the table never looks inside); its
    cancel secret's sha256 is `secret_of(job)` unless given (None: sent without a secret)."""
    return Request(action, digest, "p", job, handle=f"query-{job}", reply_key=f"synth/solve/p#{job}",
                   deadline_s=deadline_s, args={"target": "p", "overrides": {"digest": digest}},
                   client=client, cancel_sha256=secret_of(job) if secret == "default" else secret)


def of_type(actions, kind):
    return [a for a in actions if isinstance(a, kind)]


def errors_of(actions) -> dict[str, str]:
    """handle -> error code of every error reply."""
    return {a.handle: a.error.error for a in of_type(actions, ReplyError)}


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def table():
    return JobTable(queue_limit=2, worker=WORKER)


# -- submit and coalescing -------------------------------------------------------------------------
def test_a_new_digest_is_queued_and_started(table, clock):
    actions = table.submit(request("j1"), clock.now)
    assert actions == [Progress(("j1",), "queued", 0, 1),
                       StartTask("task-1", SOLVE, {"target": "p", "overrides": {"digest": "d1"}})]
    assert table.queue_length() == 1 and table.in_flight() == 1 and table.digest_of("task-1") == "d1"


def test_identical_digests_share_one_task_and_each_gets_one_reply(table, clock):
    table.submit(request("j1"), clock.now)
    joined = table.submit(request("j2"), clock.now)
    assert joined == [Progress(("j2",), "joined", 0, 1)]            # no second StartTask
    assert table.started("task-1") == [Progress(("j1", "j2"), "solving", 0, 1)]
    late = table.submit(request("j3"), clock.now)
    assert late == [Progress(("j3",), "solving", 0, 1)]             # joins a running task at its stage
    assert table.counters["joined"] == 2 and table.in_flight() == 1
    actions = table.finish("task-1", TaskDone(b"artifact", elapsed_s=2.5))
    replies = of_type(actions, Reply)
    assert [(r.handle, r.payload) for r in replies] == [(f"query-{j}", b"artifact") for j in ("j1", "j2", "j3")]
    assert [r.meta for r in replies] == [ReplyMeta("j1", WORKER, "solved", 2.5),
                                         ReplyMeta("j2", WORKER, "joined", 2.5),
                                         ReplyMeta("j3", WORKER, "joined", 2.5)]
    assert actions[-1] == Progress(("j1", "j2", "j3"), "done", 1, 1)
    assert table.in_flight() == 0
    # the table forgot the task: a second finish (or one for a task it never had) sends nothing
    assert table.finish("task-1", TaskDone(b"artifact")) == []
    assert table.finish("task-99", TaskDone(b"x")) == []


def test_solve_and_verify_of_one_digest_are_different_tasks(table, clock):
    table.submit(request("j1"), clock.now)
    actions = table.submit(request("j2", action=VERIFY), clock.now)
    assert of_type(actions, StartTask) == [StartTask("task-2", VERIFY, request("j2").args)]
    table.started("task-2")
    done = table.finish("task-2", TaskDone(b"report", elapsed_s=1.0))
    assert of_type(done, Reply)[0].meta == ReplyMeta("j2", WORKER, "solved", None)   # no solve_s on a verify


def test_a_failed_task_answers_every_waiter_with_its_error(table, clock):
    table.submit(request("j1"), clock.now)
    table.submit(request("j2"), clock.now)
    error = ServiceError(ErrorCode.SOLVE_FAILED, "the solver raised")
    actions = table.finish("task-1", error)
    assert of_type(actions, ReplyError) == [ReplyError("query-j1", error), ReplyError("query-j2", error)]
    assert actions[-1] == Progress(("j1", "j2"), "failed", 1, 1)


def test_a_job_id_names_one_task(table, clock):
    table.submit(request("j1", "d1"), clock.now)
    (refused,) = table.submit(request("j1", "d2"), clock.now)
    assert refused.error.error == ErrorCode.BAD_REQUEST and refused.error.extra == {"field": "job"}
    assert table.in_flight() == 1
    # the same id asking for the same digest again is a join, not a conflict
    assert table.submit(request("j1", "d1"), clock.now) == [Progress(("j1",), "joined", 0, 1)]


# -- the queue limit ---------------------------------------------------------------------------------
def test_a_full_queue_is_busy_but_joins_are_not(table, clock):
    table.submit(request("j1", "d1"), clock.now)
    table.submit(request("j2", "d2"), clock.now)
    (busy,) = table.submit(request("j3", "d3"), clock.now)
    assert busy.handle == "query-j3" and busy.error.error == ErrorCode.BUSY
    assert busy.error.extra == {"queue_length": 2, "queue_limit": 2}
    assert table.counters["busy"] == 1 and table.in_flight() == 2
    assert table.submit(request("j4", "d1"), clock.now) == [Progress(("j4",), "joined", 0, 1)]
    # a running task no longer counts against the queue: there is room again
    table.started("task-1")
    assert table.queue_length() == 1
    assert of_type(table.submit(request("j5", "d3"), clock.now), StartTask)


def test_queue_limit_zero_takes_nothing_new():
    assert errors_of(JobTable(0).submit(request("j1"), 0.0)) == {"query-j1": ErrorCode.BUSY}


# -- deadlines ---------------------------------------------------------------------------------------
def test_deadline_answers_the_waiter_and_stops_a_queued_task(table, clock):
    table.submit(request("j1", deadline_s=1.5), clock.now)
    assert table.next_deadline() == clock.now + 1.5
    assert table.expire(clock.advance(1.4)) == []                 # not yet
    actions = table.expire(clock.advance(0.1))                    # exactly at the deadline
    assert errors_of(actions) == {"query-j1": ErrorCode.DEADLINE}
    assert of_type(actions, ReplyError)[0].error.extra == {"job": "j1"}
    assert of_type(actions, StopTask) == [StopTask("task-1")]
    assert table.in_flight() == 0 and table.next_deadline() is None and table.counters["deadline"] == 1
    # its late result is dropped, and the digest can be asked again
    assert table.finish("task-1", TaskDone(b"late")) == []
    assert of_type(table.submit(request("j2"), clock.now), StartTask) == [StartTask("task-2", SOLVE, request("j2").args)]


def test_deadline_of_a_running_task_stops_it(table, clock):
    table.submit(request("j1", deadline_s=2.0), clock.now)
    table.started("task-1")
    actions = table.expire(clock.advance(5.0))
    assert errors_of(actions) == {"query-j1": ErrorCode.DEADLINE} and of_type(actions, StopTask) == [StopTask("task-1")]


def test_a_task_goes_on_while_one_waiter_is_left(table, clock):
    table.submit(request("short", deadline_s=1.0), clock.now)
    table.submit(request("long", deadline_s=100.0), clock.now)
    table.started("task-1")
    actions = table.expire(clock.advance(2.0))
    assert errors_of(actions) == {"query-short": ErrorCode.DEADLINE} and not of_type(actions, StopTask)
    assert table.next_deadline() == clock.now - 2.0 + 100.0
    assert table.progress("task-1", "minimise gamma", 0, 2) == [Progress(("long",), "minimise gamma", 0, 2)]
    (reply, done) = table.finish("task-1", TaskDone(b"a"))
    assert reply.handle == "query-long" and done == Progress(("long",), "done", 1, 1)
    # the expired job id is free again
    assert of_type(table.submit(request("short", "d9"), clock.now), StartTask)


def test_expire_answers_each_waiter_once_in_deadline_order(table, clock):
    table.submit(request("a", "d1", deadline_s=3.0), clock.now)
    table.submit(request("b", "d2", deadline_s=1.0), clock.now)
    actions = table.expire(clock.advance(10.0))
    assert [a.handle for a in of_type(actions, ReplyError)] == ["query-b", "query-a"]
    assert table.expire(clock.advance(10.0)) == []


def test_an_answered_waiter_never_expires(table, clock):
    table.submit(request("j1", deadline_s=1.0), clock.now)
    table.finish("task-1", TaskDone(b"a"))
    assert table.next_deadline() is None
    assert table.expire(clock.advance(5.0)) == []


# -- cancel ------------------------------------------------------------------------------------------
def test_cancel_of_a_pending_task_removes_it(table, clock):
    table.submit(request("j1"), clock.now)
    cancellation = table.cancel("j1", secret_of("j1"))
    assert cancellation.found and cancellation.state == "queued"
    assert cancellation.stop == StopTask("task-1")
    assert errors_of(cancellation.replies) == {"query-j1": ErrorCode.CANCELLED}
    assert cancellation.replies[0].error.extra == {"job": "j1"}
    assert table.in_flight() == 0 and table.queue_length() == 0 and table.counters["cancelled"] == 1
    assert table.expire(clock.advance(1e6)) == []              # its deadline went with it


def test_cancel_of_a_running_task_stops_it(table, clock):
    table.submit(request("j1"), clock.now)
    table.started("task-1")
    cancellation = table.cancel("j1", secret_of("j1"))
    assert cancellation.state == "solving" and cancellation.stop == StopTask("task-1")
    assert table.running_jobs() == [] and table.finish("task-1", ServiceError("cancelled", "killed")) == []


def test_cancel_of_one_job_leaves_a_shared_task_running(table, clock):
    table.submit(request("j1"), clock.now)
    table.submit(request("j2"), clock.now)
    table.started("task-1")
    cancellation = table.cancel("j1", secret_of("j1"))
    assert cancellation.stop is None and errors_of(cancellation.replies) == {"query-j1": ErrorCode.CANCELLED}
    assert table.running_jobs() == ["j2"]
    assert [r.handle for r in of_type(table.finish("task-1", TaskDone(b"a")), Reply)] == ["query-j2"]


def test_cancel_of_an_unknown_job_changes_nothing(table, clock):
    table.submit(request("j1"), clock.now)
    assert not table.cancel("nobody", secret_of("nobody")).found
    assert table.in_flight() == 1


# -- drain, progress of forgotten tasks ---------------------------------------------------------------
def test_drain_answers_everyone_once_and_empties_the_table(table, clock):
    table.submit(request("j1", "d1"), clock.now)
    table.submit(request("j2", "d1"), clock.now)
    table.submit(request("j3", "d2"), clock.now)
    closing = ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down")
    assert sorted(a.handle for a in table.drain(closing)) == ["query-j1", "query-j2", "query-j3"]
    assert table.in_flight() == 0 and table.next_deadline() is None and table.drain(closing) == []
    assert table.started("task-1") == [] and table.progress("task-1", "x", 0, 1) == []


def test_a_negative_queue_limit_is_refused():
    with pytest.raises(ValueError):
        JobTable(-1)


# -- cancel needs the job's secret ------------------------------------------------------------------
def test_a_cancel_without_the_jobs_secret_is_forbidden_and_changes_nothing(table, clock):
    table.submit(request("j1"), clock.now)
    for secret in (None, secret_of("j2"), "", secret_of("j1")[:-1]):
        cancellation = table.cancel("j1", secret)
        assert cancellation.found and cancellation.forbidden
        assert cancellation.stop is None and cancellation.replies == ()
    assert table.in_flight() == 1 and table.counters["forbidden"] == 4 and table.counters["cancelled"] == 0
    assert [r.handle for r in of_type(table.finish("task-1", TaskDone(b"a")), Reply)] == ["query-j1"]


def test_a_request_sent_without_a_secret_cannot_be_cancelled(table, clock):
    table.submit(request("j1", secret=None), clock.now)
    assert table.cancel("j1", None).forbidden and table.cancel("j1", secret_of("j1")).forbidden
    assert table.in_flight() == 1


def test_a_job_id_shared_by_two_requesters_needs_both_secrets(table, clock):
    """Two requests under one job id (same digest) with different secrets: neither secret alone
    cancels the other's request."""
    table.submit(request("j1"), clock.now)
    table.submit(request("j1", secret="sha256-of-someone-else"), clock.now)
    assert table.cancel("j1", secret_of("j1")).forbidden
    assert table.in_flight() == 1


# -- a requester that left ------------------------------------------------------------------------------
def test_an_abandoned_request_is_dropped_and_its_task_stopped(table, clock):
    table.submit(request("j1"), clock.now)
    table.started("task-1")
    actions = table.abandon("j1")
    assert actions == [Drop("query-j1"), StopTask("task-1")]
    assert table.in_flight() == 0 and table.counters["abandoned"] == 1
    assert table.finish("task-1", ServiceError("cancelled", "killed")) == []
    assert table.expire(clock.advance(1e6)) == []


def test_an_abandoned_request_leaves_a_task_someone_joined(table, clock):
    table.submit(request("j1"), clock.now)
    table.submit(request("j2"), clock.now)
    assert table.abandon("j1") == [Drop("query-j1")]
    assert table.in_flight() == 1
    assert [r.handle for r in of_type(table.finish("task-1", TaskDone(b"a")), Reply)] == ["query-j2"]
    assert table.abandon("nobody") == []


# -- the per-client share of the queue -------------------------------------------------------------------
def test_one_client_cannot_fill_the_queue():
    table = JobTable(queue_limit=8, worker=WORKER, client_share=3)
    for i in range(3):
        assert of_type(table.submit(request(f"f{i}", f"d{i}", client="flood"), 0.0), StartTask)
    refused = table.submit(request("f3", "d3", client="flood"), 0.0)
    assert errors_of(refused) == {"query-f3": ErrorCode.BUSY}
    assert refused[0].error.extra["client_queue_length"] == 3 and refused[0].error.extra["client_share"] == 3
    # another client still gets a place, and the flooder may still join a task in flight
    started = table.submit(request("h1", "dh", client="honest"), 0.0)
    assert [a.client for a in of_type(started, StartTask)] == ["honest"]
    assert not errors_of(table.submit(request("f4", "d0", client="flood"), 0.0))
    # a started task frees a place of its client's share
    table.started("task-1")
    assert of_type(table.submit(request("f5", "d5", client="flood"), 0.0), StartTask)
    assert table.queued_by("flood") == 3 and table.queued_by("honest") == 1


def test_a_joined_task_counts_for_the_client_that_started_it():
    table = JobTable(queue_limit=8, worker=WORKER, client_share=1)
    table.submit(request("a1", "d1", client="a"), 0.0)
    table.submit(request("b1", "d1", client="b"), 0.0)   # joins a's task
    assert table.queued_by("a") == 1 and table.queued_by("b") == 0
    assert of_type(table.submit(request("b2", "d2", client="b"), 0.0), StartTask)
