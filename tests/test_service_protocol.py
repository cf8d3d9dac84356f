"""The service's wire protocol, `service.protocol`, without a network: error bodies, request
parsing (every refusal names its code and field), reply shapes and their acceptance."""
from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from service import protocol
from service.protocol import (CancelReply, ErrorCode, NoLiveWorkerError, NotFoundError, ProgressEvent,
                              ReplyMeta, RequestLimits, ServiceError, ServiceTimeoutError, WorkerStatus)
from synth.errors import SpecError, SynthError

ROOT = Path(__file__).resolve().parents[1]
LIMITS = RequestLimits(max_payload_bytes=100, default_deadline_s=60.0, max_deadline_s=600.0)
PROBLEMS = ("hinf-sf-4state", "zasadzinski-2dof")


# -- one ServiceError -------------------------------------------------------------------------------
def test_there_is_one_service_error_and_client_and_server_use_it():
    from service import client, server
    assert client.ServiceError is server.ServiceError is protocol.ServiceError
    assert issubclass(ServiceError, SynthError)   # the CLI prints it as one line
    defined = [(path.name, node.name) for path in sorted((ROOT / "service").glob("*.py"))
               for node in ast.walk(ast.parse(path.read_text())) if isinstance(node, ast.ClassDef)
               and node.name == "ServiceError"]
    assert defined == [("protocol.py", "ServiceError")]


def test_an_error_body_round_trips():
    error = ServiceError(ErrorCode.BUSY, "3 tasks wait", queue_length=3, queue_limit=3)
    body = json.loads(error.to_bytes())
    assert body == {"error": "busy", "detail": "3 tasks wait", "queue_length": 3, "queue_limit": 3}
    again = protocol.error_from_reply(error.to_bytes().decode())
    assert again == error and type(again) is ServiceError and again.error == "busy"
    assert str(again) == "busy: 3 tasks wait"


def test_error_replies_are_told_apart():
    assert isinstance(protocol.error_from_reply('{"error": "not_found", "detail": "no"}'), NotFoundError)
    timeout = protocol.error_from_reply("Timeout")          # Zenoh's own timeout: a bare string
    assert isinstance(timeout, ServiceTimeoutError) and timeout.error == ErrorCode.TIMEOUT
    other = protocol.error_from_reply("something else")
    assert other.error == ErrorCode.UNKNOWN and other.detail == "something else"
    newer = protocol.error_from_reply('{"error": "quota", "detail": "over", "limit": 2}')
    assert newer.error == "quota" and newer.extra == {"limit": 2}   # a code this version lacks
    assert NoLiveWorkerError("synth/solve/x").error == ErrorCode.NO_LIVE_WORKER


def test_a_spec_error_becomes_bad_request_naming_the_field():
    error = ServiceError.from_spec_error(SpecError("B1", "must have 4 rows"))
    assert error.to_dict() == {"error": "bad_request", "detail": "B1: must have 4 rows", "field": "B1"}


# -- requests -----------------------------------------------------------------------------------------
def parse(key="synth/solve/hinf-sf-4state", parameters=None, payload=b""):
    return protocol.parse_solve_request(key, parameters or {}, payload, LIMITS, PROBLEMS)


def test_a_solve_request_is_parsed():
    request = parse(parameters={"job": "j-1", "deadline_s": "2.5"}, payload=b'{"gamma": 2}')
    assert (request.problem, request.body, request.job, request.deadline_s) == ("hinf-sf-4state", {"gamma": 2}, "j-1", 2.5)
    assert request.target == "hinf-sf-4state" and request.overrides == {"gamma": 2}
    assert request.parameters() == {"job": "j-1", "deadline_s": "2.5"}
    custom = parse("synth/workers/abc/solve/custom", payload=b'{"kind": "x"}')
    assert custom.target == {"kind": "x"} and custom.overrides is None
    default = parse()
    assert default.body is None and default.deadline_s == 60.0 and len(default.job) == 32   # a fresh id


@pytest.mark.parametrize("key, parameters, payload, error, field", [
    ("synth/solve/*", {}, b"", "bad_request", "problem"),
    ("synth/solve/a/b", {}, b"", "bad_request", "key_expr"),
    ("synth/solve/nope", {}, b"", "unknown_problem", "problem"),
    ("synth/solve/hinf-sf-4state", {"job": "a/b"}, b"", "bad_request", "job"),
    ("synth/solve/hinf-sf-4state", {"deadline_s": "0"}, b"", "bad_request", "deadline_s"),
    ("synth/solve/hinf-sf-4state", {"deadline_s": "601"}, b"", "bad_request", "deadline_s"),
    ("synth/solve/hinf-sf-4state", {"deadline_s": "nan"}, b"", "bad_request", "deadline_s"),
    ("synth/solve/hinf-sf-4state", {}, b"{not json", "bad_request", "payload"),
    ("synth/solve/hinf-sf-4state", {}, b"[1]", "bad_request", "payload"),
    ("synth/solve/custom", {}, b"", "bad_request", "payload"),
    ("synth/solve/custom", {}, b'"text"', "bad_request", "payload"),
    ("synth/solve/custom", {}, b"{" + b" " * 200 + b"}", "too_large", None),
])
def test_a_bad_solve_request_is_refused_with_its_code_and_field(key, parameters, payload, error, field):
    with pytest.raises(ServiceError) as info:
        parse(key, parameters, payload)
    assert info.value.error == error and info.value.extra.get("field") == field
    if error == "too_large":
        assert info.value.extra == {"size": 202, "limit": 100}


def test_the_size_is_checked_before_the_json_is_read():
    with pytest.raises(ServiceError) as info:
        parse(payload=b"{" * 101)
    assert info.value.error == "too_large"
    with pytest.raises(ServiceError) as info:
        protocol.check_payload_size(256 << 20, LIMITS)   # the length Zenoh reports, nothing copied
    assert info.value.error == "too_large" and info.value.extra == {"size": 256 << 20, "limit": 100}


@pytest.mark.parametrize("payload, reason", [
    (b"[" * 40 + b"]" * 40, "nested deeper"),                 # deeper than the limit of 32
    (b"[" * 100000 + b"]" * 100000, "nested deeper"),         # deep enough to exhaust the recursion
    (b'{"gamma": NaN}', "NaN is not JSON"),
    (b'{"gamma": Infinity}', "Infinity is not JSON"),
    (b'{"gamma": 1', "malformed JSON"),
    (b'\xff\xfe', "malformed JSON"),
])
def test_malformed_json_bodies_are_bad_requests_naming_the_payload(payload, reason):
    limits = RequestLimits(max_payload_bytes=1 << 20)
    with pytest.raises(ServiceError) as info:
        protocol.parse_solve_request("synth/solve/custom", {}, payload, limits, ["hinf-sf-4state"])
    assert info.value.error == "bad_request" and info.value.extra["field"] == "payload"
    assert reason in info.value.detail


def test_integers_of_thousands_of_digits_are_read_as_the_floats_they_are():
    limits = RequestLimits(max_payload_bytes=1 << 20)
    body = protocol.load_json_body(b'{"a": ' + b"9" * 5000 + b', "b": -' + b"1" * 30 + b', "c": 12}', limits)
    assert body == {"a": float("inf"), "b": -1.1111111111111111e29, "c": 12}
    assert protocol.json_depth({"a": [[1], {"b": []}]}, 32) == 4 and protocol.json_depth(3, 32) == 0


def test_the_request_attachment_is_parsed_and_its_secret_kept_as_a_hash():
    secret = protocol.new_cancel_secret()
    attachment = protocol.parse_attachment(protocol.RequestAttachment.to_bytes("c1", secret, True))
    assert attachment.client == "c1" and attachment.watched
    assert attachment.cancel_secret_sha256 == protocol.secret_sha256(secret) != secret
    assert protocol.parse_attachment(None) == protocol.RequestAttachment()
    for bad in (b"x" * 2000, b"[1]", b'{"client": "a/b"}', b'{"cancel_secret": "short"}', b'{"other": 1}',
                b'{"watch": "yes"}'):
        with pytest.raises(ServiceError) as info:
            protocol.parse_attachment(bad)
        assert info.value.error == "bad_request" and info.value.extra["field"].startswith("attachment")
    assert protocol.parse_cancel_secret(protocol.cancel_payload(secret)) == protocol.secret_sha256(secret)
    assert protocol.parse_cancel_secret(None) is None
    with pytest.raises(ServiceError) as info:
        protocol.parse_cancel_secret(b'{"secret": "guess"}')
    assert info.value.extra["field"] == "secret"


def test_verify_and_cancel_requests_are_parsed():
    digest = "a" * 64
    verify = protocol.parse_verify_request(f"synth/verify/p/{digest}", {"deadline_s": "9"}, LIMITS)
    assert (verify.problem, verify.digest, verify.deadline_s) == ("p", digest, 9.0)
    with pytest.raises(ServiceError) as info:
        protocol.parse_verify_request("synth/verify/p/xyz", {}, LIMITS)
    assert info.value.extra["field"] == "digest"
    assert protocol.parse_cancel_request("synth/jobs/j1/cancel") == "j1"
    with pytest.raises(ServiceError):
        protocol.parse_cancel_request("synth/jobs/*/cancel")


def test_request_limits_are_checked():
    with pytest.raises(SpecError) as info:
        RequestLimits(default_deadline_s=700.0, max_deadline_s=600.0)
    assert info.value.field == "default_deadline_s"
    with pytest.raises(SpecError):
        RequestLimits(max_payload_bytes=0)


# -- replies ------------------------------------------------------------------------------------------
def test_reply_shapes_round_trip():
    meta = ReplyMeta("j1", "w1", "solved", 0.1234567)
    assert json.loads(meta.to_bytes()) == {"job": "j1", "worker": "w1", "source": "solved", "solve_s": 0.123457}
    assert json.loads(ReplyMeta("j1", "w1", "store").to_bytes()) == {"job": "j1", "worker": "w1", "source": "store"}
    assert ReplyMeta.from_dict(json.loads(meta.to_bytes()), "x") == ReplyMeta("j1", "w1", "solved", 0.123457)
    event = ProgressEvent("j1", "minimise gamma", 0, 2)
    assert json.loads(event.to_bytes()) == {"stage": "minimise gamma", "done": 0, "total": 2}
    assert ProgressEvent.from_bytes("j1", event.to_bytes()) == event
    cancel = CancelReply("j1", "solving", "running", "w1")
    assert json.loads(cancel.to_bytes()) == {"job": "j1", "cancelled": True, "state": "solving",
                                             "stopped": "running", "worker": "w1"}
    assert CancelReply.from_dict(json.loads(cancel.to_bytes())) == cancel
    status = WorkerStatus("w1", 2, 0, 32, 0, 0, 5, 2, {"solved": 1})
    assert WorkerStatus.from_dict(json.loads(status.to_bytes())) == status
    assert set(json.loads(status.to_bytes())) == {"zid", "workers", "queue_length", "queue_limit", "running",
                                                  "jobs", "stored", "processes_started", "counters"}
    signed = ReplyMeta("j1", "w1", "store", signature={"alg": "ed25519", "key": "k", "sig": "s"})
    assert ReplyMeta.from_dict(json.loads(signed.to_bytes()), "x") == signed


def test_a_reply_without_the_protocols_shape_is_bad_reply():
    with pytest.raises(ServiceError) as info:
        WorkerStatus.from_dict({"zid": "w1"})
    assert info.value.error == ErrorCode.BAD_REPLY and "queue_length" in info.value.detail
    with pytest.raises(ServiceError) as info:
        protocol.accept_artifact(b'{"schema": "synth.controller/1"}')
    assert info.value.error == ErrorCode.BAD_REPLY
    with pytest.raises(ServiceError) as info:
        protocol.accept_json_reply(b"\xff", "status")
    assert info.value.error == ErrorCode.BAD_REPLY


def test_a_solve_reply_is_accepted_with_its_attachment():
    from problems.catalog import solve
    artifact = solve("hinf-sf-4state")
    payload = (artifact.to_json() + "\n").encode()
    accepted, meta = protocol.accept_solve_reply(payload, ReplyMeta("j1", "w1", "joined", 1.0).to_bytes(), "j0")
    assert accepted.digest == artifact.digest and meta == ReplyMeta("j1", "w1", "joined", 1.0)
    _, bare = protocol.accept_solve_reply(payload, None, "j0")      # a plain queryable's reply
    assert bare == ReplyMeta("j0", None, None, None)
    tampered = json.loads(payload)
    tampered["spec"]["A"][0][0] += 1.0                                # the digest no longer matches
    with pytest.raises(ServiceError) as info:
        protocol.accept_solve_reply(json.dumps(tampered).encode(), None, "j0")
    assert info.value.error == ErrorCode.BAD_REPLY
