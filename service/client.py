"""The Python client of the synthesis service: solve, get, list, verify, progress, cancel, workers.

    with SynthClient(connect=("tcp/127.0.0.1:7447",)) as client:
        result = client.solve("hinf-sf-4state")          # SolveResult: artifact + who solved it
        report = client.verify(result.artifact.problem, result.artifact.digest)

Zero replies is never "nothing": a Zenoh `get` that reaches no queryable (no live server, the
server died mid-query, or an access-control rule denied it) ends at once with no reply and no
error. The client says so: `NoLiveWorkerError("no live synth worker answered ... (no server
reachable, or access denied)")`, checking the liveliness tokens to tell "nobody is there" from
"nobody has it" (`NotFoundError`).

Which worker solves: the client reads the live workers' liveliness tokens `synth/workers/<zid>`
and addresses `synth/workers/<zid>/solve/<problem>` of one of them, chosen by rendezvous
hashing of the spec's digest (the same spec always goes to the same worker while the set of
workers is unchanged, so its store and de-duplication are used). If that worker gives no reply
(it died in between) or refuses (`busy`, `unavailable`), the next one in rendezvous order is
asked. docs/service.md explains why.

Don't trust, verify: every artifact this client returns has passed `service.trust.prove_artifact`
(its digest is the one computed here from the spec asked for; the kind's numpy check of its
certificate holds on its controller; with `trusted_keys`, one of those keys signed its bytes).
An answer that fails is refused with `ArtifactRejected` (code ``rejected``), never returned, and
the next worker is asked. A verification report is accepted only if it is bound to the bytes of
the (proven) artifact it judged, and signed when keys are trusted. docs/security.md says what
this proves and what it cannot.

Cancelling needs the secret the request was sent with: the client makes one per solve, keeps it,
and sends only it (the server keeps its sha256), so nobody else can cancel the job. While it
waits, the client holds the liveliness token `synth/requests/<job>`; if the client dies, the
server drops its request and stops the solve if nobody else waits for it.

Every reply's shape is checked through `service.protocol` (`accept_solve_reply`,
`accept_json_reply`, `error_from_reply`, `WorkerStatus.from_dict`, `CancelReply.from_dict`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from synth.artifact import Artifact, canonical_json
from synth.errors import SpecError

from service import keys, protocol
from service.keys import rendezvous_order
from service.protocol import (CancelReply, ErrorCode, NoLiveWorkerError, NotFoundError, ProgressEvent,
                              ServiceError, ServiceTimeoutError, WorkerStatus)
from service.signing import TrustedKeys
from service.trust import ArtifactRejected, artifact_sha256, prove_artifact, prove_report

__all__ = ["SynthClient", "SolveResult", "ArtifactSummary", "WorkerInfo", "ProgressEvent", "ProgressWatch",
           "ServiceError", "NoLiveWorkerError", "NotFoundError", "ServiceTimeoutError", "ArtifactRejected",
           "request_digest", "expected_digest", "rendezvous_order"]

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)
DEFAULT_TLS_CONNECT = ("tls/127.0.0.1:7447",)
DEFAULT_SOLVE_DEADLINE_S = 300.0
GRACE_S = 5.0   # Zenoh's own timeout is the server deadline plus this: the server speaks first


@dataclasses.dataclass(frozen=True)
class SolveResult:
    """A solve's answer: the artifact, its exact bytes, and who produced it how.

    Attributes
    ----------
    artifact : synth.artifact.Artifact
        The artifact, read and checked (schema, digest of the spec).
    payload : bytes
        The bytes served, exactly what `synth solve --out` would write.
    job : str
        The job id the request ran under.
    worker : str or None
        The zid of the worker that answered (its claim; `signer` is proof).
    source : str or None
        ``store`` (it was stored), ``solved`` (this request started the solve) or ``joined``
        (the same spec was being solved; this request waited for it).
    margin : float
        The worst certificate margin this client computed (negative: proven here).
    signer : str or None
        The hex public key that signed the bytes, when the client trusts keys.
    rejected : tuple of str
        The answers refused on the way (one line each: which worker, why).
    """
    artifact: Artifact
    payload: bytes
    job: str
    worker: str | None
    source: str | None
    margin: float = float("inf")
    signer: str | None = None
    rejected: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class ArtifactSummary:
    """One stored artifact as `SynthClient.list` sees it (without reading its numbers)."""
    key: str
    problem: str
    digest: str
    status: str
    worker_count: int = 1     # how many workers returned it


@dataclasses.dataclass(frozen=True)
class WorkerInfo:
    """A live worker: its zid and its status (None if it did not answer its status query)."""
    zid: str
    status: WorkerStatus | None


def request_digest(problem: str, body: Any) -> str:
    """The digest the service will compute, if this process can compute it.

    Parameters
    ----------
    problem : str
        A catalog name, or ``custom``.
    body : dict or None
        Overrides of the catalog spec, or the full spec for ``custom``.

    Returns
    -------
    str
        The sha256 digest of the normalised spec (the same catalog and kinds as the server's),
        or, if this process cannot normalise it, a sha256 of the request itself. Used only to
        choose a worker, never as the artifact's identity (`expected_digest` is that).
    """
    try:
        return expected_digest(problem, body)
    except Exception:
        return hashlib.sha256(f"{problem}/{canonical_json(body)}".encode()).hexdigest()


def expected_digest(problem: str, body: Any) -> str:
    """The digest of the spec a request asks for, computed here, as the service must compute it.

    Parameters
    ----------
    problem : str
        A catalog name, or ``custom``.
    body : dict or None
        Overrides of the catalog spec, or the full spec for ``custom``.

    Returns
    -------
    str
        The sha256 digest of the normalised spec (local files refused, as over the network).

    Raises
    ------
    synth.errors.SpecError
        The spec does not validate here (the service would refuse it too), naming the field.
    """
    from problems.catalog import resolve
    from synth import pipeline
    _, raw = resolve(*protocol.target_and_overrides(problem, body))
    return pipeline.normalise(raw, allow_local_files=False).digest


class ProgressWatch:
    """A subscription to `synth/jobs/<job>/progress`; close it (or use `with`)."""

    def __init__(self, session, job: str, callback: Callable[[ProgressEvent], None]):
        def on_sample(sample) -> None:
            try:
                callback(ProgressEvent.from_bytes(job, sample.payload.to_bytes()))
            except Exception:
                pass   # a malformed event must not kill Zenoh's callback thread

        self.job = job
        self._subscriber = session.declare_subscriber(keys.progress_key(job), on_sample)

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None

    def __enter__(self) -> "ProgressWatch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SynthClient:
    """A Zenoh client session to the synthesis service. Use as a context manager, or close().

    Parameters
    ----------
    connect : sequence of str, default ``("tcp/127.0.0.1:7447",)``
        Zenoh endpoints of a router or a `synth serve`. Empty with a `zenoh_config_file`: the
        file's own endpoints.
    zenoh_config_file : str or Path, optional
        A zenoh json5 configuration (TLS, access control), loaded first; `connect` overrides
        its endpoints.
    timeout_s : float, default 10
        Zenoh timeout of every query but solves and verifications, whose timeout follows their
        deadline.
    tls : service.config.TlsFiles, optional
        Mutual TLS: the CA, this client's certificate and key (default endpoint then
        ``tls/127.0.0.1:7447``).
    trusted_keys : TrustedKeys or sequence of paths, optional
        Workers' Ed25519 public keys: when given, an artifact or report is accepted only if one
        of them signed it.

    Raises
    ------
    ServiceError
        ``unreachable`` if the session cannot open (no router listens there).

    Notes
    -----
    Every error this client raises is a `ServiceError` (a `synth.errors.SynthError`), with
    `error` one of `service.protocol.ErrorCode`: the server's error replies keep their code
    and fields (`extra`); zero replies is `NoLiveWorkerError`; Zenoh's own timeout is
    `ServiceTimeoutError`; a reply without the protocol's shape is ``bad_reply``.
    """

    def __init__(self, connect: tuple[str, ...] | list[str] | None = None, *,
                 zenoh_config_file: str | Path | None = None, timeout_s: float = 10.0,
                 tls=None, trusted_keys: TrustedKeys | list | tuple | None = None):
        import zenoh

        from service.config import zenoh_config, zenoh_error_text

        self._zenoh = zenoh
        self.timeout_s = float(timeout_s)
        if trusted_keys is not None and not isinstance(trusted_keys, TrustedKeys):
            trusted_keys = TrustedKeys.from_files(trusted_keys)
        self.trusted = trusted_keys if trusted_keys is not None and len(trusted_keys) else None
        if connect is None:
            connect = ()
        if not connect and zenoh_config_file is None:
            # with a config file and no endpoints: the file's own
            connect = DEFAULT_TLS_CONNECT if tls is not None else DEFAULT_CONNECT
        config = zenoh_config((), tuple(connect), Path(zenoh_config_file) if zenoh_config_file else None,
                              default_mode="client", tls=tls)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            where = ", ".join(connect) or "the configured endpoints"
            raise ServiceError(ErrorCode.UNREACHABLE, f"cannot open a Zenoh session to {where}: "
                               f"{zenoh_error_text(exc)} (is synth serve or a Zenoh router running "
                               "there?)") from None
        self._watches: list[ProgressWatch] = []
        self._secrets: dict[str, str] = {}     # job -> its cancel secret (only this client knows it)
        self.last_rejections: list[str] = []   # answers the last get/fetch refused, one line each
        self.zid = str(self.session.zid())

    def close(self) -> None:
        """Close the progress subscriptions and the session (idempotent)."""
        for watch in self._watches:
            watch.close()
        self._watches.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "SynthClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------
    # plumbing
    # ------------------------------------------------------------------------------------------
    def _query(self, key: str, *, parameters: dict | None = None, payload: bytes | None = None,
               timeout_s: float, all_targets: bool = False, attachment: bytes | None = None) -> list:
        """Every reply of one get, after Zenoh finalised the query."""
        zenoh = self._zenoh
        selector = zenoh.Selector(key, parameters) if parameters else key
        options = {"timeout": timeout_s}
        if all_targets:
            options.update(target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
        if payload is not None:
            options.update(payload=payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        if attachment is not None:
            options.update(attachment=attachment)
        return list(self.session.get(selector, **options))

    @staticmethod
    def _error_of(reply) -> ServiceError:
        return protocol.error_from_reply(reply.err.payload.to_string())

    def worker_ids(self, timeout_s: float = 2.0) -> list[str]:
        """The live workers.

        Parameters
        ----------
        timeout_s : float, default 2
            Timeout of the liveliness query.

        Returns
        -------
        list of str
            The sorted zids of the liveliness tokens `synth/workers/<zid>`; empty if none is
            alive (or reachable).
        """
        zids = []
        for reply in self.session.liveliness().get(keys.WORKERS_ALL, timeout=timeout_s):
            if reply.ok is not None:
                zids.append(str(reply.ok.key_expr).split("/")[-1])
        return sorted(set(zids))

    # ------------------------------------------------------------------------------------------
    # solve
    # ------------------------------------------------------------------------------------------
    def solve(self, name_or_spec: str | Mapping | Path, overrides: Mapping | None = None, *,
              deadline_s: float | None = None, timeout_s: float | None = None, job: str | None = None,
              progress: Callable[[ProgressEvent], None] | None = None,
              worker: str | None = None) -> SolveResult:
        """Solve a catalog problem (with optional top-level overrides) or a full spec.

        Parameters
        ----------
        name_or_spec : str, mapping or Path
            A catalog name, a spec (a JSON object as a mapping), or the path of a spec JSON
            file (read as `synth solve FILE` reads it).
        overrides : mapping, optional
            Top-level fields replacing the catalog spec's (catalog names and files only).
        deadline_s : float, default 300
            The server gives up after this long, queue time included (error ``deadline``) and
            stops the solve if nobody else waits for it.
        timeout_s : float, optional
            Zenoh's own timeout; default ``deadline_s + 5``, so the server's reply comes first.
        job : str, optional
            The job id (letters, digits, ``.``, ``_``, ``-``); default a fresh one. Progress is
            published on `synth/jobs/<job>/progress` and `cancel(job)` stops it.
        progress : callable, optional
            Called with each `ProgressEvent` of the job, on a Zenoh thread.
        worker : str, optional
            Address this worker (zid); default: the spec's owner by rendezvous hashing, then
            the next ones if it refuses (``busy``, ``unavailable``) or gives no reply.

        Returns
        -------
        SolveResult
            The artifact (whatever its status: ``optimal``, ``infeasible``, ...), proven here
            (`service.trust.prove_artifact`), its bytes and who answered how.

        Raises
        ------
        ArtifactRejected
            Every answer failed the proof (another digest, a certificate that does not hold on
            its controller, a missing or untrusted signature): code ``rejected``.
        ServiceError
            The server's error reply, e.g. ``bad_request`` (`extra["field"]` names the spec
            field), ``unknown_problem``, ``too_large``, ``busy`` (from every worker),
            ``deadline``, ``cancelled``, ``solve_failed``; ``bad_reply`` if the reply is not
            an artifact at all.
        NoLiveWorkerError
            No worker answered.
        ServiceTimeoutError
            Zenoh's timeout expired first.
        synth.errors.SpecError
            `overrides` given with a spec mapping, a spec file that cannot be read, or a spec
            that does not validate here (naming the field): nothing is sent.
        """
        problem, body = self._solve_body(name_or_spec, overrides)
        digest = expected_digest(problem, body)   # the spec this client asks for, and will accept
        payload = protocol.json_bytes(body) if body is not None else None
        deadline_s = float(deadline_s if deadline_s is not None else DEFAULT_SOLVE_DEADLINE_S)
        timeout_s = float(timeout_s if timeout_s is not None else deadline_s + GRACE_S)
        job = keys.check_chunk(job, "job") if job is not None else uuid.uuid4().hex
        parameters = protocol.request_parameters(job, deadline_s)
        secret = self._secrets.setdefault(job, protocol.new_cancel_secret())
        attachment = protocol.RequestAttachment.to_bytes(self.zid, secret, watch=True)
        watch = self.watch_progress(job, progress) if progress is not None else None
        # Held while this client waits: if it dies, the server drops the request (docs/security.md).
        token = self.session.liveliness().declare_token(keys.request_token_key(job))
        try:
            if worker is not None:
                candidates: list[str | None] = [worker]
            else:
                candidates = rendezvous_order(digest, self.worker_ids())
                # Last, the shared key: any worker, which proves a forwarded answer itself.
                candidates = [*candidates, None]
            refusal = None
            rejected: list[ArtifactRejected] = []
            for zid in candidates:
                key = keys.worker_solve_key(zid, problem) if zid else keys.solve_key(problem)
                replies = self._query(key, parameters=parameters, payload=payload, timeout_s=timeout_s,
                                      attachment=attachment)
                if not replies:
                    continue          # that worker died since its token was read: ask the next
                try:
                    return self._solve_result(replies[0], job, digest, rejected)
                except ArtifactRejected as exc:
                    rejected.append(ArtifactRejected(f"worker {zid or 'on ' + key}: {exc.detail}", **exc.extra))
                except ServiceError as exc:
                    if exc.error == ErrorCode.BAD_REPLY:
                        rejected.append(ArtifactRejected(f"worker {zid or 'on ' + key}: {exc.detail}"))
                        continue
                    if exc.error not in protocol.RETRY_ELSEWHERE:
                        raise
                    refusal = exc     # full or stopping: the next worker may have room
            if rejected:
                raise ArtifactRejected(f"every answer was refused: {'; '.join(r.detail for r in rejected)}")
            if refusal is not None:
                raise refusal
            raise NoLiveWorkerError(f"synth/solve/{problem}")
        finally:
            token.undeclare()
            if watch is not None:
                watch.close()
                self._watches.remove(watch)

    @staticmethod
    def _solve_body(name_or_spec, overrides) -> tuple[str, Any]:
        if isinstance(name_or_spec, Mapping):
            if overrides:
                raise SpecError("overrides", "overrides apply to catalog problems; merge them into the spec")
            return keys.CUSTOM, dict(name_or_spec)
        path = Path(name_or_spec)
        if isinstance(name_or_spec, Path) or path.suffix == ".json" or path.is_file():
            # the same reading (and the same refusal to override `kind`) as `synth solve FILE`
            from problems.catalog import resolve
            _, spec = resolve(str(path), overrides)
            return keys.CUSTOM, spec
        return keys.check_chunk(str(name_or_spec), "problem"), (dict(overrides) if overrides else None)

    def _solve_result(self, reply, job: str, digest: str, rejected: list) -> SolveResult:
        if reply.err is not None:
            raise self._error_of(reply)
        sample = reply.ok
        payload = sample.payload.to_bytes()
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        _, meta = protocol.accept_solve_reply(payload, attachment, job)
        proven = prove_artifact(payload, expected_digest=digest, trusted=self.trusted, signature=meta.signature)
        return SolveResult(proven.artifact, payload, meta.job, meta.worker, meta.source, proven.margin,
                           proven.signer, tuple(r.detail for r in rejected))

    # ------------------------------------------------------------------------------------------
    # stored artifacts
    # ------------------------------------------------------------------------------------------
    def get(self, key_expr: str = keys.CONTROLLERS_ALL, *, timeout_s: float | None = None) -> list[Artifact]:
        """Stored artifacts matching a selector, from every live worker.

        Parameters
        ----------
        key_expr : str, default ``synth/controllers/**``
            A key expression under `synth/controllers`, e.g. `synth/controllers/<problem>/**`.
        timeout_s : float, optional
            Default: the client's `timeout_s`.

        Returns
        -------
        list of synth.artifact.Artifact
            One per key (the query goes to every worker's store, target ALL), sorted by key,
            each proven here (`service.trust.prove_artifact`, the key's digest expected); an
            answer that fails is left out and described in `last_rejections`. Empty if live
            workers hold none.

        Raises
        ------
        synth.errors.SpecError
            `key_expr` is not under `synth/controllers`.
        NoLiveWorkerError
            Nothing matched and no worker is alive.
        ServiceError
            An error reply.
        """
        return [payload_artifact[1] for payload_artifact in self._get_proven(key_expr, timeout_s)]

    def _get_proven(self, key_expr: str, timeout_s: float | None) -> list[tuple[bytes, Artifact]]:
        if not str(key_expr).startswith("synth/controllers"):
            raise SpecError("key_expr", f"stored artifacts live under synth/controllers/**; got {key_expr!r}")
        replies = self._query(key_expr, timeout_s=timeout_s or self.timeout_s, all_targets=True)
        found: dict[str, tuple[bytes, Artifact]] = {}
        self.last_rejections = []
        for reply in replies:
            if reply.err is not None:
                raise self._error_of(reply)
            key = str(reply.ok.key_expr)
            if key in found:
                continue
            payload = reply.ok.payload.to_bytes()
            attached = reply.ok.attachment
            signature = protocol.signature_of_attachment(attached.to_bytes() if attached is not None else None)
            try:
                digest = keys.artifact_key_of(key, "controllers").digest
                proven = prove_artifact(payload, expected_digest=digest, trusted=self.trusted, signature=signature)
            except (ServiceError, SpecError) as exc:
                self.last_rejections.append(f"{key}: {exc}")
                continue
            found[key] = (payload, proven.artifact)
        if not found and not self.last_rejections and not self.worker_ids():
            raise NoLiveWorkerError(key_expr)
        return [found[k] for k in sorted(found)]

    def fetch(self, problem: str, digest: str, *, timeout_s: float | None = None) -> Artifact:
        """One stored artifact, `synth/controllers/<problem>/<digest>`.

        Returns
        -------
        synth.artifact.Artifact

        Raises
        ------
        NotFoundError
            Live workers exist but none has it.
        ArtifactRejected
            Answers came, and every one failed the proof.
        NoLiveWorkerError
            No worker is alive.
        synth.errors.SpecError
            `problem` or `digest` is not a valid key chunk.
        """
        return self._fetch_proven(problem, digest, timeout_s)[1]

    def _fetch_proven(self, problem: str, digest: str, timeout_s: float | None) -> tuple[bytes, Artifact]:
        found = self._get_proven(keys.controller_key(problem, digest), timeout_s)
        if not found:
            if self.last_rejections:
                raise ArtifactRejected(f"every answer was refused: {'; '.join(self.last_rejections)}")
            raise NotFoundError(ErrorCode.NOT_FOUND, f"no live worker has synth/controllers/{problem}/{digest}")
        return found[0]

    def list(self, problem: str | None = None, *, timeout_s: float | None = None) -> list[ArtifactSummary]:
        """Summaries of the stored artifacts of one problem, or of all.

        A summary is what the stores say, not proven (no numbers are read); `fetch` proves.

        Returns
        -------
        list of ArtifactSummary
            Sorted by key, with the number of workers that hold each.

        Raises
        ------
        NoLiveWorkerError
            Nothing matched and no worker is alive.
        ServiceError
            An error reply, or ``bad_reply`` for a reply without `problem`, `digest`, `status`.
        """
        key_expr = keys.controllers_of(problem) if problem else keys.CONTROLLERS_ALL
        replies = self._query(key_expr, timeout_s=timeout_s or self.timeout_s, all_targets=True)
        seen: dict[str, list] = {}
        for reply in replies:
            if reply.err is not None:
                raise self._error_of(reply)
            seen.setdefault(str(reply.ok.key_expr), []).append(reply.ok)
        if not seen and not self.worker_ids():
            raise NoLiveWorkerError(key_expr)
        out = []
        for key in sorted(seen):
            raw = protocol.accept_json_reply(seen[key][0].payload.to_bytes(), key)
            try:
                out.append(ArtifactSummary(key, raw["problem"], raw["digest"], raw["status"], len(seen[key])))
            except (KeyError, TypeError) as exc:
                raise ServiceError(ErrorCode.BAD_REPLY, f"{key}: not an artifact: missing {exc}") from None
        return out

    # ------------------------------------------------------------------------------------------
    # verify, progress, cancel, workers
    # ------------------------------------------------------------------------------------------
    def verify(self, problem: str, digest: str, *, deadline_s: float = DEFAULT_SOLVE_DEADLINE_S,
               timeout_s: float | None = None) -> dict:
        """The verification report of a stored artifact.

        The worker that holds the artifact runs the problem's verification scenarios once and
        keeps the report in its store; later calls are answered from there.

        Parameters
        ----------
        problem, digest : str
            The stored artifact, `synth/controllers/<problem>/<digest>`.
        deadline_s : float, default 300
            The server gives up after this long (error ``deadline``).
        timeout_s : float, optional
            Zenoh's timeout; default ``deadline_s + 5``.

        Returns
        -------
        dict
            The report, `verify.VerificationReport.to_dict()`: ``digest``, ``passed``,
            ``checks``, ..., and ``artifact_sha256``, the sha256 of the exact artifact bytes it
            judged. It is accepted only if those are the bytes of the artifact this client
            fetched and proved first (`service.trust.prove_report`), and, with trusted keys,
            only if signed. A report is the worker's claim about its simulations: the client
            cannot re-run them in milliseconds as it re-checks a certificate.

        Raises
        ------
        NotFoundError
            Live workers answered but none holds the artifact.
        ArtifactRejected
            The artifact, or every report, failed the client's checks.
        ServiceError
            Another error reply (``verify_failed``, ``deadline``, ...).
        NoLiveWorkerError
            No worker answered.
        """
        artifact_payload, _ = self._fetch_proven(problem, digest, None)
        key = keys.verify_key(problem, digest)
        job = uuid.uuid4().hex
        replies = self._query(key, parameters=protocol.request_parameters(job, deadline_s),
                              timeout_s=timeout_s or deadline_s + GRACE_S, all_targets=True,
                              attachment=protocol.RequestAttachment.to_bytes(self.zid, None, watch=False))
        errors = []
        for reply in replies:
            if reply.ok is not None:
                attached = reply.ok.attachment
                meta = protocol.ReplyMeta.from_dict(
                    _json_object(attached.to_bytes() if attached is not None else None), job)
                try:
                    return prove_report(reply.ok.payload.to_bytes(), artifact_payload=artifact_payload,
                                        digest=digest, trusted=self.trusted, signature=meta.signature)
                except ArtifactRejected as exc:
                    errors.append(exc)
                    continue
            else:
                errors.append(self._error_of(reply))
        real = [e for e in errors if not isinstance(e, NotFoundError)]
        if real:
            raise real[0]
        if errors:
            raise errors[0]
        raise NoLiveWorkerError(key)

    def watch_progress(self, job: str, callback: Callable[[ProgressEvent], None]) -> ProgressWatch:
        """Subscribe to a job's progress until the watch (or the client) is closed.

        Parameters
        ----------
        job : str
            The job id; subscribe before the request so that no event is missed.
        callback : callable
            Called with each `ProgressEvent` (``queued``/``joined``, ``solving``/``verifying``,
            the kind's stages, ``done``/``failed``), on a Zenoh thread.

        Returns
        -------
        ProgressWatch
        """
        watch = ProgressWatch(self.session, keys.check_chunk(job, "job"), callback)
        self._watches.append(watch)
        return watch

    def cancel(self, job: str, *, secret: str | None = None, timeout_s: float | None = None) -> CancelReply:
        """Cancel a job this client (or the holder of `secret`) requested.

        The job's requester gets the error ``cancelled``; the task stops (leaves the queue, or
        its process is killed) unless another job waits for the same spec. The cancel carries
        the job's secret (made by `solve`, kept by this client; or `secret`): without it the
        server answers ``forbidden``.

        Returns
        -------
        CancelReply
            The job's state when cancelled and what was stopped (``pending``, ``running`` or
            None).

        Raises
        ------
        NotFoundError
            Live workers exist but none holds the job.
        NoLiveWorkerError
            No worker is alive.
        ServiceError
            An error reply (``bad_request`` for a malformed job id, ``forbidden`` for another's job).
        """
        secret = secret if secret is not None else self._secrets.get(job)
        replies = self._query(keys.cancel_key(job), timeout_s=timeout_s or self.timeout_s, all_targets=True,
                              payload=protocol.cancel_payload(secret))
        for reply in replies:
            if reply.ok is not None:
                return self._accept(CancelReply.from_dict, reply, "cancel")
            raise self._error_of(reply)
        if not self.worker_ids():
            raise NoLiveWorkerError(keys.cancel_key(job))
        raise NotFoundError(ErrorCode.NOT_FOUND, f"no live worker holds job {job}")

    def workers(self, *, timeout_s: float = 2.0) -> list[WorkerInfo]:
        """The live workers, each with its status.

        Returns
        -------
        list of WorkerInfo
            One per liveliness token, sorted by zid; `status` is None for a worker that did not
            answer its status query in time. Empty if no worker is alive.
        """
        out = []
        for zid in self.worker_ids(timeout_s):
            status = None
            for reply in self._query(keys.worker_status_key(zid), timeout_s=timeout_s):
                if reply.ok is not None:
                    status = self._accept(WorkerStatus.from_dict, reply, "status")
            out.append(WorkerInfo(zid, status))
        return out

    def cancel_secret(self, job: str) -> str | None:
        """The cancel secret of a job this client requested (to hand to someone who may cancel it)."""
        return self._secrets.get(job)

    @staticmethod
    def _accept(read, reply, what: str):
        body = protocol.accept_json_reply(reply.ok.payload.to_bytes(), what)
        if not isinstance(body, dict):
            raise ServiceError(ErrorCode.BAD_REPLY, f"{what}: expected a JSON object")
        try:
            return read(body)
        except (KeyError, TypeError, ValueError) as exc:
            raise ServiceError(ErrorCode.BAD_REPLY, f"{what}: {type(exc).__name__}: {exc}") from None


def _json_object(data: bytes | None) -> dict:
    if not data:
        return {}
    try:
        body = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return {}
    return body if isinstance(body, dict) else {}
