#!/usr/bin/env python3
"""Create a test CA, certificates and Zenoh configurations for a local mutual-TLS demo.

    python scripts/make-test-pki.py out/pki                 # router, 2 workers, 1 client, 1 intruder
    python scripts/make-test-pki.py out/pki --endpoint tls/127.0.0.1:7447 --worker w1 --client c1

Writes into DIR (docs/security.md walks through it):
  ca.pem, ca.key                       the test CA (keep ca.key away from everything else)
  synth-router.pem/.key                the router's certificate (CN synth-router)
  <worker>.pem/.key, <worker>.sign.key/.sign.pub   per worker: TLS identity and Ed25519 signing key
  <client>.pem/.key, <intruder>.pem/.key           clients, and an authenticated but unauthorised party
  router.json5, <worker>.json5, <client>.json5      Zenoh configurations for `--zenoh-config`

The same setup without configuration files is a set of flags (`synth serve --tls-ca ... --tls-cert
... --tls-key ... --authorised-worker <worker>`); the files show what those flags put into Zenoh.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.pki import make_test_pki, write_example_configs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path)
    parser.add_argument("--endpoint", default="tls/127.0.0.1:7447", help="the router's TLS endpoint")
    parser.add_argument("--worker", action="append", help="worker common name (repeatable)")
    parser.add_argument("--client", action="append", help="client common name (repeatable)")
    parser.add_argument("--intruder", action="append", help="an authenticated, unauthorised name")
    args = parser.parse_args(argv)
    pki = make_test_pki(args.directory, workers=tuple(args.worker or ("synth-worker-1", "synth-worker-2")),
                        clients=tuple(args.client or ("synth-client-1",)),
                        intruders=tuple(args.intruder or ("synth-intruder",)))
    written = write_example_configs(pki, args.endpoint)
    for path in sorted(pki.directory.iterdir()):
        print(path)
    print(f"{len(written)} Zenoh configurations; the router listens on {args.endpoint}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
