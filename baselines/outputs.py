"""Output directories (evaluation results, training runs, datasets): checked before anything runs,
locked against a second writer, staged beside their target, swapped in by renames, and never
deleting or overwriting a file we did not write.

An output directory is recognised by its manifest, :data:`MANIFEST`: format name and version,
the command line, the time, and the inventory of what was written, every file (with its size and
modification time) and every folder, at any depth. ``--out`` may name:

- nothing yet: it is created, with any missing parents;
- an empty directory, or an output directory of ours (a complete manifest, nothing it does not
  list, and every listed file as it was written): it is replaced;
- anything else (a file, a symbolic link, a directory holding other files, a file of ours that
  was changed since): refused, naming what is in the way, unless ``overwrite``, which moves it
  aside whole to the sibling ``NAME.old-<UTC time>`` at the end of the run. Nothing of it is
  deleted.

One writer at a time: :meth:`ResultsDir.prepare` takes an exclusive lock on the sibling file
``.NAME.tracking-env-lock`` (:mod:`baselines.output_lock`: ``flock``, released by the kernel if
the process dies) and holds it until the commit or the discard; a second run towards ``NAME``
meanwhile is refused with the first one's pid, host, command and start time.

New results are written into a hidden sibling ``.NAME.tracking-env-staging-<pid>-<random>``. The
commit is renames only, with Ctrl-C and SIGTERM held back until it is done: the old results to
``.NAME.tracking-env-previous-<pid>-<random>`` (or to ``NAME.old-<UTC time>``), the staging to
``NAME``, then the files the old manifest lists are removed. A kill at any point leaves one
complete set at ``NAME`` or at one of those siblings; the next run towards ``NAME`` removes stale
staging, finishes an interrupted swap (a complete set is moved back to ``NAME`` when ``NAME`` is
missing) and says so.

A disk that fills up ends the run with one line naming the path, the space free and the space the
results had taken when it filled (:meth:`ResultsDir.no_space_message`); the staging is removed
and the previous results stay as they were.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import secrets
import shutil
import socket
import stat
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import Any

from baselines import output_lock
from baselines.provenance import portable_command
from baselines.signals import deferred_signals, exit_code, signal_name, sigterm_as_interrupt
from tracking_env.safe_files import FileRefusedError, parse_json, read_regular_file

#: The manifest's file name inside every output directory we write.
MANIFEST = ".tracking_env_results.json"
#: The manifest's ``format`` value and the version written (version 1 listed top-level files only,
#: without their sizes and times).
FORMAT = "tracking-env-results"
FORMAT_VERSION = 2
#: The names outputs written before the manifest existed can hold (they get a hint, not a pass):
#: evaluation results, training runs, imitation datasets and models.
_LEGACY_FILES = frozenset(
    {"episodes.csv", "summary.json", "returns.png", "observed.png", "sweep.png", "episode.gif"}
    | {"run.json", "policy.json", "policy.safetensors", "sb3_resume.zip", "model.zip", "eval.csv"}
    | {"returns.csv", "learning_curve.png", "tb", "checkpoints", "history.csv", "dataset.json"}
    | {
        f"{name}.npy"
        for name in ("map", "vector", "action_mask", "action", "action_values", "returns", "episode")
    }
)
_STAGING = "tracking-env-staging"
_PREVIOUS = "tracking-env-previous"
#: Most bytes read from a manifest or a lock file (ours are a few kB even for big runs).
_MAX_RECORD_BYTES = 16 << 20
#: ``errno`` values of a write that failed for want of space.
NO_SPACE = frozenset({errno.ENOSPC, errno.EDQUOT})


class ResultsDirError(ValueError):
    """``--out`` cannot be used: it holds something that is not ours, another run is writing it,
    or it cannot be written."""


class NoSpaceError(ResultsDirError):
    """``--out`` cannot be written for want of space on its device."""


class RunStoppedError(Exception):
    """A command-line run ends early: its one-line message (``str``) and its exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


# --------------------------------------------------------------------------- reading what is there


def _read_small(path: Path) -> bytes | None:
    """The bytes of the regular file ``path`` (at most :data:`_MAX_RECORD_BYTES`), or None when
    it is missing, unreadable or anything else."""
    try:
        return read_regular_file(path, _MAX_RECORD_BYTES, "record")
    except (OSError, FileRefusedError):
        return None


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The manifest of ``directory`` when it is one of ours (JSON, our format name), else None."""
    raw = _read_small(directory / MANIFEST)
    try:
        data = parse_json(raw, directory / MANIFEST, max_depth=4) if raw is not None else None
    except ValueError:
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("files"), list):
        return None
    return data


def _safe_relative(name: Any) -> PurePosixPath | None:
    """``name`` as a path strictly inside a directory (no absolute path, no ``..``), else None."""
    if not isinstance(name, str) or not name or "\\" in name or "\0" in name:
        return None
    path = PurePosixPath(name)
    if path.is_absolute() or any(part in ("", ".", "..") for part in path.parts):
        return None
    return path


def _listed(manifest: dict[str, Any]) -> tuple[dict[str, tuple[int, int] | None], set[str]]:
    """The files a manifest lists (relative path -> (bytes, modification time in ns) from its
    ``file_stats``, None where it records none, as version 1 did) and its directories; entries
    that are not safe relative paths are dropped."""
    stats = manifest.get("file_stats")
    stats = stats if isinstance(stats, dict) else {}
    files: dict[str, tuple[int, int] | None] = {}
    for entry in manifest.get("files", []):
        path = _safe_relative(entry)
        if path is None:
            continue
        recorded = stats.get(entry)
        valid = (
            isinstance(recorded, list)
            and len(recorded) == 2
            and all(isinstance(n, int) and not isinstance(n, bool) for n in recorded)
        )
        files[str(path)] = (recorded[0], recorded[1]) if valid else None
    directories = manifest.get("directories", [])
    listed_dirs = {
        str(path)
        for path in (_safe_relative(d) for d in (directories if isinstance(directories, list) else []))
        if path is not None
    }
    return files, listed_dirs


def _inventory(directory: Path) -> tuple[dict[str, tuple[int, int]], set[str]]:
    """Every entry under ``directory`` (symbolic links not followed; the manifest left out): the
    non-directories (relative path -> (bytes, modification time in ns)) and the directories.

    Raises:
        OSError: a folder cannot be listed.
    """
    files: dict[str, tuple[int, int]] = {}
    directories: set[str] = set()
    pending = [(directory, PurePosixPath())]
    while pending:
        folder, relative = pending.pop()
        with os.scandir(folder) as scan:
            for entry in scan:
                path = relative / entry.name
                if str(path) == MANIFEST:
                    continue
                info = entry.stat(follow_symlinks=False)
                if stat.S_ISDIR(info.st_mode):
                    directories.add(str(path))
                    pending.append((Path(entry.path), path))
                else:
                    files[str(path)] = (info.st_size, info.st_mtime_ns)
    return files, directories


def _differences(
    manifest: dict[str, Any], inventory: tuple[dict[str, tuple[int, int]], set[str]]
) -> list[str]:
    """What an ``inventory`` (:func:`_inventory`) holds that its ``manifest`` does not account for:
    files and folders it does not list, and listed files whose size or modification time changed."""
    listed_files, listed_dirs = _listed(manifest)
    files, directories = inventory
    # A folder we did not make is named once, not with everything in it.
    foreign_dirs = {
        d for d in directories - listed_dirs if str(PurePosixPath(d).parent) not in directories - listed_dirs
    }

    def under_foreign(name: str) -> bool:
        return any(str(parent) in foreign_dirs for parent in PurePosixPath(name).parents)

    extra = sorted(
        [name for name in set(files) - set(listed_files) if not under_foreign(name)]
        + [f"{d}/" for d in foreign_dirs]
    )
    changed = sorted(
        f"{name} (changed since it was written)"
        for name, recorded in listed_files.items()
        if recorded is not None and name in files and files[name] != recorded
    )
    return extra + changed


def _complete(directory: Path) -> bool:
    """True when ``directory`` is a complete output set of ours: a complete manifest, every file it
    lists present and as written, and nothing else."""
    manifest = read_manifest(directory)
    if manifest is None or manifest.get("state") != "complete":
        return False
    try:
        inventory = _inventory(directory)
    except OSError:
        return False
    return not _differences(manifest, inventory) and set(inventory[0]) == set(_listed(manifest)[0])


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
    try:
        foreign = _differences(manifest, _inventory(target))
    except OSError as err:
        return f"cannot be listed ({err.strerror})"
    if foreign:
        shown = ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
        return f"is a results directory holding files we did not write ({shown})"
    return None


# --------------------------------------------------------------------------- writing and removing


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


def _write_manifest(
    directory: Path,
    state: str,
    command: list[str],
    files: Mapping[str, tuple[int, int] | None],
    dirs: Iterable[str],
) -> None:
    """Write ``directory``'s manifest atomically (a temporary file renamed over it): ``files``
    maps each relative path to its (bytes, modification time in ns), or None when unknown.

    The paths go to ``files`` (a list of names, as version 1 had) and their sizes and times to
    ``file_stats``, so an older reader sees a list it knows and refuses the folders it does not."""
    data = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "state": state,
        "command": portable_command(command),
        "written_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "files": sorted(files),
        "file_stats": {name: list(known) for name, known in sorted(files.items()) if known is not None},
        "directories": sorted(dirs),
    }
    temporary = directory / f"{MANIFEST}.tmp"
    temporary.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(temporary, directory / MANIFEST)


def _inside(directory: Path, relative: str) -> Path | None:
    """``directory / relative`` when every folder on the way is a real folder (no symbolic link
    leads out of ``directory``), else None."""
    path = directory
    parts = PurePosixPath(relative).parts
    for part in parts[:-1]:
        path = path / part
        try:
            if not stat.S_ISDIR(os.lstat(path).st_mode):
                return None
        except OSError:
            return None
    return path / parts[-1]


def _remove_ours(directory: Path) -> bool:
    """Delete the files ``directory``'s manifest lists (those still as written), then the folders
    it lists, the manifest and the directory; anything it does not list is kept (and so is every
    folder on its way). Returns whether the directory is gone."""
    manifest = read_manifest(directory)
    if manifest is None:
        return False
    files, directories = _listed(manifest)
    if manifest.get("state") != "removing":
        _write_manifest(directory, "removing", list(manifest.get("command", [])), files, directories)
    for name, recorded in files.items():
        path = _inside(directory, name)
        if path is None:
            continue
        try:
            info = os.lstat(path)
        except OSError:
            continue
        if stat.S_ISDIR(info.st_mode) or (
            recorded is not None and recorded != (info.st_size, info.st_mtime_ns)
        ):
            continue
        path.unlink(missing_ok=True)
    for name in sorted(directories, key=lambda d: -len(PurePosixPath(d).parts)):
        path = _inside(directory, name)
        if path is not None:
            with contextlib.suppress(OSError):
                path.rmdir()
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
        if not any(path.iterdir()):
            path.rmdir()  # an empty folder of ours: a staging not yet written, or a removal's last step
        elif kind == _STAGING and read_manifest(path) is not None:
            shutil.rmtree(path)
        elif kind == _STAGING or not _remove_ours(path):
            continue
        what = (
            "the staging of an interrupted run"
            if kind == _STAGING
            else "results an interrupted run had replaced"
        )
        notes.append(f"removed {path.name}, {what}")
    return notes


# --------------------------------------------------------------------------- the output directory


def _lock(target: Path, command: list[str]) -> int:
    """:func:`baselines.output_lock.acquire`, its refusal a :class:`ResultsDirError`."""
    try:
        return output_lock.acquire(target, command)
    except output_lock.LockError as err:
        raise ResultsDirError(str(err)) from None


def _tree_bytes(directory: Path) -> int:
    """Bytes of the files under ``directory`` (0 when it cannot be listed)."""
    try:
        return sum(size for size, _ in _inventory(directory)[0].values())
    except OSError:
        return 0


def _mib(n_bytes: int) -> str:
    return f"{n_bytes / 2**20:.1f} MiB"


@dataclass
class ResultsDir:
    """An output directory being written: checked and locked by :meth:`prepare`, filled in
    :attr:`staging`, swapped in by :meth:`commit` or dropped by :meth:`discard`.

    Also a context manager: leaving the block without a commit discards the staging.
    """

    target: Path
    staging: Path
    command: list[str]
    move_aside: bool
    created: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    lock_fd: int | None = None
    committed: bool = False

    @classmethod
    def prepare(
        cls, target: Path | str, overwrite: bool = False, command: list[str] | None = None
    ) -> ResultsDir:
        """Check and lock ``target`` and make its staging directory, before any work runs.

        Raises:
            ResultsDirError: ``target`` is (or holds) the current directory, holds something not
                ours (without ``overwrite``), is being written by another run, lies under a file,
                or its directory cannot be written or created (a full disk included).
        """
        target = Path(os.path.abspath(target))
        command = list(command if command is not None else sys.argv)
        here = Path.cwd().resolve()
        if target.resolve() == here or target.resolve() in here.parents:
            raise ResultsDirError(
                f"--out {target} is the current directory or holds it: name a new directory for the output"
            )
        existing = target.parent
        while not existing.exists():
            existing = existing.parent
        if not existing.is_dir():
            raise ResultsDirError(f"--out {target} cannot be created: {existing} is a file, not a directory")
        if not _writable(existing):
            what = "cannot be created" if existing != target.parent else "cannot be written"
            raise ResultsDirError(f"--out {target} {what}: {existing} is not writable")
        if existing != target.parent:
            return cls._create(target, command, overwrite=False, notes=[])
        lock_fd = _lock(target, command)
        try:
            try:
                notes = recover(target)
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
        except BaseException:
            output_lock.release(target, lock_fd)
            raise
        return cls._create(target, command, bool(problem), notes, lock_fd)

    @classmethod
    def _create(
        cls, target: Path, command: list[str], overwrite: bool, notes: list[str], lock_fd: int | None = None
    ) -> ResultsDir:
        """Make the missing parents, take the lock (unless held) and make the staging directory."""
        created: list[Path] = []
        staging = None
        try:
            for directory in reversed([target.parent, *target.parent.parents]):
                if not directory.exists():
                    try:
                        directory.mkdir()
                    except OSError as err:
                        raise ResultsDirError(f"--out {target} cannot be created: {err}") from err
                    created.append(directory)
            if lock_fd is None:
                lock_fd = _lock(target, command)
            try:
                staging = Path(
                    tempfile.mkdtemp(prefix=f".{target.name}.{_STAGING}-{os.getpid()}-", dir=target.parent)
                )
                _write_manifest(staging, "staging", command, {}, [])
            except OSError as err:
                if err.errno in NO_SPACE:
                    free = shutil.disk_usage(target.parent).free
                    raise NoSpaceError(
                        f"--out {target} cannot be written: no space left on the device of {target.parent} "
                        f"({_mib(free)} free)"
                    ) from err
                raise ResultsDirError(f"--out {target} cannot be written: {err}") from err
        except BaseException:
            if staging is not None:
                shutil.rmtree(staging, ignore_errors=True)
            if lock_fd is not None:
                output_lock.release(target, lock_fd)
            cls._remove_created(created)
            raise
        return cls(target, staging, command, overwrite, created, notes, lock_fd)

    def __enter__(self) -> ResultsDir:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        if not self.committed:
            self.discard()

    def commit(self) -> list[str]:
        """Swap the staged results in at :attr:`target` (renames only, Ctrl-C and SIGTERM held
        back until done) and release the lock; returns notes for the user.

        Whatever was at the target is replaced: an empty directory or our previous results are
        removed after the swap, anything else (with ``overwrite``) is kept at ``NAME.old-<UTC time>``.

        Raises:
            ResultsDirError: something not ours appeared at the target during the run.
            OSError: the manifest or a rename failed (the staging is then left as it is).
        """
        files, directories = _inventory(self.staging)
        _write_manifest(self.staging, "complete", self.command, dict(files), directories)
        self.staging.chmod(0o755)
        with deferred_signals():
            notes = self._swap()
            self.committed = True
            self._unlock()
        return notes

    def _swap(self) -> list[str]:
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
            notes.append(f"kept {aside}: it holds files the previous results did not list, or changed ones")
        return notes

    def keep_aside(self) -> Path:
        """Move the staged results to the visible sibling ``NAME.new-<UTC time>`` (when the swap
        cannot be made), release the lock and return where they are."""
        kept = self.target.with_name(f"{self.target.name}.new-{_utc_stamp()}")
        os.replace(self.staging, kept)
        self.committed = True
        self._unlock()
        return kept

    def discard(self) -> None:
        """Remove the staging directory and any parent :meth:`prepare` created (when empty), and
        release the lock; nothing after a commit."""
        if self.committed:
            return
        shutil.rmtree(self.staging, ignore_errors=True)
        self._unlock()
        self._remove_created(self.created)

    def no_space_message(self, err: OSError) -> str:
        """One line for a write into the staging that failed for want of space (``err``): the
        path, the space free there and what the results had taken when it filled. Call it
        before :meth:`discard`."""
        where = err.filename or self.staging
        free = shutil.disk_usage(self.target.parent).free
        written = _tree_bytes(self.staging)
        return (
            f"no space left on the device writing {where}: {_mib(free)} free, and the output had "
            f"reached {_mib(written)} when the disk filled (it needs more than that); {self.target} "
            "is as it was"
        )

    def _unlock(self) -> None:
        if self.lock_fd is not None:
            output_lock.release(self.target, self.lock_fd)
            self.lock_fd = None

    @staticmethod
    def _remove_created(created: list[Path]) -> None:
        for directory in reversed(created):
            try:
                directory.rmdir()
            except OSError:
                return


# --------------------------------------------------------------------------- in a command-line tool


@contextlib.contextmanager
def staged(
    out: Path | str, overwrite: bool, command: list[str], results: ResultsDir | None = None
) -> Iterator[Path]:
    """The staging directory to write the output for ``out`` into: that of ``results`` when a
    caller prepared it (the caller commits), else of a :class:`ResultsDir` prepared here and
    committed when the block ends without an error (discarded when it raises)."""
    if results is not None:
        yield results.staging
        return
    with ResultsDir.prepare(out, overwrite, command) as own:
        yield own.staging
        own.commit()


def run_command(
    parser: argparse.ArgumentParser,
    out: Path,
    overwrite: bool,
    command: list[str],
    work: Callable[[ResultsDir], Sequence[str]],
    what: str = "results",
    echo: Callable[[str], None] = print,
) -> int:
    """A command-line run writing into ``out``, start to end; returns its exit code.

    Prepares ``out`` (a refused one exits 2 through ``parser.error``), runs ``work`` on the
    :class:`ResultsDir` (it writes into its staging and returns the lines to print once the
    output is in place), commits, prints the notes (stderr) and the lines (``echo``). SIGTERM is
    an interrupt meanwhile. Every early end says one line on stderr and gives its exit code: 1
    for a full disk or an output that could not be swapped in (kept beside), 130 for Ctrl-C, 143
    for SIGTERM, with the staging removed and ``out`` as it was (or, after the swap, holding the
    new ``what``).
    """
    try:
        with sigterm_as_interrupt():
            results = _prepare_out(parser, out, overwrite, command)
            with _writing(results, what):
                lines = work(results)
                for note in _commit_or_keep(results, what):
                    print(note, file=sys.stderr)
                for line in lines:
                    echo(line)
    except RunStoppedError as stop:
        print(stop, file=sys.stderr)
        return stop.code
    return 0


@contextlib.contextmanager
def _writing(results: ResultsDir, what: str = "results") -> Iterator[ResultsDir]:
    """The body of :func:`run_command`, writing into ``results`` (which it commits).

    On leaving without a commit the staging is discarded; an interrupt (Ctrl-C, or SIGTERM under
    :func:`baselines.signals.sigterm_as_interrupt`) then raises :class:`RunStoppedError` with one line
    saying where the ``what`` are and the signal's exit code, and a full disk :class:`RunStoppedError` with
    :meth:`ResultsDir.no_space_message` and exit code 1. Other errors propagate.
    """
    try:
        yield results
    except KeyboardInterrupt as interrupt:
        where = (
            f"the new {what} are in {results.target}"
            if results.committed
            else f"no {what} written, {results.target} is as it was"
        )
        results.discard()
        raise RunStoppedError(f"stopped by {signal_name(interrupt)}: {where}", exit_code(interrupt)) from None
    except OSError as err:
        if err.errno not in NO_SPACE or results.committed:
            results.discard()
            raise
        message = results.no_space_message(err)
        results.discard()
        raise RunStoppedError(message, 1) from None
    finally:
        results.discard()


def _prepare_out(
    parser: argparse.ArgumentParser, out: Path, overwrite: bool, command: list[str]
) -> ResultsDir:
    """:meth:`ResultsDir.prepare` for a command-line tool: a refused ``--out`` (or one another run
    is writing) exits 2 through ``parser.error``; a full disk, or an interrupt while preparing,
    raises :class:`RunStoppedError` with one line."""
    try:
        return ResultsDir.prepare(out, overwrite, command)
    except NoSpaceError as err:
        raise RunStoppedError(str(err), 1) from None
    except ResultsDirError as err:
        parser.error(str(err))
    except KeyboardInterrupt as interrupt:
        raise RunStoppedError(
            f"stopped by {signal_name(interrupt)} before anything was written: {out} is as it was",
            exit_code(interrupt),
        ) from None


def _commit_or_keep(results: ResultsDir, what: str = "results") -> list[str]:
    """:meth:`ResultsDir.commit`; when the swap cannot be made (the target changed meanwhile, a
    rename failed), the staged ``what`` are kept aside (:meth:`ResultsDir.keep_aside`) and
    :class:`RunStoppedError` (exit code 1) says where. A full disk propagates."""
    try:
        return results.commit()
    except (ResultsDirError, OSError) as err:
        if not results.staging.exists() or getattr(err, "errno", None) in NO_SPACE:
            raise  # a full disk: :func:`_writing` says so and removes the staging
        kept = results.keep_aside()
        raise RunStoppedError(
            f"could not replace {results.target} ({err}); the {what} are in {kept}", 1
        ) from None
