"""Zenoh's own mutual TLS and access control in front of the service: a secured router (`synth
serve` with `--tls-*` and `--authorised-worker`), a real authorised second worker, a real
unauthorised worker (a `synth serve` whose certificate is signed by the same CA but whose common
name is not authorised), a hand-made hostile session with that certificate, and clients.

What must be shown: the unauthorised session's queryables receive no query and its puts reach
no subscriber; its liveliness tokens are never seen; the authorised second worker still serves;
a party without a certificate of the CA cannot even connect. A control run with TLS but without
the access-control list shows the same hostile queryable being asked (so the tests can fail).

No sleeps: a Zenoh `get` ends once every queryable it was routed to has answered, so a queryable
that is not asked by the time the get returns never will be for that get; "no put arrived" is
judged after a later publication by an authorised worker has arrived on the same subscriber
(the router forwards a session's messages in order, and one subscriber's link in order).
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from service import keys, protocol
from service.client import ServiceError, SynthClient
from service.config import ServeOptions, TlsFiles, zenoh_config
from service.pki import make_test_pki
from service.process import REPO_ROOT, ServeProcess, free_port
from service.server import SynthServer
from service.trust import prove_artifact

from test_hostile import FakeWorker, destabilising, forged_for, variant
from test_service import PATIENCE_S, Collector, wait_until

PROBLEM = "hinf-sf-4state"
SYNTH = str(Path(sys.executable).parent / "synth")
WORKER, CLIENT, INTRUDER = "synth-worker-2", "synth-client-1", "synth-intruder"


def tls_of(pki, name: str) -> TlsFiles:
    ident = pki.identity(name)
    return TlsFiles(pki.ca, ident.certificate, ident.private_key)


def tls_args(pki, name: str) -> list[str]:
    tls = tls_of(pki, name)
    return ["--tls-ca", str(tls.ca), "--tls-cert", str(tls.certificate), "--tls-key", str(tls.private_key)]


def TlsSession(endpoint: str, tls: TlsFiles):
    """A plain zenoh-python client session with one identity of the PKI (what an attacker writes)."""
    import zenoh
    return zenoh.open(zenoh_config((), (endpoint,), tls=tls))


class TlsFakeWorker(FakeWorker):
    """`test_hostile.FakeWorker` over a TLS session with the given identity."""

    def __init__(self, endpoint: str, tls: TlsFiles, zid: str, payload: bytes, keys_answered: tuple[str, ...]):
        super().__init__(endpoint, zid, payload, keys_answered, session=TlsSession(endpoint, tls))


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_test_pki(tmp_path_factory.mktemp("pki"), workers=(WORKER,), clients=(CLIENT,),
                         intruders=(INTRUDER,))


@pytest.fixture(scope="module")
def network(pki, tmp_path_factory):
    """The secured router (a worker itself), the authorised second worker and the real
    unauthorised worker, as `synth serve` processes."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = ServeProcess(tmp_path_factory.mktemp("router"), listen=(endpoint,), command=(SYNTH,), extra_args=(
        *tls_args(pki, "synth-router"), "--authorised-worker", WORKER,
        "--signing-key", str(pki.signing_key("synth-router"))))
    worker = ServeProcess(tmp_path_factory.mktemp("worker"), connect=(endpoint,), command=(SYNTH,), extra_args=(
        *tls_args(pki, WORKER), "--signing-key", str(pki.signing_key(WORKER))))
    intruder = ServeProcess(tmp_path_factory.mktemp("intruder"), connect=(endpoint,), command=(SYNTH,),
                            extra_args=tuple(tls_args(pki, INTRUDER)))
    started = []
    try:
        for server in (router, worker, intruder):
            server.start()
            started.append(server)
        yield {"endpoint": endpoint, "router": router, "worker": worker, "intruder": intruder}
    finally:
        for server in reversed(started):
            server.close()


@pytest.fixture
def client(pki, network):
    trusted = [pki.public_key("synth-router"), pki.public_key(WORKER)]
    with SynthClient((network["endpoint"],), tls=tls_of(pki, CLIENT), trusted_keys=trusted) as c:
        assert wait_until(lambda: len(c.worker_ids()) == 2)
        yield c


def test_only_authorised_workers_are_seen(network, client):
    assert client.worker_ids() == sorted([network["router"].zid, network["worker"].zid])
    assert network["intruder"].zid not in client.worker_ids()
    assert "tls=on acl=on" in network["router"].ready_line


def test_unauthorised_queryables_receive_no_query_and_the_second_worker_serves(pki, network, client):
    endpoint, worker_zid = network["endpoint"], network["worker"].zid
    digest, forged = forged_for(variant(20))
    with TlsFakeWorker(endpoint, tls_of(pki, INTRUDER), "f" * 32, forged,
                       ("synth/workers/{zid}/solve/**", "synth/solve/**", "synth/controllers/**",
                        "synth/verify/**", "synth/jobs/*/cancel", "synth/workers/{zid}/status")) as hostile:
        assert "f" * 32 not in client.worker_ids()
        served = {}
        for i in range(20, 26):   # specs spread over both workers by the rendezvous rule
            result = client.solve(PROBLEM, variant(i), deadline_s=PATIENCE_S)
            served[result.worker] = result
            assert result.signer is not None and not result.rejected
        # the authorised second worker served some of them, signed with its key
        assert worker_zid in served and served[worker_zid].signer is not None
        assert client.solve(PROBLEM, variant(26), worker=worker_zid, deadline_s=PATIENCE_S).worker == worker_zid
        stored = client.get(f"synth/controllers/{PROBLEM}/**")
        assert len(stored) >= 7
        report = client.verify(PROBLEM, stored[0].digest, deadline_s=PATIENCE_S)
        assert report["digest"] == stored[0].digest
        with pytest.raises(ServiceError):
            client.cancel("nobody-1")
        # a plain session of an authorised client on the shared key and a browsing selector
        with TlsSession(endpoint, tls_of(pki, CLIENT)) as session:
            (reply,) = list(session.get(keys.solve_key(PROBLEM), payload=json.dumps(variant(20)).encode(),
                                        timeout=PATIENCE_S))
            assert prove_artifact(reply.ok.payload.to_bytes(), expected_digest=digest).margin < 0
            list(session.get("synth/**", timeout=PATIENCE_S))
        assert hostile.queries == []
    # the real unauthorised worker was never asked either: it solved and stored nothing
    assert not list(network["intruder"].store_dir.glob("*.json"))


def test_unauthorised_puts_reach_no_subscriber(pki, network, client):
    endpoint = network["endpoint"]
    digest, forged = forged_for(variant(30))
    seen = Collector()
    subscriber = client.session.declare_subscriber("synth/**", seen)
    try:
        with TlsSession(endpoint, tls_of(pki, INTRUDER)) as hostile:
            hostile.put(keys.controller_key(PROBLEM, digest), forged)
            hostile.put(keys.progress_key("some-job"), b'{"stage": "done", "done": 1, "total": 1}')
            hostile.liveliness().declare_token(keys.worker_token_key("e" * 32))
            # a query after the puts: when it returns, the router has handled the puts (one link, in order)
            list(hostile.get(keys.worker_status_key(network["router"].zid), timeout=PATIENCE_S))
            # a publication by an authorised worker after that, on the same subscriber
            result = client.solve(PROBLEM, variant(31), deadline_s=PATIENCE_S)
            key = keys.controller_key(PROBLEM, result.artifact.digest)
            assert seen.wait_for(lambda s: any(k == key for k, _, _ in s))
    finally:
        subscriber.undeclare()
    assert not [k for k, payload, _ in seen.samples if payload == forged or k.endswith("some-job/progress")]
    assert "e" * 32 not in client.worker_ids()


def test_synth_request_with_tls_flags(pki, network, tmp_path):
    out = tmp_path / "a.json"
    done = subprocess.run([SYNTH, "request", PROBLEM, "--connect", network["endpoint"], *tls_args(pki, CLIENT),
                           "--trust-key", str(pki.public_key("synth-router")),
                           "--trust-key", str(pki.public_key(WORKER)), "--out", str(out)],
                          capture_output=True, text=True, timeout=PATIENCE_S, cwd=REPO_ROOT)
    assert done.returncode == 0, done.stderr
    assert "signed by" in done.stdout and json.loads(out.read_text())["status"] == "optimal"


def test_a_party_without_a_certificate_of_the_ca_cannot_connect(network, tmp_path):
    other = make_test_pki(tmp_path / "other", workers=(), clients=("stranger",), intruders=())
    for tls in (TlsFiles(other.ca, other.clients[0].certificate, other.clients[0].private_key), None):
        connect = network["endpoint"] if tls is not None else network["endpoint"].replace("tls/", "tcp/")
        with pytest.raises(ServiceError) as info:
            SynthClient((connect,), tls=tls)
        assert info.value.error == "unreachable"


def test_control_without_access_control_the_hostile_queryable_is_asked(pki, tmp_path):
    """The same hostile session against a router with TLS but no access-control list: its
    queryable is asked. (So the tests above show the ACL at work, not a test that cannot fail.)"""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    options = ServeOptions(tmp_path, listen=(endpoint,), workers=1, tls=tls_of(pki, "synth-router"))
    with SynthServer(options):
        with TlsFakeWorker(endpoint, tls_of(pki, INTRUDER), "f" * 32, b"{}", ("synth/controllers/**",)) as hostile:
            with SynthClient((endpoint,), tls=tls_of(pki, CLIENT)) as client:
                assert "f" * 32 in client.worker_ids()
                client.get()
            assert hostile.queries == ["synth/controllers/**"]
