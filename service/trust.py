"""What a client proves about an artifact before it accepts it, and what it cannot.

Every artifact the client returns (`SynthClient.solve`, `get`, `fetch`, `synth request`,
`synth get`), every answer a server relays for another worker, and every file the store loads
goes through `prove_artifact`:

1. **Shape and identity**: the schema is `synth.controller/1` and the digest is the sha256 of
   the canonical spec (`synth.artifact.Artifact.from_json`); where the caller knows which spec
   it asked for, the digest must also equal the digest the caller computed from that spec
   (`expected_digest`). An artifact about another problem is refused, however good it is.
2. **Signature** (only when the caller trusts some worker keys, `service.signing`): the exact
   bytes are signed by one of them.
3. **Certificate**: the spec is validated again by its kind (`allow_local_files=False`) and
   the kind's numpy `check` re-evaluates every inequality the certificate claims on the
   published controller and certificate (`synth.pipeline.check_artifact`, the same function the
   worker ran after the solve). An artifact whose status says the certificate was proven
   (`optimal`, `feasible`) is refused unless every margin is negative here too.

What this proves, for an accepted `optimal`/`feasible` artifact: the controller is feasible for
the spec asked for, with the certified level (e.g. closed-loop stability with H-infinity norm
below the certificate's `gamma`, via the bounded-real lemma on the published P and K), whoever
computed it. What it cannot prove: that no better level exists (the optimality of `gamma` is the
solver's claim), that an `infeasible` verdict is true (there is no certificate of
infeasibility in the artifact; a hostile worker can deny service this way, not poison a
controller), or who produced the artifact (only a signature says that). A verification report
is the worker's claim about simulations, bound to the artifact's bytes by their sha256
(`prove_report`); only a signature makes it more than a claim.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from typing import Any

from synth.errors import SpecError

from service.protocol import ErrorCode, ServiceError, accept_artifact
from service.signing import ARTIFACT, REPORT, SignatureRefused, TrustedKeys


class ArtifactRejected(ServiceError):
    """An artifact or report that failed the client's proof (`service.trust`): code ``rejected``."""

    def __init__(self, detail: str, **extra: Any):
        super().__init__(ErrorCode.REJECTED, detail, **extra)


@dataclasses.dataclass(frozen=True)
class ProvenArtifact:
    """An artifact that passed `prove_artifact`.

    Attributes
    ----------
    artifact : synth.artifact.Artifact
    margin : float
        The worst margin of the re-check (negative: proven; inf: nothing to prove).
    signer : str or None
        The hex public key that signed it, when the caller checks signatures.
    """
    artifact: Any
    margin: float
    signer: str | None


def artifact_sha256(payload: bytes) -> str:
    """The sha256 of an artifact's exact bytes: what a verification report is bound to."""
    return hashlib.sha256(payload).hexdigest()


def prove_artifact(payload: bytes, *, expected_digest: str | None = None, trusted: TrustedKeys | None = None,
                   signature: Mapping | None = None) -> ProvenArtifact:
    """Accept an artifact only if it is what was asked for and its certificate holds here.

    Parameters
    ----------
    payload : bytes
        The exact bytes received (or read from a file).
    expected_digest : str, optional
        The digest the caller computed from the spec it asked for.
    trusted : TrustedKeys, optional
        When given (and not empty), a valid signature by one of these keys is required.
    signature : mapping, optional
        The signature object that came with the payload.

    Returns
    -------
    ProvenArtifact

    Raises
    ------
    ServiceError
        ``bad_reply`` when the payload is not an artifact at all.
    ArtifactRejected
        ``rejected``: another digest than the one asked for, a missing or bad signature, a spec
        that does not validate, or a status claiming a proof whose certificate does not hold.
    """
    from synth.pipeline import check_artifact, normalise
    from synth.status import Status

    artifact = accept_artifact(payload)
    if expected_digest is not None and artifact.digest != expected_digest:
        raise ArtifactRejected(f"the artifact is about spec {artifact.digest[:16]}..., not the spec asked "
                               f"for ({expected_digest[:16]}...)", digest=artifact.digest)
    signer = None
    if trusted is not None and len(trusted):
        try:
            signer = trusted.check(ARTIFACT, payload, signature)
        except SignatureRefused as exc:
            raise ArtifactRejected(str(exc), digest=artifact.digest) from None
    status = Status(artifact.status)
    try:
        if status in (Status.OPTIMAL, Status.FEASIBLE, Status.INACCURATE) and artifact.controller:
            margin = check_artifact(artifact)
        else:
            # Nothing to prove (infeasible, error: no controller): the spec must still be the
            # kind's valid spec, the one its digest names.
            margin = None
            norm = normalise(artifact.spec, allow_local_files=False)
            if norm.digest != artifact.digest or norm.kind.name != artifact.kind:
                raise SpecError("artifact.spec", "does not normalise to the spec and kind it names")
    except SpecError as exc:
        raise ArtifactRejected(f"the artifact does not check: {exc}", digest=artifact.digest) from None
    except Exception as exc:   # a hostile artifact must not crash its reader
        raise ArtifactRejected(f"the certificate check failed: {type(exc).__name__}: {exc}",
                               digest=artifact.digest) from None
    if margin is None:
        if status.solved:
            raise ArtifactRejected(f"the artifact says {status.value} but holds no controller to check",
                                   digest=artifact.digest)
        return ProvenArtifact(artifact, float("inf"), signer)
    proof = margin
    if status.solved and not proof.proven:
        raise ArtifactRejected(
            f"the artifact says {status.value} but its certificate does not hold on its controller "
            f"(worst margin {proof.margin:.3g} at {proof.worst()})", digest=artifact.digest)
    return ProvenArtifact(artifact, proof.margin, signer)


def prove_report(report_payload: bytes, *, artifact_payload: bytes, digest: str,
                 trusted: TrustedKeys | None = None, signature: Mapping | None = None) -> dict:
    """Accept a verification report only if it judged exactly these artifact bytes.

    Parameters
    ----------
    report_payload : bytes
        The report as received.
    artifact_payload : bytes
        The artifact (already accepted by `prove_artifact`) the report must be about.
    digest : str
        The artifact's digest.
    trusted, signature
        As in `prove_artifact` (what is signed is the report's bytes).

    Returns
    -------
    dict
        The report.

    Raises
    ------
    ArtifactRejected
        Not JSON, another digest, no or another `artifact_sha256`, a missing or bad signature.
    """
    try:
        report = json.loads(report_payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ArtifactRejected(f"the report is not JSON: {exc}") from None
    if not isinstance(report, dict) or report.get("digest") != digest:
        raise ArtifactRejected(f"the report is not about artifact {digest[:16]}...")
    expected = artifact_sha256(artifact_payload)
    if report.get("artifact_sha256") != expected:
        raise ArtifactRejected(f"the report judged other bytes (artifact_sha256 "
                               f"{str(report.get('artifact_sha256'))[:16]}..., the artifact's is {expected[:16]}...)")
    if trusted is not None and len(trusted):
        try:
            trusted.check(REPORT, report_payload, signature)
        except SignatureRefused as exc:
            raise ArtifactRejected(str(exc)) from None
    return report
