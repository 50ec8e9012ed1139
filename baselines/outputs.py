"""Results directories: checked before the first episode, staged beside their target, swapped in
by renames, and never deleting a file the evaluation did not write.

A results directory is recognised by its manifest, :data:`MANIFEST` (format name and version, the
command line, the time, and the list of files written). ``--out`` may name:

- nothing yet: it is created, with any missing parents;
- an empty directory, or a results directory of ours (a complete manifest and no file that it
  does not list): it is replaced;
- anything else (a file, a symbolic link, a directory holding other files): refused, unless
  ``overwrite``, which moves it aside whole to the sibling ``NAME.old-<UTC time>`` at the end of
  the run. Nothing of it is deleted.

New results are written into a hidden sibling ``.NAME.tracking-env-staging-<pid>-<random>``. The
commit is renames only: the old results to ``.NAME.tracking-env-previous-<pid>-<random>`` (or to
``NAME.old-<UTC time>``), the staging to ``NAME``, then the files the old manifest lists are
removed. An interruption at any point leaves one complete set at ``NAME`` or at one of those
siblings; the next run towards ``NAME`` removes stale staging, finishes an interrupted swap (a
complete set is moved back to ``NAME`` when ``NAME`` is missing) and says so.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from baselines.provenance import portable_command

#: The manifest's file name inside every results directory we write.
MANIFEST = ".tracking_env_results.json"
#: The manifest's ``format`` value and version.
FORMAT = "tracking-env-results"
FORMAT_VERSION = 1
#: The names results written before the manifest existed can hold (they get a hint, not a pass).
_LEGACY_FILES = frozenset(
    {"episodes.csv", "summary.json", "returns.png", "observed.png", "sweep.png", "episode.gif"}
)
_STAGING = "tracking-env-staging"
_PREVIOUS = "tracking-env-previous"


class ResultsDirError(ValueError):
    """``--out`` cannot be used: it holds something that is not ours, or it cannot be written."""


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The manifest of ``directory`` when it is one of ours (JSON, our format name), else None."""
    try:
        data = json.loads((directory / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("files"), list):
        return None
    return data


def _complete(directory: Path) -> bool:
    """True when ``directory`` is a complete results set of ours: a complete manifest, every file
    it lists present, and nothing else."""
    manifest = read_manifest(directory)
    if manifest is None or manifest.get("state") != "complete":
        return False
    try:
        entries = {p.name for p in directory.iterdir()} - {MANIFEST}
    except OSError:
        return False
    return entries == set(manifest["files"])


def _writable(directory: Path) -> bool:
    """Whether new entries can be made in (and removed from) ``directory``."""
    return os.access(directory, os.W_OK | os.X_OK)


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _utc_stamp() -> str:
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def _write_manifest(directory: Path, state: str, command: list[str], files: list[str]) -> None:
    """Write ``directory``'s manifest atomically (a temporary file renamed over it)."""
    data = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "state": state,
        "command": portable_command(command),
        "written_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "files": files,
    }
    temporary = directory / f"{MANIFEST}.tmp"
    temporary.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(temporary, directory / MANIFEST)


def _remove_ours(directory: Path) -> bool:
    """Delete the files ``directory``'s manifest lists, then the manifest and the directory; a file
    it does not list is kept (and so is the directory). Returns whether the directory is gone."""
    manifest = read_manifest(directory)
    if manifest is None:
        return False
    if manifest.get("state") != "removing":
        _write_manifest(directory, "removing", list(manifest.get("command", [])), list(manifest["files"]))
    for name in manifest["files"]:
        if isinstance(name, str) and "/" not in name and name not in ("", ".", ".."):
            (directory / name).unlink(missing_ok=True)
    (directory / MANIFEST).unlink(missing_ok=True)
    try:
        directory.rmdir()
    except OSError:
        return False
    return True


def _sibling_pid(name: str, prefix: str) -> int | None:
    """The writer's pid in a staging or previous sibling's name, None when the name is not ours."""
    if not name.startswith(prefix):
        return None
    pid, _, _ = name[len(prefix) :].partition("-")
    return int(pid) if pid.isdigit() else None


def recover(target: Path) -> list[str]:
    """Clean what interrupted runs left beside ``target``; returns one note per action.

    Stale staging and previous siblings whose writer is no longer running are removed, except that
    when ``target`` is missing, the newest complete set among them (a swap interrupted half way)
    is moved back to ``target``. Siblings of a running writer and anything not recognisably ours
    are left alone.
    """
    parent, name = target.parent, target.name
    notes: list[str] = []
    stale: list[tuple[Path, str]] = []
    try:
        entries = sorted(parent.iterdir())
    except OSError:
        return notes
    for path in entries:
        for kind in (_STAGING, _PREVIOUS):
            pid = _sibling_pid(path.name, f".{name}.{kind}-")
            if pid is not None and path.is_dir() and not path.is_symlink() and not _alive(pid):
                stale.append((path, kind))
    if not os.path.lexists(target):
        complete = [(path, kind) for path, kind in stale if _complete(path)]
        if complete:
            # Staging holds the newer results of an interrupted swap; a previous set the older.
            path, kind = min(complete, key=lambda item: item[1] != _STAGING)
            os.replace(path, target)
            stale.remove((path, kind))
            notes.append(f"restored {target} from {path.name}, left by an interrupted run")
    for path, kind in stale:
        if kind == _STAGING and read_manifest(path) is not None:
            shutil.rmtree(path)
            notes.append(f"removed {path.name}, the staging of an interrupted run")
        elif kind == _STAGING and not any(path.iterdir()):
            path.rmdir()
            notes.append(f"removed {path.name}, the staging of an interrupted run")
        elif kind == _PREVIOUS and _remove_ours(path):
            notes.append(f"removed {path.name}, results an interrupted run had replaced")
    return notes


def _describe_foreign(target: Path) -> str | None:
    """Why ``target`` may not be replaced as it stands (None: it is missing, empty, or ours)."""
    if target.is_symlink():
        return "is a symbolic link"
    if not target.exists():
        return None
    if not target.is_dir():
        return "is a file"
    try:
        entries = sorted(p.name for p in target.iterdir())
    except OSError as err:
        return f"cannot be listed ({err.strerror})"
    if not entries:
        return None
    manifest = read_manifest(target)
    if manifest is None:
        shown = ", ".join(entries[:3]) + (", …" if len(entries) > 3 else "")
        legacy = (
            " (it looks like results of a version before manifests, which we cannot tell from a user's files)"
            if set(entries) <= _LEGACY_FILES
            else ""
        )
        return f"is a non-empty directory ({shown}) without our manifest {MANIFEST}{legacy}"
    if manifest.get("state") != "complete":
        return f"is an unfinished results directory (manifest state {manifest.get('state')!r})"
    extra = sorted(set(entries) - set(manifest["files"]) - {MANIFEST})
    if extra:
        return f"is a results directory holding files we did not write ({', '.join(extra[:3])})"
    return None


@dataclass
class ResultsDir:
    """A results directory being written: checked by :meth:`prepare`, filled in :attr:`staging`,
    swapped in by :meth:`commit` or dropped by :meth:`discard`."""

    target: Path
    staging: Path
    command: list[str]
    move_aside: bool
    created: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @classmethod
    def prepare(
        cls, target: Path | str, overwrite: bool = False, command: list[str] | None = None
    ) -> ResultsDir:
        """Check ``target`` and make its staging directory, before any episode runs.

        Raises:
            ResultsDirError: ``target`` holds something not ours (without ``overwrite``), lies
                under a file, or its directory cannot be written or created.
        """
        target = Path(os.path.abspath(target))
        here = Path.cwd().resolve()
        if target.resolve() == here or target.resolve() in here.parents:
            raise ResultsDirError(
                f"--out {target} is the current directory or holds it: name a results directory"
            )
        existing = target.parent
        while not existing.exists():
            existing = existing.parent
        if not existing.is_dir():
            raise ResultsDirError(f"--out {target} cannot be created: {existing} is a file, not a directory")
        if not _writable(existing):
            what = "cannot be created" if existing != target.parent else "cannot be written"
            raise ResultsDirError(f"--out {target} {what}: {existing} is not writable")
        try:
            notes = recover(target) if existing == target.parent else []
        except OSError as err:
            raise ResultsDirError(
                f"--out {target}: cleaning what an interrupted run left failed: {err}"
            ) from err
        problem = _describe_foreign(target)
        if problem and not overwrite:
            raise ResultsDirError(
                f"--out {target} {problem}: refusing to replace it. Name a new or empty directory, "
                f"or pass --overwrite to move it aside whole to {target.name}.old-<UTC time> "
                "(nothing is deleted)"
            )
        if not problem and target.is_dir() and any(target.iterdir()) and not _writable(target):
            raise ResultsDirError(
                f"--out {target}: the previous results in it cannot be removed (not writable)"
            )
        created = []
        for directory in reversed([target.parent, *target.parent.parents]):
            if not directory.exists():
                try:
                    directory.mkdir()
                except OSError as err:
                    cls._remove_created(created)
                    raise ResultsDirError(f"--out {target} cannot be created: {err}") from err
                created.append(directory)
        try:
            staging = Path(
                tempfile.mkdtemp(prefix=f".{target.name}.{_STAGING}-{os.getpid()}-", dir=target.parent)
            )
        except OSError as err:
            cls._remove_created(created)
            raise ResultsDirError(f"--out {target} cannot be written: {err}") from err
        command = list(command if command is not None else sys.argv)
        _write_manifest(staging, "staging", command, [])
        return cls(target, staging, command, bool(problem), created, notes)

    def commit(self) -> list[str]:
        """Swap the staged results in at :attr:`target` (renames only); returns notes for the user.

        Whatever was at the target is replaced: an empty directory or our previous results are
        removed after the swap, anything else (with ``overwrite``) is kept at ``NAME.old-<UTC time>``.
        """
        files = sorted(p.name for p in self.staging.iterdir() if p.name != MANIFEST)
        _write_manifest(self.staging, "complete", self.command, files)
        self.staging.chmod(0o755)
        target, notes = self.target, []
        if not os.path.lexists(target) or (
            target.is_dir() and not target.is_symlink() and not any(target.iterdir())
        ):
            os.replace(self.staging, target)
            return notes
        if self.move_aside or _describe_foreign(target) is not None:
            if not self.move_aside:
                raise ResultsDirError(f"--out {target} changed during the run: {_describe_foreign(target)}")
            aside = target.with_name(f"{target.name}.old-{_utc_stamp()}")
            k = 1
            while os.path.lexists(aside):
                k += 1
                aside = target.with_name(f"{target.name}.old-{_utc_stamp()}-{k}")
        else:
            aside = target.with_name(f".{target.name}.{_PREVIOUS}-{os.getpid()}-{secrets.token_hex(4)}")
        os.replace(target, aside)
        try:
            os.replace(self.staging, target)
        except BaseException:
            os.replace(aside, target)
            raise
        if self.move_aside:
            notes.append(f"moved what was at {target} to {aside}")
            return notes
        try:
            removed = _remove_ours(aside)
        except OSError as err:
            notes.append(f"kept the previous results at {aside}: removing them failed ({err})")
            return notes
        if not removed:
            notes.append(f"kept {aside}: it holds files the previous results did not list")
        return notes

    def keep_aside(self) -> Path:
        """Move the staged results to the visible sibling ``NAME.new-<UTC time>`` (when the swap
        cannot be made) and return where they are."""
        kept = self.target.with_name(f"{self.target.name}.new-{_utc_stamp()}")
        os.replace(self.staging, kept)
        return kept

    def discard(self) -> None:
        """Remove the staging directory and any parent :meth:`prepare` created (when empty)."""
        shutil.rmtree(self.staging, ignore_errors=True)
        self._remove_created(self.created)

    @staticmethod
    def _remove_created(created: list[Path]) -> None:
        for directory in reversed(created):
            try:
                directory.rmdir()
            except OSError:
                return
