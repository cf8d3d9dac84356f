"""`synth serve`, `synth request`, `synth get`, `synth workers` (loaded through the entry-point
group `synth.commands`). Nothing here imports zenoh at load time: `synth solve` never pays for it.

Exit codes follow `synth solve`: 0 solved, 2 infeasible (artifact still written),
1 any other failure with a one-line reason on stderr. `synth get` exits 1 when nothing matched.
Every artifact `synth request` writes and `synth get` prints has been proven by the client
(`service.trust`): an answer that fails is refused, never written.

Security options (docs/security.md): `--tls-ca/--tls-cert/--tls-key` (mutual TLS, every
command), `--authorised-worker CN` (serve: the access-control list), `--signing-key FILE`
(serve: sign what it serves), `--trust-key FILE` (clients, and serve for relayed answers).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from synth.artifact import key_figure
from synth.cli import exit_code, fail, parse_overrides

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"   # service.config.DEFAULT_LISTEN, without importing it


def default_store_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "synth" / "store"


def _tls(args: argparse.Namespace):
    from service.config import TlsFiles
    return TlsFiles.from_options(args.tls_ca, args.tls_cert, args.tls_key)


def cmd_serve(args: argparse.Namespace) -> int:
    from service.config import DEFAULT_MAX_PAYLOAD_BYTES, ServeOptions, default_workers
    from service.server import serve_forever

    options = ServeOptions(
        store_dir=Path(args.store) if args.store else default_store_dir(),
        listen=tuple(args.listen or ()), connect=tuple(args.connect or ()),
        zenoh_config_file=Path(args.zenoh_config) if args.zenoh_config else None,
        workers=args.workers or default_workers(), queue_limit=args.queue,
        client_share=args.client_share or None,
        max_payload_bytes=args.max_payload_bytes or DEFAULT_MAX_PAYLOAD_BYTES,
        default_deadline_s=args.deadline_s,
        memory_mib=args.memory_mib or None, cpu_s_per_task=args.cpu_s_per_task or None,
        tls=_tls(args), authorised_workers=tuple(args.authorised_worker or ()),
        signing_key=Path(args.signing_key) if args.signing_key else None,
        trusted_keys=tuple(Path(k) for k in args.trust_key or ()))
    return serve_forever(options)


def _client(args: argparse.Namespace):
    from service.client import SynthClient
    # without --connect: the config file's endpoints if one is given, else the local default
    return SynthClient(tuple(args.connect or ()), zenoh_config_file=args.zenoh_config, timeout_s=args.timeout_s,
                       tls=_tls(args), trusted_keys=tuple(args.trust_key or ()) or None)


def cmd_request(args: argparse.Namespace) -> int:
    from synth.artifact import write_atomic

    overrides = parse_overrides(args.set)

    def progress(event) -> None:
        print(f"  [{event.stage}] {event.done}/{event.total}", file=sys.stderr)

    with _client(args) as client:
        result = client.solve(args.problem, overrides, deadline_s=args.deadline_s,
                              progress=progress if args.progress else None, worker=args.worker)
    artifact = result.artifact
    for line in result.rejected:
        print(f"synth request: refused an answer: {line}", file=sys.stderr)
    write_atomic(args.out, result.payload.decode("utf-8"))
    signed = f", signed by {result.signer[:16]}..." if result.signer else ""
    print(f"{artifact.problem}: {artifact.status} {key_figure(artifact)} digest={artifact.digest} "
          f"({result.source} by {result.worker}; certificate re-checked here{signed}) -> {args.out}")
    return exit_code(artifact, args.out)


def cmd_get(args: argparse.Namespace) -> int:
    from synth.artifact import write_atomic

    with _client(args) as client:
        artifacts = client.get(args.key_expr)
        rejections = list(client.last_rejections)
    for line in rejections:
        print(f"synth get: refused {line}", file=sys.stderr)
    if not artifacts:
        return fail(f"no stored artifact matched {args.key_expr}"
                    + (f" ({len(rejections)} answer(s) refused)" if rejections else ""))
    if args.out:
        if len(artifacts) != 1:
            return fail(f"--out needs exactly one artifact; {args.key_expr} matched {len(artifacts)}")
        write_atomic(args.out, artifacts[0].to_json() + "\n")
    if args.json:
        print(json.dumps([a.to_dict() for a in artifacts], indent=2))
    else:
        for a in artifacts:
            print(f"synth/controllers/{a.problem}/{a.digest}  {a.status}  {key_figure(a)}")
        print(f"{len(artifacts)} artifact(s) matched {args.key_expr}", file=sys.stderr)
    return 0


def cmd_workers(args: argparse.Namespace) -> int:
    with _client(args) as client:
        workers = client.workers()
    if args.json:
        print(json.dumps([{"zid": w.zid, "status": w.status.to_dict() if w.status else None}
                          for w in workers], indent=2))
        return 0
    if not workers:
        return fail("no live synth worker (no synth/workers/* liveliness token on the network, "
                     "or access denied)")
    for w in workers:
        if w.status is None:
            print(f"{w.zid}  (no status reply)")
            continue
        s = w.status
        print(f"{w.zid}  processes={s.workers} queue={s.queue_length}/{s.queue_limit} "
              f"running={s.running} stored={s.stored}")
    return 0


def _add_tls_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tls-ca", default=None, metavar="PEM", help="mutual TLS: the certificate authority")
    p.add_argument("--tls-cert", default=None, metavar="PEM", help="mutual TLS: this party's certificate")
    p.add_argument("--tls-key", default=None, metavar="PEM", help="mutual TLS: this party's private key")
    p.add_argument("--trust-key", action="append", metavar="PEM",
                   help="accept only artifacts signed by this worker public key (Ed25519); repeatable")


def _add_client_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint of a router or server (default {DEFAULT_ENDPOINT}, "
                        "tls/... with --tls-*); repeatable")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="zenoh json5 configuration")
    p.add_argument("--timeout-s", type=float, default=10.0, help="timeout of queries other than solves")
    _add_tls_options(p)


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the Zenoh synthesis service (embedded router by default)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (default {DEFAULT_ENDPOINT} without --connect); repeatable")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="join an existing Zenoh network through this endpoint; repeatable")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh json5 config passed through (access control, TLS); flags override it")
    p.add_argument("--store", default=None, metavar="DIR", help=f"artifact store (default {default_store_dir()})")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="solver processes")
    p.add_argument("--queue", type=int, default=32, metavar="N", help="tasks that may wait; more get 'busy'")
    p.add_argument("--client-share", type=int, default=8, metavar="N",
                   help="queued tasks one client may have started (0: no share, only --queue)")
    p.add_argument("--max-payload-bytes", type=int, default=None, metavar="N", help="request size limit (1 MiB)")
    p.add_argument("--deadline-s", type=float, default=600.0, help="deadline of requests that set none")
    p.add_argument("--memory-mib", type=int, default=4096, metavar="MIB",
                   help="address-space limit of each solver process (0: none)")
    p.add_argument("--cpu-s-per-task", type=float, default=3600.0, metavar="S",
                   help="CPU seconds one solve or verification may use (0: none)")
    _add_tls_options(p)
    p.add_argument("--authorised-worker", action="append", metavar="CN",
                   help="with --tls-*: only parties with this certificate common name may act as workers "
                        "(declare worker tokens and queryables, publish); everyone else is a client; repeatable")
    p.add_argument("--signing-key", default=None, metavar="PEM",
                   help="Ed25519 private key: sign every artifact and report this worker serves")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("request", help="ask the service to solve a catalog problem or a spec file")
    p.add_argument("problem", metavar="NAME|FILE")
    _add_client_options(p)
    p.add_argument("--set", default=None, metavar="JSON", help="overrides of top-level spec fields")
    p.add_argument("--deadline-s", type=float, default=300.0, help="the server gives up after this long")
    p.add_argument("--worker", default=None, metavar="ZID", help="address this worker (default: chosen)")
    p.add_argument("--progress", action="store_true", help="print progress events on stderr")
    p.add_argument("--out", required=True, metavar="FILE")
    p.set_defaults(func=cmd_request)

    p = sub.add_parser("get", help="fetch stored artifacts, e.g. 'synth/controllers/<problem>/**'")
    p.add_argument("key_expr", metavar="KEY_EXPR")
    _add_client_options(p)
    p.add_argument("--json", action="store_true", help="print the artifacts as a JSON list")
    p.add_argument("--out", default=None, metavar="FILE", help="write the one matched artifact here")
    p.set_defaults(func=cmd_get)

    p = sub.add_parser("workers", help="list the live synthesis workers")
    _add_client_options(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_workers)
