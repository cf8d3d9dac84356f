"""How a server runs (`ServeOptions`) and the Zenoh session configuration of servers and clients:
endpoints, mutual TLS (`TlsFiles`) and the access-control list that admits only authorised
workers (`access_control`).

zenoh is imported inside `zenoh_config` only, so that importing this module (for the options)
loads no Zenoh.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import json
import os
from pathlib import Path

from synth.errors import SpecError

from service.protocol import RequestLimits

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_MAX_PAYLOAD_BYTES = 1 << 20   # 1 MiB


def default_workers() -> int:
    """Solver processes by default: one per core, at most four."""
    return max(1, min(4, os.cpu_count() or 1))


@dataclasses.dataclass(frozen=True)
class TlsFiles:
    """The PEM files of one Zenoh identity for mutual TLS.

    Attributes
    ----------
    ca : Path
        The certificate authority that signs every party (the peer's certificate must chain to it).
    certificate, private_key : Path
        This party's certificate (its common name is its identity in the access-control list)
        and key.
    """
    ca: Path
    certificate: Path
    private_key: Path

    def __post_init__(self):
        for name in ("ca", "certificate", "private_key"):
            path = Path(getattr(self, name))
            if not path.is_file():
                raise SpecError(f"tls_{name}", f"no such file {str(path)!r}")
            object.__setattr__(self, name, path)

    @classmethod
    def from_options(cls, ca, certificate, private_key) -> "TlsFiles | None":
        """None when none of the three is given; SpecError when only some are."""
        given = [x is not None for x in (ca, certificate, private_key)]
        if not any(given):
            return None
        if not all(given):
            raise SpecError("tls", "mutual TLS needs all three of --tls-ca, --tls-cert and --tls-key")
        return cls(Path(ca), Path(certificate), Path(private_key))

    def zenoh_json(self) -> dict:
        """`transport/link/tls`: the same identity for links this party accepts and opens, the
        peer's certificate required (mTLS) and its name checked against the endpoint."""
        return {"root_ca_certificate": str(self.ca), "enable_mtls": True, "verify_name_on_connect": True,
                "listen_certificate": str(self.certificate), "listen_private_key": str(self.private_key),
                "connect_certificate": str(self.certificate), "connect_private_key": str(self.private_key)}


# Zenoh 1.x access-control message kinds.
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def access_control(authorised_workers: tuple[str, ...] | list[str], clients: tuple[str, ...] | None = None) -> dict:
    """The `access_control` block of a router that admits only authorised workers.

    Parameters
    ----------
    authorised_workers : sequence of str
        Certificate common names of the workers: they may do anything under `synth/**`
        (declare the worker tokens and queryables, reply, publish artifacts and progress).
    clients : sequence of str, optional
        Certificate common names allowed to use the service as clients; None: every party
        with a certificate of the CA (any TLS link) is a client.

    Returns
    -------
    dict
        Default deny. A client may query every service key, subscribe to artifacts and
        progress, read worker liveliness, and hold its own request token
        `synth/requests/<job>`; it may not declare a queryable, a worker token, or publish
        anything. Measured with zenoh-python 1.10.2 (tests/test_tls.py): a denied declaration
        never reaches the router, so an unauthorised queryable receives no query and its puts
        reach no subscriber.
    """
    if not authorised_workers:
        raise SpecError("authorised_workers", "name at least one worker certificate (common name)")
    client_subject = ({"id": "clients", "cert_common_names": list(clients)} if clients
                      else {"id": "clients", "link_protocols": ["tls"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "worker", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": _ALL_MESSAGES, "key_exprs": ["synth/**"]},
            {"id": "client-asks", "permission": "allow", "flows": ["ingress"],
             "messages": ["query", "declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": ["synth/**"]},
            {"id": "client-request-token", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": ["synth/requests/*"]},
            {"id": "client-receives", "permission": "allow", "flows": ["egress"],
             "messages": ["reply", "put", "delete", "liveliness_token"], "key_exprs": ["synth/**"]},
        ],
        "subjects": [{"id": "workers", "cert_common_names": list(authorised_workers)}, client_subject],
        "policies": [{"rules": ["worker"], "subjects": ["workers"]},
                     {"rules": ["client-asks", "client-request-token", "client-receives"], "subjects": ["clients"]}],
    }


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a Zenoh locator (`tcp/127.0.0.1:7447`, `tls/[::1]:7447`) names a loopback address."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def listen_warnings(listen: tuple[str, ...], tls: "TlsFiles | None", config_file: Path | None,
                    authorised_workers: tuple[str, ...]) -> list[str]:
    """What `synth serve` warns about before it listens (docs/security.md)."""
    exposed = [e for e in listen if not is_loopback_endpoint(e)]
    if not exposed:
        return []
    plain = [e for e in exposed if not e.startswith(("tls/", "quic/"))]
    warnings = []
    if plain and tls is None and config_file is None:
        warnings.append(f"listening beyond loopback on {', '.join(plain)} without TLS: anyone who reaches "
                        "it can declare fake workers and publish artifacts (clients still prove "
                        "every artifact); use --tls-ca/--tls-cert/--tls-key with --authorised-worker")
    elif tls is not None and not authorised_workers and config_file is None:
        warnings.append(f"listening beyond loopback on {', '.join(exposed)} with TLS but no access control: "
                        "any party with a certificate of the CA may act as a worker; add --authorised-worker")
    return warnings


DEFAULT_CLIENT_SHARE = 8    # requests of one client that may wait at once; more get `busy`


@dataclasses.dataclass(frozen=True)
class ServeOptions:
    """How to run one server. Endpoints are Zenoh locators such as `tcp/127.0.0.1:7447`.

    The resource bounds are all here: `workers` (processes), `queue_limit` (tasks that may wait
    for one; beyond it `busy`), `client_share` (of those, how many one client's requests may
    have created), `memory_mib` and `cpu_s_per_task` (each solver process), `intake_threads`
    and `intake_pending` (the bounded pool that parses requests off Zenoh's callback threads),
    `max_payload_bytes`, `default_deadline_s` and `max_deadline_s` (`limits`, checked when a
    request is parsed). Security: `tls` (mutual TLS), `authorised_workers` (the access-control
    list, with `tls`), `signing_key` (sign what this worker serves), `trusted_keys` (accept a
    relayed answer only if one of these signed it).
    """
    store_dir: Path
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config_file: Path | None = None
    workers: int = dataclasses.field(default_factory=default_workers)
    queue_limit: int = 32
    client_share: int | None = DEFAULT_CLIENT_SHARE
    max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES
    default_deadline_s: float = 600.0
    max_deadline_s: float = 3600.0
    memory_mib: int | None = 4096
    cpu_s_per_task: float | None = 3600.0
    intake_threads: int = 2
    intake_pending: int = 16
    tls: TlsFiles | None = None
    authorised_workers: tuple[str, ...] = ()
    signing_key: Path | None = None
    trusted_keys: tuple[Path, ...] = ()

    def __post_init__(self):
        if self.workers < 1:
            raise SpecError("workers", f"must be >= 1, got {self.workers}")
        if self.queue_limit < 0:
            raise SpecError("queue_limit", f"must be >= 0, got {self.queue_limit}")
        if self.client_share is not None and self.client_share < 1:
            raise SpecError("client_share", f"must be >= 1, got {self.client_share}")
        if self.intake_threads < 1 or self.intake_pending < 1:
            raise SpecError("intake_threads", "the intake pool needs at least one thread and one place")
        if self.authorised_workers and self.tls is None:
            raise SpecError("authorised_workers", "access control by certificate needs mutual TLS "
                            "(--tls-ca, --tls-cert, --tls-key)")
        self.limits   # checks the request limits
        self.process_limits

    @property
    def limits(self) -> RequestLimits:
        return RequestLimits(self.max_payload_bytes, self.default_deadline_s, self.max_deadline_s)

    @property
    def process_limits(self):
        from service.pool import ProcessLimits
        try:
            return ProcessLimits(self.memory_mib, self.cpu_s_per_task)
        except ValueError as exc:
            raise SpecError("memory_mib" if "memory" in str(exc) else "cpu_s_per_task", str(exc)) from None


def zenoh_config(listen: tuple[str, ...] = (), connect: tuple[str, ...] = (),
                 config_file: Path | None = None, *, default_mode: str | None = None,
                 tls: TlsFiles | None = None, authorised_workers: tuple[str, ...] = ()):
    """The session configuration: the user's json5 file if any, then our defaults for what the
    file leaves at Zenoh's defaults.

    - mode: `router` (embedded router) unless only `connect` is given, then `client`;
    - listen: the given endpoints, or `tcp/127.0.0.1:7447` for a router (Zenoh's own default is
      every interface, `tcp/[::]:7447`: never listen beyond loopback unless told); with `tls`
      the default is `tls/127.0.0.1:7447`;
    - multicast scouting off (peers are found through the endpoints given, not the LAN);
    - `tls`: mutual TLS (`TlsFiles.zenoh_json`), and only TLS links are accepted or opened;
    - `authorised_workers`: the access-control list of `access_control` (a router's).
    Explicit arguments override the file.
    """
    import zenoh

    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    defaults = zenoh.Config()

    def at_default(key: str) -> bool:
        return config.get_json(key) == defaults.get_json(key)

    if at_default("mode"):
        mode = default_mode or ("client" if connect and not listen else "router")
        config.insert_json5("mode", json.dumps(mode))
    mode = json.loads(config.get_json("mode"))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    elif mode == "router" and at_default("listen/endpoints"):
        default = DEFAULT_LISTEN.replace("tcp/", "tls/") if tls is not None else DEFAULT_LISTEN
        config.insert_json5("listen/endpoints", json.dumps([default]))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if at_default("scouting/multicast/enabled"):
        config.insert_json5("scouting/multicast/enabled", "false")
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls.zenoh_json()))
        config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    if authorised_workers:
        config.insert_json5("access_control", json.dumps(access_control(authorised_workers)))
    return config


def zenoh_error_text(exc: Exception) -> str:
    """Zenoh's error message on one line, without the Rust source location."""
    return " ".join(str(exc).split(" at /")[0].split())
