"""`SynthServer`: one synthesis worker on a Zenoh network.

By default its session is an embedded router listening on `tcp/127.0.0.1:7447` (loopback only);
with `--connect` it joins an existing network as a client of the routers named there.

The server is wiring. Each Zenoh callback checks what costs nothing (key, payload size,
attachment) and hands the request to the bounded, fair `service.intake.FairIntake` pool, whose
threads parse it (`service.protocol`), ask the `service.jobs.JobTable` what to do, and carry out
the effects it returns: hand a task to the `service.pool.WorkerPool`, stop one, publish progress,
answer queries. Results are kept in the `service.store.ArtifactStore` and served from an
in-memory index. The job logic (coalescing, queue limit and client share, deadlines, cancel with
its secret, requesters that left) is all in the table; docs/service.md describes the whole and
docs/security.md what the server trusts and what it does not.

Threads and the one lock
------------------------
Each callback entity runs on its own Zenoh thread, one call at a time (measured with
zenoh-python 1.10.2), so a callback only does bounded, quick work: a stored get is answered from
the index; a solve or verify query is checked for size and handed to the intake pool, whose
threads parse it, look it up and hand it to the table; the query object is kept in the table and
answered later by a slot thread of the pool when its task ends, or by the deadline thread. `self._lock` guards the table: every table operation runs under it,
and so do the effects on the pool and the progress publications it returns (so that a task is in
the pool exactly while the table holds it, and `queued` is published before `solving`). Query
replies are sent after the lock is released.

A result is stored, indexed and published *before* `JobTable.finish` detaches its waiters, and a
request looks at the store under the lock before `JobTable.submit`: a request arriving in between
finds either the task in flight or the stored artifact, never neither (which would start a
second solve of the same digest).
"""
from __future__ import annotations

import collections
import contextlib
import hashlib
import json
import signal
import sys
import threading
import time
from typing import Any

from synth.artifact import Artifact
from synth.errors import SpecError, SynthError

from service import jobs, keys, protocol
from service.config import DEFAULT_LISTEN, ServeOptions, listen_warnings, zenoh_config, zenoh_error_text
from service.intake import INTERNAL, FairIntake
from service.jobs import SOLVE, VERIFY, JobTable
from service.pool import Task, TaskOutcome, WorkerPool
from service.readers import SpecReaders
from service.protocol import ErrorCode, ReplyMeta, ServiceError, Source
from service.signing import ARTIFACT, REPORT, Signer, TrustedKeys
from service.store import ArtifactStore, StoredArtifact

# re-exported: where `ServeOptions` and `zenoh_config` were defined before they got a module
__all__ = ["SynthServer", "ServeError", "ServeOptions", "serve_forever", "zenoh_config", "DEFAULT_LISTEN"]


class ServeError(SynthError):
    """The server cannot run (its Zenoh session cannot open, its processes cannot start)."""


class Served:
    """What a reply carries: the payload (ZBytes or bytes) and this worker's signature of it."""
    __slots__ = ("payload", "signature")

    def __init__(self, payload, signature: dict | None):
        self.payload, self.signature = payload, signature


class _ControllerIndex:
    """Zenoh-ready copies of the stored artifacts, built once per artifact: per key the
    (KeyExpr, ZBytes payload, ZBytes attachment with this worker's signature or None, signature).

    Replaced as a whole on insert (copy-on-write), so the controllers callback reads it
    without a lock.
    """

    def __init__(self, exact: dict[str, tuple[Any, Any, Any, dict | None]] | None = None):
        self.exact = exact or {}

    def with_entry(self, entry: StoredArtifact, signer: Signer | None) -> "_ControllerIndex":
        import zenoh
        signature = signer.sign(ARTIFACT, entry.payload) if signer is not None else None
        attachment = protocol.signature_attachment(signature)
        return _ControllerIndex({**self.exact, entry.key: (
            zenoh.KeyExpr(entry.key), zenoh.ZBytes(entry.payload),
            zenoh.ZBytes(attachment) if attachment is not None else None, signature)})


class _DigestCache:
    """sha256(problem, request payload) -> the spec's digest, for the last `size` requests: a
    request seen before is answered from the store without reading its JSON or its spec again."""

    def __init__(self, size: int = 4096):
        self.size = size
        self._items: collections.OrderedDict[bytes, str] = collections.OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def key(problem: str, payload) -> bytes:
        return hashlib.sha256(problem.encode() + b"\x00" + bytes(payload)).digest()

    def get(self, key: bytes) -> str | None:
        with self._lock:
            digest = self._items.get(key)
            if digest is not None:
                self._items.move_to_end(key)
            return digest

    def put(self, key: bytes, digest: str) -> None:
        with self._lock:
            self._items[key] = digest
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)


class SynthServer:
    """One synthesis worker on a Zenoh network. Use as a context manager, or start()/close().

    Parameters
    ----------
    options : ServeOptions
        Endpoints, store, solver processes, every resource bound, TLS, access control and keys.
    """

    def __init__(self, options: ServeOptions):
        self.options = options
        self.store: ArtifactStore | None = None
        self.pool: WorkerPool | None = None
        self.intake: FairIntake | None = None
        self.readers: SpecReaders | None = None
        self.session = None
        self.zid: str | None = None
        self.signer = Signer.from_file(options.signing_key) if options.signing_key else None
        self.trusted = TrustedKeys.from_files(options.trusted_keys) if options.trusted_keys else None
        self._entities: list[Any] = []
        self._token = None
        self._index = _ControllerIndex()
        self._index_lock = threading.Lock()
        self._live: frozenset[str] = frozenset()
        self._lock = threading.Condition()
        self._table = JobTable(options.queue_limit, client_share=options.client_share)
        self._digests = _DigestCache()
        self._gone: collections.OrderedDict[str, None] = collections.OrderedDict()  # jobs whose requester left
        self._closing = False
        self._deadline_thread: threading.Thread | None = None
        self._counter_lock = threading.Lock()
        self._counters = {"solved": 0, "store_hits": 0, "errors": 0, "published": 0, "forwarded": 0,
                          "rejected": 0, "refused": 0, "requester_checks": 0}

    # ------------------------------------------------------------------------------------------
    # life cycle
    # ------------------------------------------------------------------------------------------
    def __enter__(self) -> "SynthServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> "SynthServer":
        import zenoh

        _import_kinds()   # imports never happen on a callback or intake thread later
        self.store = ArtifactStore(self.options.store_dir)
        config = zenoh_config(self.options.listen, self.options.connect, self.options.zenoh_config_file,
                              tls=self.options.tls, authorised_workers=self.options.authorised_workers)
        try:
            self.session = zenoh.open(config)   # first: a taken port fails before any process starts
        except zenoh.ZError as exc:
            raise ServeError(f"cannot open the Zenoh session: {zenoh_error_text(exc)}") from None
        self.pool = WorkerPool(self.options.workers, on_outcome=self._on_outcome,
                               on_progress=self._on_progress, on_start=self._on_start,
                               limits=self.options.process_limits)
        try:
            self.zid = str(self.session.zid())
            self._table.worker = self.zid
            self.pool.start(wait_ready=True)
            self.readers = SpecReaders(self.options.intake_threads, self.options.limits)
            self.intake = FairIntake(self.options.intake_threads, self.options.intake_pending,
                                     4 * self.options.intake_pending)
            self._json = zenoh.Encoding.APPLICATION_JSON
            index = _ControllerIndex()
            for entry in self.store.entries():
                index = index.with_entry(entry, self.signer)
            self._index = index
            self._deadline_thread = threading.Thread(target=self._watch_deadlines, daemon=True,
                                                     name="synth-deadlines")
            self._deadline_thread.start()
            declare = self.session.declare_queryable
            # complete=True on the solve keys: any worker answers any solve fully, so behind one
            # router a query with Zenoh's default target (BEST_MATCHING) reaches one of them;
            # across routers it may reach several, and the owner rule (_on_solve) keeps it to
            # one solve (docs/service.md).
            self._entities += [
                declare(keys.CONTROLLERS_ALL, self._on_controllers, complete=True),
                declare(keys.SOLVE_ALL, self._on_solve_shared, complete=True),
                declare(keys.worker_solve_all(self.zid), self._on_solve_addressed, complete=True),
                declare(keys.VERIFY_ALL, self._on_verify),
                declare(keys.JOBS_CANCEL_ALL, self._on_cancel),
                declare(keys.worker_status_key(self.zid), self._on_status, complete=True),
            ]
            # The live workers, for choosing the owner of a shared-key solve (docs/service.md).
            self._entities.append(self.session.liveliness().declare_subscriber(
                keys.WORKERS_ALL, self._on_liveliness, history=True))
            # Requesters that wait hold synth/requests/<job>; when it goes, so does their request.
            self._entities.append(self.session.liveliness().declare_subscriber(
                keys.REQUESTS_ALL, self._on_requester))
            # Announced last: a worker is live once it can answer.
            self._token = self.session.liveliness().declare_token(keys.worker_token_key(self.zid))
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Stop answering, answer every waiter `unavailable`, stop the processes, close Zenoh."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
            self._lock.notify_all()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:
                pass
        self._entities.clear()
        if self.intake is not None:
            self.intake.close()   # work that never ran answers `unavailable` (its cancel)
        if self.readers is not None:
            self.readers.close()
        if self.pool is not None:
            self.pool.close()   # running tasks end as `unavailable` through _on_outcome
        with self._lock:
            replies = self._table.drain(ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down"))
        self._send(replies)
        if self._deadline_thread is not None:
            self._deadline_thread.join(2.0)
        if self.session is not None:
            self.session.close()
            self.session = None

    # ------------------------------------------------------------------------------------------
    # carrying out the table's effects
    # ------------------------------------------------------------------------------------------
    def _apply(self, actions: list[jobs.Action]) -> list[jobs.Reply | jobs.ReplyError | jobs.Drop]:
        """Carry out the pool and progress effects (lock held); return the replies to send."""
        replies = []
        for action in actions:
            if isinstance(action, jobs.StartTask):
                self.pool.submit(Task(action.task_id, action.action, dict(action.args), action.client))
            elif isinstance(action, jobs.StopTask):
                self.pool.cancel(action.task_id)
            elif isinstance(action, jobs.Progress):
                self._publish_progress(action)
            else:
                replies.append(action)
        return replies

    def _send(self, replies) -> None:
        """Answer queries (lock not held)."""
        for reply in replies:
            if isinstance(reply, jobs.Reply):
                self._reply_ok(reply.handle, reply.key, reply.payload, reply.meta)
            elif isinstance(reply, jobs.Drop):
                _drop(reply.handle)
            else:
                self._reply_error(reply.handle, reply.error)

    def _submit(self, request: jobs.Request, watched: bool = False) -> None:
        """Hand a request to the table, unless its result is kept already (looked up under the
        lock: see the module docstring) or its requester already left."""
        with self._lock:
            self._refuse_if_closing()   # (close() drains the table after this flag is set)
            kept = self._kept(request.action, request.digest)
            if kept is None and watched and request.job in self._gone:
                _drop(request.handle)   # the requester left before its request got here
                return
            replies = [] if kept is not None else self._apply(self._table.submit(request, time.monotonic()))
            self._lock.notify_all()   # a new deadline for the deadline thread
        if kept is not None:
            self._count("store_hits")
            self._reply_ok(request.handle, request.reply_key, kept,
                           ReplyMeta(request.job, self.zid, Source.STORE))
        self._send(replies)

    def _kept(self, action: str, digest: str) -> Served | None:
        if action == SOLVE:
            stored = self.store.get(digest)
            return self._served(stored) if stored is not None else None
        report = self.store.report(digest)
        return self._served_report(report) if report is not None else None

    def _served_report(self, report: bytes) -> Served:
        return Served(report, self.signer.sign(REPORT, report) if self.signer is not None else None)

    # ------------------------------------------------------------------------------------------
    # replies
    # ------------------------------------------------------------------------------------------
    def _count(self, name: str, amount: int = 1) -> None:
        with self._counter_lock:   # slot, deadline, intake and Zenoh threads all count
            self._counters[name] += amount

    @property
    def counters(self) -> dict[str, int]:
        """What this server did: the server's own counts and the job table's."""
        with self._counter_lock:
            own = dict(self._counters)
        with self._lock:
            return {**own, **self._table.counters}

    def _reply_ok(self, query, key, payload, meta: ReplyMeta | None = None) -> None:
        """Answer with `payload` (a `Served` carries its signature into `meta`)."""
        if isinstance(payload, Served):
            if meta is not None and payload.signature is not None:
                meta = ReplyMeta(meta.job, meta.worker, meta.source, meta.solve_s, payload.signature)
            payload = payload.payload
        try:
            query.reply(key, payload, encoding=self._json,
                        attachment=meta.to_bytes() if meta is not None else None)
        except Exception as exc:   # the querier is gone (timeout): nothing to do but note it
            print(f"synth serve: reply on {key} failed: {exc}", file=sys.stderr)
        finally:
            _drop(query)

    def _reply_error(self, query, error: ServiceError) -> None:
        self._count("errors")
        try:
            query.reply_err(error.to_bytes(), encoding=self._json)
        except Exception as exc:
            print(f"synth serve: error reply failed: {exc}", file=sys.stderr)
        finally:
            _drop(query)

    @contextlib.contextmanager
    def _errors_replied(self, query):
        """Turn what a callback raises into an error reply; a bug must not take the service down."""
        try:
            yield
        except ServiceError as exc:
            self._reply_error(query, exc)
        except SpecError as exc:
            self._reply_error(query, ServiceError.from_spec_error(exc))
        except RecursionError:
            self._reply_error(query, ServiceError(ErrorCode.BAD_REQUEST, "payload: nested too deeply",
                                                  field="payload"))
        except Exception as exc:
            self._reply_error(query, ServiceError(ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}"))

    def _refuse_if_closing(self) -> None:
        if self._closing:
            raise ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down")

    def _publish_progress(self, event: jobs.Progress) -> None:
        if self.session is None:
            return
        for job in event.jobs:
            try:
                self.session.put(keys.progress_key(job),
                                 protocol.ProgressEvent(job, event.stage, event.done, event.total).to_bytes(),
                                 encoding=self._json)
            except Exception:
                pass   # a closed session while shutting down

    def _hand_off(self, query, client: str, work) -> None:
        """Run `work` on the intake pool for `client`, or answer `busy` at once if its share of
        the pool (or the pool) is full. Called on a Zenoh callback thread."""
        def cancel() -> None:
            self._reply_error(query, ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down"))

        def run() -> None:
            with self._errors_replied(query):
                work()

        if not self.intake.submit(client, run, cancel):
            self._count("refused")
            self._reply_error(query, ServiceError(
                ErrorCode.BUSY, f"too many requests of this client are waiting to be read "
                f"(at most {self.intake.per_client} per client, {self.intake.total} in all); retry later",
                intake_per_client=self.intake.per_client))

    # ------------------------------------------------------------------------------------------
    # synth/controllers/** : the hot path
    # ------------------------------------------------------------------------------------------
    def _on_controllers(self, query) -> None:
        index = self._index.exact
        key_expr = query.key_expr
        exact = index.get(str(key_expr))
        try:
            if exact is not None:
                query.reply(exact[0], exact[1], encoding=self._json, attachment=exact[2])
            else:
                for stored_key, payload, attachment, _ in index.values():
                    if key_expr.intersects(stored_key):
                        query.reply(stored_key, payload, encoding=self._json, attachment=attachment)
        except Exception as exc:
            print(f"synth serve: controllers reply failed: {exc}", file=sys.stderr)
        finally:
            _drop(query)

    def _served(self, entry: StoredArtifact) -> Served:
        """The ZBytes and signature of a stored artifact (its raw bytes while the index catches up)."""
        served = self._index.exact.get(entry.key)
        if served is not None:
            return Served(served[1], served[3])
        return Served(entry.payload, self.signer.sign(ARTIFACT, entry.payload) if self.signer else None)

    # ------------------------------------------------------------------------------------------
    # synth/solve/<problem> and synth/workers/<zid>/solve/<problem>
    # ------------------------------------------------------------------------------------------
    def _on_liveliness(self, sample) -> None:
        import zenoh
        zid = str(sample.key_expr).split("/")[-1]
        with self._index_lock:
            live = set(self._live)
            if sample.kind == zenoh.SampleKind.DELETE:
                live.discard(zid)
            else:
                live.add(zid)
            self._live = frozenset(live)

    def owner_of(self, digest: str) -> str:
        """The live worker that solves this digest: the first in rendezvous order, the rule
        every worker and the client apply to the same set of liveliness tokens."""
        return keys.rendezvous_order(digest, sorted(self._live | {self.zid}))[0]

    def _on_solve_shared(self, query) -> None:
        self._on_solve(query, addressed=False)

    def _on_solve_addressed(self, query) -> None:
        self._on_solve(query, addressed=True)

    def _on_solve(self, query, addressed: bool) -> None:
        """A solve query, on Zenoh's callback thread: only what costs nothing happens here (the
        key, the payload's size before it is copied, the attachment, and a request seen before
        whose spec is stored: answered at once from the store); the rest is `_solve_work` on the
        intake pool, so that no flood of new specs can make a store hit wait behind its parsing."""
        if not _addresses(query, "synth/workers/" if addressed else "synth/solve/"):
            return
        with self._errors_replied(query):
            self._refuse_if_closing()
            payload = query.payload
            protocol.check_payload_size(len(payload) if payload is not None else 0, self.options.limits)
            attachment = protocol.parse_attachment(_bytes_of(query.attachment, protocol.MAX_ATTACHMENT_BYTES))
            if self._known_store_hit(query):
                return
            self._hand_off(query, attachment.client or "",
                           lambda: self._solve_work(query, addressed, attachment))

    def _known_store_hit(self, query) -> bool:
        """Answer a request whose bytes were seen before and whose spec is stored (the digest
        cache and the store index: a hash and two look-ups)."""
        try:
            problem = keys.problem_of_solve_key(str(query.key_expr))
        except SpecError:
            return False   # the intake pool's parser gives the error reply
        payload = query.payload.to_bytes() if query.payload is not None else b""
        digest = self._digests.get(_DigestCache.key(problem, payload))
        stored = self.store.get(digest) if digest is not None else None
        if stored is None:
            return False
        job = protocol.parse_job(query.parameters.get(protocol.JOB_PARAMETER))
        self._count("store_hits")
        self._reply_ok(query, query.key_expr, self._served(stored), ReplyMeta(job, self.zid, Source.STORE))
        return True

    def _solve_work(self, query, addressed: bool, attachment: protocol.RequestAttachment) -> None:
        """On the intake pool: read the request, take its digest (cached), answer from the store,
        forward to the digest's owner (shared key), or hand it to the table.

        On the shared key `synth/solve/<problem>` a worker that is not the digest's owner forwards
        the query to the owner's own key and relays its answer, so the spec is solved once however
        Zenoh delivered the query (to one worker or to several, which happens across routers). On
        the addressed key it always works itself."""
        self._refuse_if_closing()
        payload = query.payload.to_bytes() if query.payload is not None else b""
        request = protocol.parse_solve_envelope(str(query.key_expr), query.parameters, len(payload),
                                                self.options.limits)
        cache_key = _DigestCache.key(request.problem, payload)
        digest = self._digests.get(cache_key)
        if digest is None:
            # JSON, catalog, the kind's validation and the digest: in a reader process
            # (`service.readers`), never on a thread of this one.
            digest = self.readers.digest(request.problem, payload)
            self._digests.put(cache_key, digest)
        stored = self.store.get(digest)
        if stored is not None:
            self._count("store_hits")
            self._reply_ok(query, query.key_expr, self._served(stored),
                           ReplyMeta(request.job, self.zid, Source.STORE))
            return
        if not addressed:
            owner = self.owner_of(digest)
            if owner != self.zid:
                self._forward(query, request, payload, digest, owner, attachment)
                return
        self._solve_here(query, request, payload, digest, attachment)

    def _forward(self, query, request: protocol.SolveEnvelope, payload: bytes, digest: str, owner: str,
                 attachment: protocol.RequestAttachment) -> None:
        """Ask the owner on `synth/workers/<owner>/solve/<problem>`, prove its answer
        (`service.trust.prove_artifact`: the digest asked for, the signature if this server
        trusts keys, the certificate) and relay it; if the owner gives no answer, or one that
        fails the proof, solve here instead."""
        import zenoh
        replies: list = []

        def on_reply(reply) -> None:
            try:
                if reply.ok is not None:
                    attached = reply.ok.attachment
                    replies.append((True, reply.ok.payload.to_bytes(),
                                    attached.to_bytes() if attached is not None else None))
                else:
                    replies.append((False, reply.err.payload.to_bytes(), None))
            except Exception as exc:
                print(f"synth serve: reading a reply of {owner} failed: {exc}", file=sys.stderr)

        def relay() -> None:   # on the intake pool: the proof may take milliseconds
            with self._errors_replied(query):
                for ok, answer, attached in replies:
                    if not ok:
                        query.reply_err(answer, encoding=self._json)
                        _drop(query)
                        return
                    if self._relayable(answer, attached, digest, owner):
                        query.reply(query.key_expr, answer, encoding=self._json, attachment=attached)
                        _drop(query)
                        return
                self._solve_here(query, request, payload, digest, attachment)

        def on_done() -> None:
            self.intake.submit(INTERNAL, relay, lambda: self._reply_error(
                query, ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down")))

        self._count("forwarded")
        forwarded_attachment = protocol.RequestAttachment.to_bytes(
            attachment.client, None, False) if attachment.client else None
        # The cancel secret is not passed on: the owner gets a request only this server can
        # stop (through its own deadline); cancelling the relayed job cancels it here.
        self.session.get(zenoh.Selector(keys.worker_solve_key(owner, request.problem), request.parameters()),
                         zenoh.handlers.Callback(on_reply, on_done), payload=payload or None,
                         encoding=self._json, attachment=forwarded_attachment,
                         timeout=request.deadline_s + 5.0)

    def _relayable(self, payload: bytes, attached: bytes | None, digest: str, owner: str) -> bool:
        from service.trust import prove_artifact
        signature = protocol.signature_of_attachment(attached)
        try:
            prove_artifact(payload, expected_digest=digest, trusted=self.trusted, signature=signature)
            return True
        except ServiceError as exc:
            self._count("rejected")
            print(f"synth serve: refused the answer of worker {owner} for {digest[:16]}...: {exc}",
                  file=sys.stderr)
            return False

    def _solve_here(self, query, request: protocol.SolveEnvelope, payload: bytes, digest: str,
                    attachment: protocol.RequestAttachment) -> None:
        self._submit(jobs.Request(SOLVE, digest, request.problem, request.job, query, str(query.key_expr),
                                  request.deadline_s, {"problem": request.problem, "payload": payload},
                                  attachment.client or "", attachment.cancel_secret_sha256),
                     watched=attachment.watched)

    # ------------------------------------------------------------------------------------------
    # synth/verify/<problem>/<digest>
    # ------------------------------------------------------------------------------------------
    def _on_verify(self, query) -> None:
        if not _addresses(query, "synth/verify/"):
            return
        with self._errors_replied(query):
            self._refuse_if_closing()
            attachment = protocol.parse_attachment(_bytes_of(query.attachment, protocol.MAX_ATTACHMENT_BYTES))
            self._hand_off(query, attachment.client or "", lambda: self._verify_work(query, attachment))

    def _verify_work(self, query, attachment: protocol.RequestAttachment) -> None:
        request = protocol.parse_verify_request(str(query.key_expr), query.parameters, self.options.limits)
        stored = self.store.get(request.digest)
        if stored is None:
            raise ServiceError(ErrorCode.NOT_FOUND, f"no stored artifact {request.problem}/"
                               f"{request.digest} on worker {self.zid}")
        self._submit(jobs.Request(VERIFY, request.digest, stored.problem, request.job, query,
                                  str(query.key_expr), request.deadline_s,
                                  {"artifact": json.loads(stored.payload)},
                                  attachment.client or "", attachment.cancel_secret_sha256),
                     watched=attachment.watched)

    # ------------------------------------------------------------------------------------------
    # synth/jobs/<job>/cancel, synth/requests/<job>, synth/workers/<zid>/status
    # ------------------------------------------------------------------------------------------
    def _on_cancel(self, query) -> None:
        """Cancel a job: needs the secret its request was sent with (payload
        ``{"secret": hex}``); another's job is `forbidden`."""
        if not _addresses(query, "synth/jobs/"):
            return
        try:
            job = protocol.parse_cancel_request(str(query.key_expr))
            secret_sha256 = protocol.parse_cancel_secret(_bytes_of(query.payload, protocol.MAX_ATTACHMENT_BYTES))
        except ServiceError as exc:
            self._reply_error(query, exc)
            return
        with self._lock:
            cancellation = self._table.cancel(job, secret_sha256)
            stopped = (self.pool.cancel(cancellation.stop.task_id)
                       if cancellation.stop and not cancellation.forbidden else None)
        if not cancellation.found:
            _drop(query)          # not ours: another worker may hold it; silence is the answer
            return
        if cancellation.forbidden:
            self._reply_error(query, ServiceError(
                ErrorCode.FORBIDDEN, f"job {job} can be cancelled only with the secret its request was "
                "sent with", job=job))
            return
        self._send(cancellation.replies)
        self._reply_ok(query, query.key_expr,
                       protocol.CancelReply(job, cancellation.state, stopped, self.zid).to_bytes())

    def _on_requester(self, sample) -> None:
        """A requester's token `synth/requests/<job>` went: drop its request, unless someone
        else still holds a token of that name (checked on the intake pool: anyone can declare
        and undeclare a token of any name, so the deletion alone proves nothing)."""
        import zenoh
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        job = str(sample.key_expr).split("/")[-1]
        self.intake.submit(INTERNAL, lambda: self._requester_gone(job))

    def _requester_gone(self, job: str) -> None:
        if self.session is None:
            return
        still_there = any(r.ok is not None for r in self.session.liveliness().get(keys.request_token_key(job),
                                                                                 timeout=5.0))
        self._count("requester_checks")
        if still_there:
            return
        with self._lock:
            self._gone[job] = None
            while len(self._gone) > 4096:
                self._gone.popitem(last=False)
            replies = self._apply(self._table.abandon(job))
        self._send(replies)

    def status(self) -> protocol.WorkerStatus:
        """What `synth/workers/<zid>/status` answers: counts only, nothing private."""
        with self._lock:
            queue_length, running, in_flight = (self._table.queue_length(), self._table.running_count(),
                                                self._table.in_flight())
        return protocol.WorkerStatus(
            zid=self.zid, workers=self.options.workers, queue_length=queue_length,
            queue_limit=self.options.queue_limit, running=running, jobs=in_flight,
            stored=len(self.store) if self.store else 0,
            processes_started=self.pool.processes_started if self.pool else 0,
            counters=self.counters)

    def _on_status(self, query) -> None:
        self._reply_ok(query, keys.worker_status_key(self.zid), self.status().to_bytes())

    # ------------------------------------------------------------------------------------------
    # the pool's events (slot threads)
    # ------------------------------------------------------------------------------------------
    def _on_start(self, task: Task) -> None:
        with self._lock:
            replies = self._apply(self._table.started(task.task_id))
        self._send(replies)

    def _on_progress(self, task_id: str, stage: str, done: int, total: int) -> None:
        with self._lock:
            replies = self._apply(self._table.progress(task_id, stage, done, total))
        self._send(replies)

    def _on_outcome(self, outcome: TaskOutcome) -> None:
        """Keep the result first (store, index, publish), then let the table answer the waiters."""
        with self._lock:
            expected_digest = self._table.digest_of(outcome.task_id)
        try:
            if outcome.ok:
                result = jobs.TaskDone(self._keep(outcome, expected_digest), outcome.elapsed_s)
            else:
                extra = {"field": outcome.field} if outcome.field else {}
                if outcome.signal is not None:
                    extra["signal"] = _signal_name(outcome.signal)
                result = ServiceError(outcome.error or ErrorCode.INTERNAL, outcome.detail or "", **extra)
        except ServiceError as exc:
            result = exc
        with self._lock:
            replies = self._apply(self._table.finish(outcome.task_id, result))
        self._send(replies)

    def _keep(self, outcome: TaskOutcome, expected_digest: str | None) -> Served:
        """Store a successful result and return what to answer with.

        A new artifact is stored, indexed and put on synth/controllers/<problem>/<digest>
        before anyone is answered, so a subscriber may see it before the requester does. An
        artifact with status `error` is answered but never kept or published. A report is
        bound to the exact bytes of the artifact it judged (`artifact_sha256`) before it is
        kept.
        """
        if outcome.action == VERIFY:
            try:
                report = json.loads(outcome.text)
                stored = self.store.get(report["digest"])
                if stored is None:
                    raise KeyError("digest")
                report["artifact_sha256"] = stored.sha256
                text = json.dumps(report, indent=2, allow_nan=False)
                return self._served_report(self.store.put_report(report["digest"], text))
            except (SpecError, KeyError, TypeError, ValueError) as exc:
                raise ServiceError(ErrorCode.INTERNAL, f"the worker returned an invalid report: {exc}") from None
        try:
            artifact = Artifact.from_json(outcome.text)
        except SpecError as exc:
            raise ServiceError(ErrorCode.INTERNAL, f"the worker returned an invalid artifact: {exc}") from None
        if expected_digest is not None and artifact.digest != expected_digest:
            # Stored under another key, the in-flight table would never match it again.
            raise ServiceError(ErrorCode.INTERNAL, f"the worker solved digest {artifact.digest[:12]}, "
                               f"the request was {expected_digest[:12]}")
        self._count("solved")
        if artifact.status == "error":
            payload = outcome.text.encode("utf-8")
            return Served(payload, self.signer.sign(ARTIFACT, payload) if self.signer else None)
        stored = self.store.put(outcome.text)
        entry, is_new = stored.entry, stored.is_new
        if is_new:
            with self._index_lock:   # two slot threads may finish at once
                self._index = self._index.with_entry(entry, self.signer)
        served = self._served(entry)
        if is_new and self.session is not None:
            self.session.put(entry.key, served.payload, encoding=self._json,
                             attachment=protocol.signature_attachment(served.signature))
            self._count("published")
        return served

    # ------------------------------------------------------------------------------------------
    # deadlines
    # ------------------------------------------------------------------------------------------
    def _watch_deadlines(self) -> None:
        """Sleep until the table's next deadline (or a new request, or close), then expire."""
        while True:
            with self._lock:
                while not self._closing:
                    next_at = self._table.next_deadline()
                    wait_s = None if next_at is None else next_at - time.monotonic()
                    if wait_s is not None and wait_s <= 0:
                        break
                    self._lock.wait(wait_s)
                if self._closing:
                    return
                replies = self._apply(self._table.expire(time.monotonic()))
            self._send(replies)


SWITCH_INTERVAL_S = 0.001


def _import_kinds() -> None:
    """Import the catalog and every kind's module now, at start, so that no request pays for
    (or waits on) an import on a callback or intake thread."""
    from problems import catalog
    from synth import kinds
    catalog.names()
    for name in kinds.names():
        kinds.get(name)


def _bytes_of(zbytes, limit: int) -> bytes | None:
    """The bytes of a small ZBytes (attachment, cancel payload); `bad_request` beyond `limit`,
    checked before the copy."""
    if zbytes is None:
        return None
    if len(zbytes) > limit:
        raise ServiceError(ErrorCode.BAD_REQUEST, f"attachment: {len(zbytes)} bytes, at most {limit}",
                           field="attachment")
    return zbytes.to_bytes()


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _addresses(query, prefix: str) -> bool:
    """Whether a query is meant for this queryable: its key starts with the queryable's own
    prefix. A browsing selector such as `synth/**` also reaches the solve, verify and cancel
    queryables; it gets silence from them (and answers from the store), not an error. A query
    under the prefix with wildcards (`synth/solve/*`) is an error the sender should see."""
    if str(query.key_expr).startswith(prefix):
        return True
    _drop(query)
    return False


def _drop(query) -> None:
    try:
        query.drop()
    except Exception:
        pass


# ----------------------------------------------------------------------------------------------
# `synth serve`
# ----------------------------------------------------------------------------------------------
def serve_forever(options: ServeOptions) -> int:
    """Run a server until SIGINT or SIGTERM; print one `ready` line on stdout when it answers."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    listen = options.listen or (() if options.connect else
                                (DEFAULT_LISTEN.replace("tcp/", "tls/") if options.tls else DEFAULT_LISTEN,))
    for warning in listen_warnings(listen, options.tls, options.zenoh_config_file, options.authorised_workers):
        print(f"synth serve: warning: {warning}", file=sys.stderr, flush=True)
    # Zenoh's callback threads answer store hits; the intake threads parse specs (CPU, holding the
    # GIL). A shorter switch interval (1 ms instead of 5 ms) lets a callback thread in sooner.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        with SynthServer(options) as server:
            signing = f" signing_key={server.signer.public_key_hex[:16]}" if server.signer else ""
            print(f"synth serve: ready zid={server.zid} listen={','.join(listen) or '-'} "
                  f"connect={','.join(options.connect) or '-'} store={options.store_dir} "
                  f"artifacts={len(server.store)} workers={options.workers} "
                  f"tls={'on' if options.tls else 'off'} acl={'on' if options.authorised_workers else 'off'}"
                  f"{signing}", flush=True)
            for rejected in server.store.rejected:
                print(f"synth serve: store: quarantined {rejected.path}: {rejected.reason}", file=sys.stderr)
            while not stop.wait(0.5):
                pass
            print("synth serve: shutting down", file=sys.stderr, flush=True)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
