"""The service's wire protocol: error codes, payload shapes, and the one `ServiceError`.

Everything a server sends and a client accepts is defined here, once, as typed values with
their JSON forms. Both sides use this module: the server to parse a request and encode a reply,
the client to build a request and to accept (or refuse) a reply. Nothing here imports zenoh or
touches the network; key expressions are in `service.keys`.

Where things happen, so that a later layer (access control, signatures, certificate checks,
resource limits) has one place to hook into:

- a request is parsed by `parse_solve_request`, `parse_verify_request`, `parse_job` and
  `parse_deadline` (server side), bounded by `RequestLimits`;
- a reply is accepted by `accept_solve_reply`, `accept_json_reply`, `WorkerStatus.from_dict`,
  `CancelReply.from_dict` and `error_from_reply` (client side).

All payloads are UTF-8 JSON sent with encoding `application/json`.
"""
from __future__ import annotations

import dataclasses
import enum
import json
import math
import uuid
from collections.abc import Collection, Mapping
from typing import Any

from synth.errors import SpecError, SynthError

from service import keys


class ErrorCode(enum.StrEnum):
    """Every value of an error reply's `"error"` field, and the client's own failures."""

    # sent by a server (docs/service.md, "Error replies")
    BAD_REQUEST = "bad_request"          # malformed request; `field` names what
    UNKNOWN_PROBLEM = "unknown_problem"  # not in the catalog
    TOO_LARGE = "too_large"              # payload over the limit; `size`, `limit`
    BUSY = "busy"                        # queue full; `queue_length`, `queue_limit`
    DEADLINE = "deadline"                # the request's deadline passed; `job`
    CANCELLED = "cancelled"              # synth/jobs/<job>/cancel was asked; `job`
    NOT_FOUND = "not_found"              # verify of a digest this server does not hold
    FORBIDDEN = "forbidden"              # cancel without the job's secret
    SOLVE_FAILED = "solve_failed"        # the kind raised something other than SpecError
    VERIFY_FAILED = "verify_failed"      # the verifier raised
    WORKER_CRASHED = "worker_crashed"    # the solver process died on its own
    UNAVAILABLE = "unavailable"          # the server is shutting down
    INTERNAL = "internal"                # a bug, caught so that the service goes on
    # raised by the client, never sent
    NO_LIVE_WORKER = "no_live_worker"    # zero replies: nobody reachable, or access denied
    TIMEOUT = "timeout"                  # Zenoh's own query timeout
    UNREACHABLE = "unreachable"          # the client's session could not open
    BAD_REPLY = "bad_reply"              # a reply that does not have the protocol's shape
    REJECTED = "rejected"                # an artifact or report that failed the client's proof
    UNKNOWN = "error"                    # an error reply that is not the protocol's JSON


# Codes after which the client asks the next worker in rendezvous order.
RETRY_ELSEWHERE = frozenset({ErrorCode.BUSY, ErrorCode.UNAVAILABLE})


class ServiceError(SynthError):
    """An error of the synthesis service, on either side of the wire.

    Parameters
    ----------
    error : str
        The error code, an `ErrorCode` value (a code this version does not know, from a newer
        server, is kept as the string it is). Stored as a plain string.
    detail : str
        One line for a person.
    **extra
        Further JSON fields of the error body (`field`, `job`, `size`, `limit`,
        `queue_length`, `queue_limit`).

    Notes
    -----
    On the wire: ``{"error": error, "detail": detail, **extra}`` sent with ``reply_err``, so
    that a client tells it from Zenoh's own timeout, whose error payload is the bare string
    ``Timeout``. It is a `synth.errors.SynthError`, so the CLI prints it as one line.
    """

    def __init__(self, error: str, detail: str, **extra: Any):
        self.error = str(error)
        self.detail = str(detail)
        self.extra = dict(extra)
        super().__init__(f"{self.error}: {self.detail}")

    def to_dict(self) -> dict:
        return {"error": self.error, "detail": self.detail, **self.extra}

    def to_bytes(self) -> bytes:
        return json.dumps(self.to_dict(), allow_nan=False).encode("utf-8")

    @classmethod
    def from_dict(cls, body: Mapping) -> "ServiceError":
        """The error of a JSON error body; `NotFoundError` for `not_found`."""
        extra = {k: v for k, v in body.items() if k not in ("error", "detail")}
        error, detail = str(body["error"]), str(body["detail"])
        subclass = NotFoundError if error == ErrorCode.NOT_FOUND else cls
        return subclass(error, detail, **extra)

    @classmethod
    def from_spec_error(cls, exc: SpecError) -> "ServiceError":
        """`bad_request` naming the field a `SpecError` names."""
        return cls(ErrorCode.BAD_REQUEST, str(exc), field=exc.field)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ServiceError) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.error, self.detail))


class NotFoundError(ServiceError):
    """No live worker holds the artifact, report or job asked for."""


class ServiceTimeoutError(ServiceError):
    """Zenoh's own query timeout expired before the server replied."""


class NoLiveWorkerError(ServiceError):
    """A query reached no synth worker: none is running or reachable, or access was denied."""

    def __init__(self, what: str):
        super().__init__(ErrorCode.NO_LIVE_WORKER, f"no live synth worker answered {what} (no server "
                         "reachable on the connected Zenoh network, or access denied)")


def error_from_reply(text: str) -> ServiceError:
    """The `ServiceError` an error reply's payload stands for.

    The protocol's JSON body gives its own code; Zenoh's bare ``Timeout`` gives
    `ServiceTimeoutError`; anything else is kept as code ``error`` with the text as detail.
    """
    try:
        body = json.loads(text)
        if isinstance(body, dict) and isinstance(body.get("error"), str) and "detail" in body:
            return ServiceError.from_dict(body)
    except ValueError:
        pass
    if text.strip().lower() == "timeout":
        return ServiceTimeoutError(ErrorCode.TIMEOUT, "Zenoh's query timeout expired before a reply")
    return ServiceError(ErrorCode.UNKNOWN, text)


# ----------------------------------------------------------------------------------------------
# requests
# ----------------------------------------------------------------------------------------------
JOB_PARAMETER = "job"
DEADLINE_PARAMETER = "deadline_s"


@dataclasses.dataclass(frozen=True)
class RequestLimits:
    """What a server accepts: the bounds every request is checked against when it is parsed.

    Attributes
    ----------
    max_payload_bytes : int
        Largest request payload; beyond it the reply is `too_large`.
    default_deadline_s : float
        Deadline of a request that names none.
    max_deadline_s : float
        Largest deadline a request may ask for.
    max_json_depth : int
        Deepest nesting of arrays and objects in a request body (a spec needs about 8).
    """
    max_payload_bytes: int = 1 << 20
    default_deadline_s: float = 600.0
    max_deadline_s: float = 3600.0
    max_json_depth: int = 32

    def __post_init__(self):
        if self.max_payload_bytes < 1:
            raise SpecError("max_payload_bytes", f"must be >= 1, got {self.max_payload_bytes}")
        if not 0 < self.default_deadline_s <= self.max_deadline_s:
            raise SpecError("default_deadline_s", f"must be in (0, {self.max_deadline_s}]")


def parse_job(value: str | None) -> str:
    """The `job` selector parameter, or a fresh id when the request names none."""
    if value is None:
        return uuid.uuid4().hex
    try:
        return keys.check_chunk(value, "job")
    except SpecError as exc:
        raise ServiceError.from_spec_error(exc) from None


def parse_deadline(value: str | None, limits: RequestLimits) -> float:
    """The `deadline_s` selector parameter in seconds, in (0, `limits.max_deadline_s`]."""
    if value is None:
        return limits.default_deadline_s
    try:
        deadline_s = float(value)
    except ValueError:
        deadline_s = math.nan
    if not 0 < deadline_s <= limits.max_deadline_s:
        raise ServiceError(ErrorCode.BAD_REQUEST, f"deadline_s: must be a number in (0, "
                           f"{limits.max_deadline_s}], got {value!r}", field="deadline_s")
    return deadline_s


def check_payload_size(size: int, limits: RequestLimits) -> None:
    """`too_large` for a payload over the limit: called with the length Zenoh reports, before
    the payload is copied out of Zenoh's buffer."""
    if size > limits.max_payload_bytes:
        raise ServiceError(ErrorCode.TOO_LARGE, f"payload of {size} bytes exceeds the limit "
                           f"of {limits.max_payload_bytes} bytes", size=size, limit=limits.max_payload_bytes)


_LONG_INTEGER_DIGITS = 18


def _parse_int(text: str) -> int | float:
    # An integer of thousands of digits would make int() raise (Python's digit limit) or hang;
    # beyond 18 digits it is read as the float it would become anyway (possibly inf, which the
    # kind then refuses as not finite, naming its field).
    return int(text) if len(text) <= _LONG_INTEGER_DIGITS else float(text)


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def load_json_body(payload: bytes, limits: RequestLimits, field: str = "payload") -> Any:
    """A request body as JSON, or `bad_request` naming `field`: malformed, not UTF-8, NaN or
    Infinity, nested deeper than `limits.max_json_depth` (also when the nesting is deep enough to
    exhaust Python's recursion), integers of any length (read as floats past 18 digits)."""
    try:
        body = json.loads(payload, parse_int=_parse_int, parse_constant=_refuse_constant)
    except RecursionError:
        raise ServiceError(ErrorCode.BAD_REQUEST, f"{field}: JSON nested deeper than "
                           f"{limits.max_json_depth} levels", field=field) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ServiceError(ErrorCode.BAD_REQUEST, f"{field}: malformed JSON: {exc}", field=field) from None
    depth = json_depth(body, limits.max_json_depth)
    if depth > limits.max_json_depth:
        raise ServiceError(ErrorCode.BAD_REQUEST, f"{field}: JSON nested deeper than "
                           f"{limits.max_json_depth} levels", field=field)
    return body


def json_depth(value: Any, stop_at: int) -> int:
    """How deeply arrays and objects nest in `value` (a scalar is 0); stops counting past
    `stop_at`. Iterative, so no nesting can exhaust the stack."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (list, dict)):
            deepest = max(deepest, depth)
            if depth > stop_at:
                return depth
            stack.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


# ----------------------------------------------------------------------------------------------
# the request attachment: who asks, the cancel secret, whether the requester is watched
# ----------------------------------------------------------------------------------------------
MAX_ATTACHMENT_BYTES = 1024
SECRET_BYTES = 32


def new_cancel_secret() -> str:
    """A fresh cancel secret (hex): only the requester knows it; the server keeps its sha256."""
    import secrets
    return secrets.token_hex(SECRET_BYTES)


def secret_sha256(secret: str) -> str:
    import hashlib
    return hashlib.sha256(secret.encode("ascii")).hexdigest()


@dataclasses.dataclass(frozen=True)
class RequestAttachment:
    """The attachment of a solve or verify query (JSON), all fields optional.

    Attributes
    ----------
    client : str or None
        The requester's own name for itself (our client sends its session zid). Used only to
        share the queue fairly between requesters; it is a claim, not an identity (see
        docs/security.md).
    cancel_secret_sha256 : str or None
        The sha256 of the secret sent as ``cancel_secret``; cancelling the job needs the secret.
    watched : bool
        ``watch: true``: the requester holds the liveliness token `synth/requests/<job>` while
        it waits; when the token goes, the request is dropped (and its task stopped if nobody
        else waits for it).
    """
    client: str | None = None
    cancel_secret_sha256: str | None = None
    watched: bool = False

    @staticmethod
    def to_bytes(client: str | None, cancel_secret: str | None, watch: bool) -> bytes:
        body: dict = {"watch": bool(watch)}
        if client is not None:
            body["client"] = client
        if cancel_secret is not None:
            body["cancel_secret"] = cancel_secret
        return json.dumps(body).encode("utf-8")


def parse_attachment(attachment: bytes | None) -> RequestAttachment:
    """The `RequestAttachment` of a query; `bad_request` (field ``attachment``) if malformed."""
    if not attachment:
        return RequestAttachment()

    def bad(reason: str) -> ServiceError:
        return ServiceError(ErrorCode.BAD_REQUEST, f"attachment: {reason}", field="attachment")

    if len(attachment) > MAX_ATTACHMENT_BYTES:
        raise bad(f"{len(attachment)} bytes, at most {MAX_ATTACHMENT_BYTES}")
    try:
        body = json.loads(attachment)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise bad("not JSON") from None
    if not isinstance(body, dict):
        raise bad("expected a JSON object")
    unknown = set(body) - {"client", "cancel_secret", "watch"}
    if unknown:
        raise bad(f"unknown field {sorted(unknown)[0]!r}")
    client = body.get("client")
    if client is not None:
        try:
            keys.check_chunk(client, "attachment.client")
        except SpecError as exc:
            raise ServiceError.from_spec_error(exc) from None
    secret = body.get("cancel_secret")
    if secret is not None and (not isinstance(secret, str) or len(secret) != 2 * SECRET_BYTES
                               or any(c not in "0123456789abcdef" for c in secret)):
        raise bad(f"cancel_secret must be {2 * SECRET_BYTES} lowercase hexadecimal digits")
    watch = body.get("watch", False)
    if not isinstance(watch, bool):
        raise bad("watch must be true or false")
    return RequestAttachment(client, secret_sha256(secret) if secret is not None else None, watch)


def json_bytes(body: Any) -> bytes:
    """A request or reply body as sent: UTF-8 JSON, no NaN or infinity."""
    return json.dumps(body, allow_nan=False).encode("utf-8")


def request_parameters(job: str, deadline_s: float) -> dict[str, str]:
    """The selector parameters of a solve or verify request (never request bodies: Zenoh does
    not escape parameters, so `a=b;c` would split)."""
    return {JOB_PARAMETER: keys.check_chunk(job, "job"), DEADLINE_PARAMETER: repr(float(deadline_s))}


@dataclasses.dataclass(frozen=True)
class SolveRequest:
    """A solve query as parsed from the wire, before the catalog is consulted.

    Attributes
    ----------
    problem : str
        The key's problem chunk: a catalog name, or ``custom``.
    body : dict or None
        Overrides of the catalog spec's top-level fields, or the full spec for ``custom``.
    job : str
        The job id (the client's, or a fresh one).
    deadline_s : float
        Seconds from arrival until the server gives up, queue time included.
    payload : bytes
        The payload as received (forwarded unchanged to the digest's owner).
    """
    problem: str
    body: dict | None
    job: str
    deadline_s: float
    payload: bytes

    @property
    def target(self) -> str | dict:
        """What `problems.catalog.resolve` takes first: the spec for ``custom``, else the name."""
        return self.body if self.problem == keys.CUSTOM else self.problem

    @property
    def overrides(self) -> dict | None:
        return None if self.problem == keys.CUSTOM else self.body

    def parameters(self) -> dict[str, str]:
        return request_parameters(self.job, self.deadline_s)


def parse_solve_request(key: str, parameters: Mapping[str, str], payload: bytes,
                        limits: RequestLimits, problems: Collection[str]) -> SolveRequest:
    """Check a solve query's key, parameters, size and JSON; raises `ServiceError`.

    Parameters
    ----------
    key : str
        The query's key expression, `synth/solve/<problem>` or
        `synth/workers/<zid>/solve/<problem>` (no wildcards).
    parameters : mapping
        The selector parameters (`job`, `deadline_s`); only `.get` is used.
    payload : bytes
        The query's payload, empty for none.
    limits : RequestLimits
    problems : collection of str
        The catalog's problem names.

    Notes
    -----
    The payload size is checked before the JSON is read (and by the server before the payload is
    copied out of Zenoh, `check_payload_size`); the JSON is read by `load_json_body`. A ``custom`` request needs a JSON
    object (the spec); a catalog request takes nothing or a JSON object (the overrides). The
    spec itself is validated later, by the kind (`synth.pipeline.normalise`).
    """
    envelope = parse_solve_envelope(key, parameters, len(payload), limits)
    body = read_solve_body(envelope.problem, payload, limits, problems)
    return SolveRequest(envelope.problem, body, envelope.job, envelope.deadline_s, bytes(payload))


@dataclasses.dataclass(frozen=True)
class SolveEnvelope:
    """What a solve query says outside its payload: the problem, the job id, the deadline."""
    problem: str
    job: str
    deadline_s: float

    def parameters(self) -> dict[str, str]:
        return request_parameters(self.job, self.deadline_s)


def parse_solve_envelope(key: str, parameters: Mapping[str, str], payload_size: int,
                         limits: RequestLimits) -> SolveEnvelope:
    """The key, the parameters and the payload's size of a solve query (no JSON is read)."""
    try:
        problem = keys.problem_of_solve_key(key)
    except SpecError as exc:
        raise ServiceError.from_spec_error(exc) from None
    job = parse_job(parameters.get(JOB_PARAMETER))
    deadline_s = parse_deadline(parameters.get(DEADLINE_PARAMETER), limits)
    check_payload_size(payload_size, limits)
    return SolveEnvelope(problem, job, deadline_s)


def target_and_overrides(problem: str, body: dict | None) -> tuple[str | dict | None, dict | None]:
    """What `problems.catalog.resolve` takes for a solve of `problem` with this body: the spec
    and no overrides for ``custom``, else the name and the body as overrides."""
    return (body, None) if problem == keys.CUSTOM else (problem, body)


def read_solve_body(problem: str, payload: bytes, limits: RequestLimits, problems: Collection[str]) -> dict | None:
    """The JSON body of a solve query for `problem`: the full spec (``custom``) or the overrides
    of a catalog problem (None for none); raises `ServiceError`."""
    check_payload_size(len(payload), limits)
    body = load_json_body(payload, limits) if payload.strip() else None
    if problem == keys.CUSTOM:
        if not isinstance(body, dict):
            raise ServiceError(ErrorCode.BAD_REQUEST, "payload: synth/solve/custom needs a full spec "
                               "as a JSON object", field="payload")
    elif problem not in problems:
        raise ServiceError(ErrorCode.UNKNOWN_PROBLEM, f"{problem!r} is not in the catalog; known: "
                           f"{', '.join(problems)} (or use synth/solve/custom)", field="problem")
    elif body is not None and not isinstance(body, dict):
        raise ServiceError(ErrorCode.BAD_REQUEST, "payload: overrides must be a JSON object", field="payload")
    return body


@dataclasses.dataclass(frozen=True)
class VerifyRequest:
    """A verify query: which stored artifact, under which job id, within which deadline."""
    problem: str
    digest: str
    job: str
    deadline_s: float


def parse_verify_request(key: str, parameters: Mapping[str, str], limits: RequestLimits) -> VerifyRequest:
    """Check `synth/verify/<problem>/<digest>` and its parameters; raises `ServiceError`."""
    try:
        artifact_key = keys.artifact_key_of(key, "verify")
    except SpecError as exc:
        raise ServiceError.from_spec_error(exc) from None
    return VerifyRequest(artifact_key.problem, artifact_key.digest,
                         parse_job(parameters.get(JOB_PARAMETER)),
                         parse_deadline(parameters.get(DEADLINE_PARAMETER), limits))


def parse_cancel_request(key: str) -> str:
    """The job id of `synth/jobs/<job>/cancel`; raises `ServiceError`."""
    try:
        return keys.job_of_cancel_key(key)
    except SpecError as exc:
        raise ServiceError.from_spec_error(exc) from None


def cancel_payload(secret: str | None) -> bytes:
    """The payload of a cancel query: ``{"secret": hex}``."""
    return json.dumps({"secret": secret}).encode("utf-8")


def parse_cancel_secret(payload: bytes | None) -> str | None:
    """The sha256 of the secret a cancel query carries (None when it carries none);
    `bad_request` (field ``secret``) when the payload is malformed."""
    if not payload:
        return None
    try:
        body = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError):
        body = None
    secret = body.get("secret") if isinstance(body, dict) else None
    if secret is None and isinstance(body, dict) and set(body) <= {"secret"}:
        return None
    if not isinstance(secret, str) or len(secret) != 2 * SECRET_BYTES or any(c not in "0123456789abcdef" for c in secret):
        raise ServiceError(ErrorCode.BAD_REQUEST, f"secret: a cancel payload is {{\"secret\": <{2 * SECRET_BYTES} "
                           "lowercase hexadecimal digits>}", field="secret")
    return secret_sha256(secret)


# ----------------------------------------------------------------------------------------------
# replies
# ----------------------------------------------------------------------------------------------
class Source(enum.StrEnum):
    """How a worker produced a reply."""
    STORE = "store"      # answered from its store
    SOLVED = "solved"    # the request started the solve
    JOINED = "joined"    # the same digest was in flight; the request waited for it


@dataclasses.dataclass(frozen=True)
class ReplyMeta:
    """The attachment of a successful solve or verify reply: who answered and how.

    A plain Zenoh client can ignore it. JSON: ``{"job", "worker", "source"}`` plus
    ``"solve_s"`` (seconds in the solver process) on a reply that a solve produced, and
    ``"signature"`` (`service.signing`) when the worker signs what it serves.
    """
    job: str
    worker: str | None
    source: str
    solve_s: float | None = None
    signature: dict | None = None

    def to_dict(self) -> dict:
        out = {"job": self.job, "worker": self.worker, "source": str(Source(self.source))}
        if self.solve_s is not None:
            out["solve_s"] = round(float(self.solve_s), 6)
        if self.signature is not None:
            out["signature"] = self.signature
        return out

    def to_bytes(self) -> bytes:
        return json.dumps(self.to_dict()).encode("utf-8")

    @classmethod
    def from_dict(cls, body: Mapping, default_job: str) -> "ReplyMeta":
        solve_s = body.get("solve_s")
        signature = body.get("signature")
        return cls(str(body.get("job", default_job)), body.get("worker"), body.get("source"),
                   float(solve_s) if isinstance(solve_s, (int, float)) else None,
                   signature if isinstance(signature, dict) else None)


def signature_attachment(signature: dict | None) -> bytes | None:
    """The attachment of a store reply or a publication: ``{"signature": ...}``, or None."""
    return json.dumps({"signature": signature}).encode("utf-8") if signature is not None else None


def signature_of_attachment(attachment: bytes | None) -> dict | None:
    """The signature object of any reply's attachment (None if there is none or it is unreadable)."""
    if not attachment or len(attachment) > 64 * MAX_ATTACHMENT_BYTES:
        return None
    try:
        body = json.loads(attachment)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    signature = body.get("signature") if isinstance(body, dict) else None
    return signature if isinstance(signature, dict) else None


@dataclasses.dataclass(frozen=True)
class ProgressEvent:
    """One event on `synth/jobs/<job>/progress`. JSON ``{"stage", "done", "total"}`` (the job
    is the key's)."""
    job: str
    stage: str
    done: int
    total: int

    def to_bytes(self) -> bytes:
        return json.dumps({"stage": self.stage, "done": int(self.done), "total": int(self.total)}).encode("utf-8")

    @classmethod
    def from_bytes(cls, job: str, payload: bytes) -> "ProgressEvent":
        body = json.loads(payload)
        return cls(job, str(body["stage"]), int(body["done"]), int(body["total"]))


class ProgressStage(enum.StrEnum):
    """The stages the server itself publishes; a kind's own stages come in between."""
    QUEUED = "queued"
    JOINED = "joined"
    SOLVING = "solving"
    VERIFYING = "verifying"
    DONE = "done"
    FAILED = "failed"


@dataclasses.dataclass(frozen=True)
class CancelReply:
    """The reply to `synth/jobs/<job>/cancel` by the server that held the job.

    Attributes
    ----------
    job : str
    state : str
        The job's state when it was cancelled (``queued``, ``solving``, ``verifying``).
    stopped : str or None
        ``pending`` (the task left the queue), ``running`` (its process was killed) or None
        (another job id still waits for the task, which goes on).
    worker : str
        The zid of the server.
    """
    job: str
    state: str
    stopped: str | None
    worker: str | None
    cancelled: bool = True

    def to_dict(self) -> dict:
        return {"job": self.job, "cancelled": self.cancelled, "state": self.state,
                "stopped": self.stopped, "worker": self.worker}

    def to_bytes(self) -> bytes:
        return json.dumps(self.to_dict()).encode("utf-8")

    @classmethod
    def from_dict(cls, body: Mapping) -> "CancelReply":
        return cls(str(body["job"]), str(body["state"]), body.get("stopped"), body.get("worker"),
                   bool(body.get("cancelled", True)))


@dataclasses.dataclass(frozen=True)
class WorkerStatus:
    """The reply to `synth/workers/<zid>/status`.

    Attributes
    ----------
    zid : str
    workers : int
        Solver processes.
    queue_length, queue_limit : int
        Tasks waiting for a process, and how many may wait before `busy`.
    running : int
        Tasks a process is running. (Which jobs they are is nobody else's business: job ids are
        not shown to anyone who asks.)
    jobs : int
        Tasks in flight (queued or running).
    stored : int
        Artifacts in the store.
    processes_started : int
        Solver processes started since the server started (one more after each kill).
    counters : dict of str to int
        ``solved``, ``store_hits``, ``joined``, ``busy``, ``errors``, ``published``,
        ``deadline``, ``cancelled``, ``forwarded``, ``rejected``, ``abandoned``, ...

    Nothing private: no store path, no job ids, no client names.
    """
    zid: str
    workers: int
    queue_length: int
    queue_limit: int
    running: int
    jobs: int
    stored: int
    processes_started: int
    counters: dict[str, int]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_bytes(self) -> bytes:
        return json.dumps(self.to_dict()).encode("utf-8")

    @classmethod
    def from_dict(cls, body: Mapping) -> "WorkerStatus":
        """The status of a JSON body; `ServiceError` `bad_reply` if a field is missing."""
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in body]
        if missing:
            raise ServiceError(ErrorCode.BAD_REPLY, f"worker status lacks {', '.join(missing)}")
        return cls(**{n: body[n] for n in names})


def accept_json_reply(payload: bytes, what: str) -> Any:
    """The JSON of a successful reply; `ServiceError` `bad_reply` if it is not JSON."""
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ServiceError(ErrorCode.BAD_REPLY, f"{what}: the reply is not JSON: {exc}") from None


def accept_artifact(payload: bytes):
    """The artifact a reply (or a publication) carries, checked.

    Read by `synth.artifact.Artifact.from_json`, which checks the schema and that the digest
    is the sha256 of the spec; a payload that fails is `bad_reply`. This is the shape only:
    `service.trust.prove_artifact` adds the digest asked for, the signature and the
    certificate re-check before a client trusts the numbers.
    """
    from synth.artifact import Artifact

    try:
        return Artifact.from_json(payload.decode("utf-8"))
    except (SpecError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ServiceError(ErrorCode.BAD_REPLY, f"the reply is not a valid artifact: {exc}") from None


def accept_solve_reply(payload: bytes, attachment: bytes | None, job: str):
    """The artifact (`accept_artifact`) and `ReplyMeta` of a successful solve reply; a missing
    or unreadable attachment gives a `ReplyMeta` of `job` with no worker or source."""
    artifact = accept_artifact(payload)
    meta: dict = {}
    if attachment is not None:
        try:
            meta = json.loads(attachment)
        except ValueError:
            meta = {}
    if not isinstance(meta, dict):
        meta = {}
    return artifact, ReplyMeta.from_dict(meta, job)
