"""The artifact store: one file per artifact, named by its digest, written atomically.

Layout of a store directory:
```
<store>/<digest>.json           the artifact, exactly the bytes served and published
<store>/reports/<digest>.json   its verification report, once one was run
<store>/quarantine/             files that failed the check at start-up, moved aside, never served
```
Every write goes through `synth.artifact.write_atomic` (temporary file in the same directory,
fsync, rename, fsync of the directory), so a server killed with SIGKILL at any instant leaves
either the whole file or none: a restart on the same directory serves everything it had stored.

All files are loaded at start into an in-memory index; a stored get is answered from that index
(no disk I/O, no JSON re-encoding on the hot path). Loading proves each artifact the way a
client does (`service.trust.prove_artifact`: schema, digest = file name, the kind's certificate
re-check on the stored controller): a file edited on disk (a flipped sign in `K`) fails and is
moved to `quarantine/` with the reason printed, never served. A report is kept only if it is
bound to the exact bytes of its artifact (`artifact_sha256`); others are quarantined too, and the
next verify request runs the verification again. The index is replaced, never mutated, on
insert, so readers on Zenoh's callback threads need no lock.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from pathlib import Path

from synth.artifact import Artifact, write_atomic
from synth.errors import SpecError

from service import keys


@dataclasses.dataclass(frozen=True)
class StoredArtifact:
    """One artifact as served: its identity, its status and the exact JSON bytes of the file."""
    problem: str
    digest: str
    status: str
    key: str            # synth/controllers/<problem>/<digest>
    payload: bytes      # UTF-8 JSON, the file's content

    @property
    def sha256(self) -> str:
        """The sha256 of the exact bytes (what a verification report is bound to)."""
        from service.trust import artifact_sha256
        return artifact_sha256(self.payload)


@dataclasses.dataclass(frozen=True)
class Stored:
    """What `ArtifactStore.put` did: the entry now served, and whether this put created it."""
    entry: StoredArtifact
    is_new: bool


@dataclasses.dataclass(frozen=True)
class RejectedFile:
    path: str
    reason: str


class ArtifactStore:
    """Artifacts keyed by digest (the sha256 of the normalised spec).

    The same spec posed twice (as a catalog name and as a file) has one digest and therefore one
    stored artifact: the first one solved is kept and served for both.
    """

    def __init__(self, directory: str | Path, *, prove: bool = True):
        self.directory = Path(directory)
        self.prove = prove
        self.reports_directory = self.directory / "reports"
        self.quarantine_directory = self.directory / "quarantine"
        self.directory.mkdir(parents=True, exist_ok=True)
        self.reports_directory.mkdir(exist_ok=True)
        self._write_lock = threading.Lock()
        self._by_digest: dict[str, StoredArtifact] = {}
        self._reports: dict[str, bytes] = {}
        self.rejected: list[RejectedFile] = []
        self._load()

    # -- start-up ------------------------------------------------------------------------------
    def _load(self) -> None:
        """Read and prove every `<digest>.json`; a file that fails is quarantined, not served.

        Temporary files of an interrupted write start with `.` and end with `.tmp`; the glob
        below skips them (`write_atomic` names them `.<name>.<random>.tmp`).
        """
        from service.protocol import ServiceError
        from service.trust import prove_artifact

        loaded: dict[str, StoredArtifact] = {}
        for path in sorted(self.directory.glob("*.json")):
            try:
                payload = path.read_bytes()
                if self.prove:
                    prove_artifact(payload, expected_digest=path.stem)
                entry = self._entry_from_bytes(payload)
                if entry.digest != path.stem:
                    raise SpecError("artifact.digest", f"file is named {path.stem} but holds {entry.digest}")
            except (OSError, UnicodeDecodeError, SpecError, ServiceError) as exc:
                self._quarantine(path, str(exc))
                continue
            loaded[entry.digest] = entry
        reports = {}
        for path in sorted(self.reports_directory.glob("*.json")):
            entry = loaded.get(path.stem)
            if entry is None:
                continue
            try:
                report = json.loads(path.read_bytes())
                bound = isinstance(report, dict) and report.get("artifact_sha256") == entry.sha256
            except (OSError, ValueError, RecursionError):
                bound = False
            if not bound:
                self._quarantine(path, "the report is not bound to the stored artifact's bytes (artifact_sha256)")
                continue
            reports[path.stem] = path.read_bytes()
        self._by_digest = loaded
        self._reports = reports

    def _quarantine(self, path: Path, reason: str) -> None:
        """Move a file that failed its check out of the store (kept for a person to look at)."""
        self.rejected.append(RejectedFile(str(path), reason))
        target = None
        try:
            self.quarantine_directory.mkdir(exist_ok=True)
            target = self.quarantine_directory / f"{path.parent.name}-{path.name}.{int(time.time())}"
            os.replace(path, target)
        except OSError as exc:
            reason += f" (could not move it aside: {exc})"
        print(f"synth serve: store: quarantined {path}{f' -> {target}' if target else ''}: {reason}",
              file=sys.stderr)

    @staticmethod
    def _entry_from_bytes(payload: bytes) -> StoredArtifact:
        artifact = Artifact.from_json(payload.decode("utf-8"))
        return StoredArtifact(artifact.problem, artifact.digest, artifact.status,
                              keys.controller_key(artifact.problem, artifact.digest), payload)

    # -- reads (lock-free) ---------------------------------------------------------------------
    def get(self, digest: str) -> StoredArtifact | None:
        return self._by_digest.get(digest)

    def entries(self) -> list[StoredArtifact]:
        return list(self._by_digest.values())

    def __len__(self) -> int:
        return len(self._by_digest)

    def report(self, digest: str) -> bytes | None:
        return self._reports.get(digest)

    # -- writes --------------------------------------------------------------------------------
    def put(self, artifact_json: str) -> Stored:
        """Store an artifact given as JSON text; `is_new` False if its digest was stored already.

        The text is validated (schema and digest) before anything touches the disk.
        """
        payload = artifact_json.encode("utf-8")
        entry = self._entry_from_bytes(payload)
        with self._write_lock:
            existing = self._by_digest.get(entry.digest)
            if existing is not None:
                return Stored(existing, False)
            write_atomic(self.directory / f"{entry.digest}.json", artifact_json)
            self._by_digest = {**self._by_digest, entry.digest: entry}
        return Stored(entry, True)

    def put_report(self, digest: str, report_json: str) -> bytes:
        """Store the verification report (JSON text) of a stored artifact; returns its bytes.

        The report must name the digest and be bound to the stored artifact's exact bytes
        (`artifact_sha256`, added by the server that ran it)."""
        entry = self._by_digest.get(digest)
        if entry is None:
            raise SpecError("digest", f"no stored artifact {digest}")
        report = json.loads(report_json)
        if not isinstance(report, dict) or report.get("digest") != digest:
            raise SpecError("report.digest", f"report is not about artifact {digest}")
        if report.get("artifact_sha256") != entry.sha256:
            raise SpecError("report.artifact_sha256", "report is not bound to the stored artifact's bytes")
        text = report_json if report_json.endswith("\n") else report_json + "\n"
        with self._write_lock:
            write_atomic(self.reports_directory / f"{digest}.json", text)
            self._reports = {**self._reports, digest: text.encode("utf-8")}
        return self._reports[digest]
