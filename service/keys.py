"""The service's Zenoh key expressions, built and parsed in one place (docs/service.md).

| key | declared by | carries |
|---|---|---|
| `synth/solve/<problem>` | every server, queryable, complete | overrides (catalog) or a full spec (`custom`) |
| `synth/workers/<zid>/solve/<problem>` | that server only, queryable, complete | the same, addressed to one worker |
| `synth/controllers/<problem>/<digest>` | put on creation; queryable over the store, complete | the artifact |
| `synth/jobs/<job>/progress` | publisher | `{stage, done, total}` |
| `synth/jobs/<job>/cancel` | queryable of the server that holds the job | reply `{job, cancelled, state, stopped, worker}` |
| `synth/verify/<problem>/<digest>` | queryable | the verification report |
| `synth/workers/<zid>` | liveliness token | a live server |
| `synth/workers/<zid>/status` | queryable | queue length, running tasks, store size (counts only) |
| `synth/requests/<job>` | liveliness token of a client while it waits for that job | - |

The per-worker keys are how two servers on one network share the load with one solve per
request (docs/service.md): a client picks one live worker from the liveliness tokens and
addresses it; Zenoh routes the query to that worker alone, across any number of routers.

The payloads themselves are defined in `service.protocol`. This module imports nothing from zenoh: key expressions are plain strings until a session
needs them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import re

from synth.errors import SpecError

ROOT = "synth"
CUSTOM = "custom"

SOLVE_ALL = "synth/solve/**"
CONTROLLERS_ALL = "synth/controllers/**"
VERIFY_ALL = "synth/verify/**"
JOBS_CANCEL_ALL = "synth/jobs/*/cancel"
WORKERS_ALL = "synth/workers/*"
REQUESTS_ALL = "synth/requests/*"

# One key chunk chosen by a user (problem name, job id, digest): letters, digits, `.`, `_`, `-`.
# No `*`, `$`, `?`, `#`, `/` (Zenoh syntax) and no leading `@` (Zenoh's `**` does not match it).
_CHUNK = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
_DIGEST = re.compile(r"[0-9a-f]{64}")


def check_chunk(value: object, field: str) -> str:
    """`value` if it is one safe key chunk, else SpecError naming `field`."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise SpecError(field, f"must be 1-128 characters of letters, digits, '.', '_' or '-' "
                        f"starting with a letter or digit; got {value!r}")
    return value


def check_digest(value: object, field: str = "digest") -> str:
    if not isinstance(value, str) or not _DIGEST.fullmatch(value):
        raise SpecError(field, f"must be 64 lowercase hexadecimal digits (sha256); got {value!r}")
    return value


def solve_key(problem: str) -> str:
    return f"synth/solve/{check_chunk(problem, 'problem')}"


def worker_solve_key(zid: str, problem: str) -> str:
    return f"synth/workers/{check_chunk(zid, 'zid')}/solve/{check_chunk(problem, 'problem')}"


def worker_solve_all(zid: str) -> str:
    return f"synth/workers/{check_chunk(zid, 'zid')}/solve/**"


def controller_key(problem: str, digest: str) -> str:
    return f"synth/controllers/{check_chunk(problem, 'problem')}/{check_digest(digest)}"


def controllers_of(problem: str) -> str:
    return f"synth/controllers/{check_chunk(problem, 'problem')}/**"


def progress_key(job: str) -> str:
    return f"synth/jobs/{check_chunk(job, 'job')}/progress"


def cancel_key(job: str) -> str:
    return f"synth/jobs/{check_chunk(job, 'job')}/cancel"


def verify_key(problem: str, digest: str) -> str:
    return f"synth/verify/{check_chunk(problem, 'problem')}/{check_digest(digest)}"


def worker_token_key(zid: str) -> str:
    return f"synth/workers/{check_chunk(zid, 'zid')}"


def request_token_key(job: str) -> str:
    return f"synth/requests/{check_chunk(job, 'job')}"


def worker_status_key(zid: str) -> str:
    return f"synth/workers/{check_chunk(zid, 'zid')}/status"


def problem_of_solve_key(key: str) -> str:
    """The problem chunk of `synth/solve/<p>` or `synth/workers/<zid>/solve/<p>`.

    A wildcard (`*`, `**`, `$*`) is not a problem name: a solve names exactly one problem.
    """
    chunks = key.split("/")
    if len(chunks) == 3 and chunks[:2] == ["synth", "solve"]:
        return check_chunk(chunks[2], "problem")
    if len(chunks) == 5 and chunks[:2] == ["synth", "workers"] and chunks[3] == "solve":
        return check_chunk(chunks[4], "problem")
    raise SpecError("key_expr", f"expected synth/solve/<problem>, got {key!r}")


@dataclasses.dataclass(frozen=True)
class ArtifactKey:
    problem: str
    digest: str


def artifact_key_of(key: str, prefix: str) -> ArtifactKey:
    """The problem and digest of `synth/<prefix>/<problem>/<digest>`; no wildcards."""
    chunks = key.split("/")
    if len(chunks) != 4 or chunks[:2] != ["synth", prefix]:
        raise SpecError("key_expr", f"expected synth/{prefix}/<problem>/<digest>, got {key!r}")
    return ArtifactKey(check_chunk(chunks[2], "problem"), check_digest(chunks[3]))


def job_of_cancel_key(key: str) -> str:
    chunks = key.split("/")
    if len(chunks) != 4 or chunks[:2] != ["synth", "jobs"] or chunks[3] != "cancel":
        raise SpecError("key_expr", f"expected synth/jobs/<job>/cancel, got {key!r}")
    return check_chunk(chunks[2], "job")


def rendezvous_order(digest: str, zids: list[str]) -> list[str]:
    """Workers in decreasing sha256("<zid>/<digest>"): highest-random-weight (rendezvous) hashing.

    The first is the digest's owner. Every client and every worker applies this rule to the
    same set of liveliness tokens and so names the same owner without talking to anyone; when
    a worker leaves, only the digests it owned move (to their second choice).
    """
    return sorted(zids, key=lambda zid: hashlib.sha256(f"{zid}/{digest}".encode()).digest(), reverse=True)
