"""One request end to end: spec -> formulate -> backend -> extract -> certify -> artifact.

`solve(raw_spec, ...)` is what the command line and the Zenoh service call with a spec dict;
catalog names and spec files are resolved above this layer (`problems.catalog.resolve`).
`certify` is the numpy re-check that decides an artifact's status; a client runs `check_artifact`
on what it receives, which is the same re-check on the same JSON numbers.
"""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from typing import Any

from synth import kinds
from synth.artifact import Artifact, now_iso, spec_digest, synth_version
from synth.backends import SolveOptions
from synth.errors import SpecError
from synth.kinds import Kind, Synthesis
from synth.proof import Proof
from synth.spec import spec_to_dict, to_jsonable, to_plain
from synth.status import Status, certified_status


# Every spec, of every kind, may carry a top-level `name`: the problem name its artifact is stored
# under (instead of "custom", or of the catalog name a re-targeted problem started from). It names
# the request, it is not part of the problem: it is dropped before the kind validates the spec, so
# it never enters the normalised spec or its digest. It becomes a key chunk of the service
# (synth/controllers/<problem>/<digest>), hence the restricted alphabet.
NAME_FIELD = "name"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def problem_name(raw: Mapping, default: str) -> str:
    """The spec's own `name` when it has one, else `default`; SpecError naming `name` when it is
    not 1-64 letters, digits, '.', '_' or '-' starting with a letter or digit."""
    if not isinstance(raw, Mapping) or NAME_FIELD not in raw:
        return default
    name = raw[NAME_FIELD]
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise SpecError(NAME_FIELD, "expected 1-64 letters, digits, '.', '_' or '-' starting with a "
                                    f"letter or digit (the name the artifact is stored under); got {name!r}")
    return name


@dataclasses.dataclass(frozen=True)
class Normalised:
    """A validated spec: its kind, the typed spec and the normalised JSON form (digest input)."""
    kind: Kind
    spec: Any
    spec_dict: dict

    @property
    def digest(self) -> str:
        return spec_digest(self.spec_dict)


def normalise(raw: Mapping, *, allow_local_files: bool = True) -> Normalised:
    """Validate a raw spec into its kind, typed spec and normalised form.

    Parameters
    ----------
    raw : mapping
        A spec: `kind` and the kind's fields; numpy arrays and `control.StateSpace` plants are
        accepted where matrices and plants go.
    allow_local_files : bool
        False for specs that arrive over the network: the kind's `refuse_local_files` hook runs
        first, so a remote client cannot make the service read, or probe for, files on its machine.

    Returns
    -------
    Normalised
        `kind`, `spec` (the kind's frozen dataclass), `spec_dict` (the normalised JSON form) and
        `digest` (sha256 of its canonical JSON).

    Raises
    ------
    SpecError
        Naming the offending field (dotted path) and the reason.
    """
    if not isinstance(raw, Mapping):
        raise SpecError("spec", f"expected a JSON object, got {type(raw).__name__}")
    raw = to_plain(dict(raw))
    problem_name(raw, "custom")              # a bad name is refused like any bad field
    raw.pop(NAME_FIELD, None)                # not part of the problem: outside the digest
    kind = kinds.get(raw.get("kind"))
    if not allow_local_files:
        kind.refuse_local_files(raw)
    spec = kind.parse_spec(raw)
    spec_dict = spec_to_dict(spec)
    spec_dict["kind"] = kind.name
    return Normalised(kind, spec, spec_dict)


def certify(kind: Kind, spec: Any, result: Synthesis) -> Synthesis:
    """Prove a synthesis on its published numbers and set its status.

    The controller and certificate are turned into their JSON forms, the kind's `check` runs on
    those, its margins go into `certificate.margins` and `certificate.margin` (the worst), and the
    status follows synth.status: `optimal` needs the solver's optimal and every margin < 0. Nothing
    is proven for a result without a controller (infeasible, error).

    Parameters
    ----------
    kind : Kind
    spec : the kind's typed spec
    result : Synthesis
        What `kind.synthesize` returned (status = the solver's verdict).

    Returns
    -------
    Synthesis
        With JSON controller and certificate and the certified status.
    """
    controller = to_jsonable(result.controller)
    certificate = {k: v for k, v in to_jsonable(result.certificate).items() if k not in ("margins", "margin")}
    status = Status(result.status)
    if status in (Status.OPTIMAL, Status.INACCURATE, Status.FEASIBLE) and controller:
        proof = kind.check(spec, controller, certificate)
        certificate["margins"] = dict(proof.margins)
        certificate["margin"] = proof.margin
        status = certified_status(status, proof.proven)
    elif status in (Status.OPTIMAL, Status.FEASIBLE):
        status = Status.ERROR       # a solver that says optimal but returned nothing to check
    return dataclasses.replace(result, status=status, controller=controller, certificate=certificate)


def check_artifact(artifact: Artifact | Mapping) -> Proof:
    """Re-check an artifact's certificate from nothing but its JSON.

    The spec is re-validated and normalised (as a network spec: no local files) and its digest
    must equal the artifact's; then the kind's `check` runs on the published controller and
    certificate, the same function the worker ran. What this proves: the controller satisfies the
    certificate's inequalities at the certified level (feasibility). What it cannot prove: that no
    better level exists.

    Parameters
    ----------
    artifact : Artifact or mapping

    Returns
    -------
    Proof
        `proven` is True when every margin is negative; `margins` by inequality.

    Raises
    ------
    SpecError
        When the artifact, its spec or its certificate is malformed, or the digest does not match.
    """
    if not isinstance(artifact, Artifact):
        artifact = Artifact.from_dict(dict(artifact))
    norm = normalise(artifact.spec, allow_local_files=False)
    if norm.digest != artifact.digest:
        raise SpecError("artifact.spec", "does not normalise to the spec the digest was taken over")
    if norm.kind.name != artifact.kind:
        raise SpecError("artifact.kind", f"is {artifact.kind!r} but the spec says {norm.kind.name!r}")
    certificate = {k: v for k, v in artifact.certificate.items() if k not in ("margins", "margin")}
    return norm.kind.check(norm.spec, artifact.controller, certificate)


def make_artifact(problem: str, norm: Normalised, result: Synthesis) -> Artifact:
    return Artifact(
        problem=problem, kind=norm.kind.name, digest=norm.digest, spec=norm.spec_dict,
        status=str(result.status), controller=result.controller, certificate=result.certificate,
        solver=result.solver.to_dict(),
        provenance={"synth_version": synth_version(), "created": now_iso()},
    )


def solve(raw: Mapping, options: SolveOptions | None = None, *, problem: str = "custom",
          allow_local_files: bool = True) -> Artifact:
    """Validate, synthesise, certify: the artifact of one spec dict.

    Parameters
    ----------
    raw : mapping
        The spec: a JSON object with a `kind` and that kind's fields (`synth kinds KIND`).
        Matrices may be given as lists of rows or numpy arrays.
    options : SolveOptions, optional
        Backend, solver, progress callback and process count; none of them enters the digest.
    problem : str
        The name the artifact is stored under (a catalog name, or "custom") when the spec has no
        `name` field of its own (`problem_name`).

    Returns
    -------
    Artifact
        Status `optimal` or `feasible` only when the kind's numpy re-check proved the
        certificate (`certificate.margin < 0`).
    """
    options = options or SolveOptions()
    problem = problem_name(raw, problem)
    norm = normalise(raw, allow_local_files=allow_local_files)
    if options.backend is None:
        options = dataclasses.replace(options, backend=norm.kind.default_backend)
    if options.backend not in norm.kind.backends:
        raise SpecError("backend", f"kind {norm.kind.name} supports backends "
                        f"{', '.join(norm.kind.backends)}; got {options.backend!r}")
    result = certify(norm.kind, norm.spec, norm.kind.synthesize(norm.spec, options))
    return make_artifact(problem, norm, result)
