"""Results directories: what --out may be, the swap by renames, and recovery after a kill."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import threading
from pathlib import Path
from typing import Any

import pytest

from baselines import outputs
from baselines.outputs import MANIFEST, ResultsDir, ResultsDirError, recover


def write_set(target: Path, content: str, overwrite: bool = False) -> ResultsDir:
    """Stage one results file holding ``content`` for ``target`` (not yet committed)."""
    results = ResultsDir.prepare(target, overwrite, command=["test", content])
    (results.staging / "episodes.csv").write_text(content)
    (results.staging / "summary.json").write_text(json.dumps({"content": content}))
    return results


def commit_set(target: Path, content: str, overwrite: bool = False) -> list[str]:
    return write_set(target, content, overwrite).commit()


def content_of(directory: Path) -> str | None:
    """The content of a complete set at ``directory`` (None when it is not one)."""
    if not outputs._complete(directory):
        return None
    text = (directory / "episodes.csv").read_text()
    assert json.loads((directory / "summary.json").read_text()) == {"content": text}
    return text


def siblings(target: Path) -> list[str]:
    return sorted(p.name for p in target.parent.iterdir() if p.name != target.name)


def lock_name(target: Path) -> str:
    return f".{target.name}.tracking-env-lock"


def die(results: ResultsDir) -> None:
    """What the kernel does when the writer dies: its lock is released (the lock file stays)."""
    assert results.lock_fd is not None
    os.close(results.lock_fd)
    results.lock_fd = None


# --------------------------------------------------------------------------- what --out may be


def test_a_missing_target_and_its_parents_are_created(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "results"
    results = write_set(target, "one")
    # Only the lock and the hidden staging exist until the commit.
    assert not target.exists() and siblings(target) == [lock_name(target), results.staging.name]
    assert results.staging.name.startswith(f".results.tracking-env-staging-{os.getpid()}-")
    assert results.commit() == []
    assert content_of(target) == "one" and siblings(target) == []
    manifest = json.loads((target / MANIFEST).read_text())
    assert manifest["files"] == ["episodes.csv", "summary.json"]
    assert [manifest["file_stats"][name][0] for name in manifest["files"]] == [3, len('{"content": "one"}')]
    assert all(stat[1] == (target / name).stat().st_mtime_ns for name, stat in manifest["file_stats"].items())
    assert manifest["command"] == ["test", "one"] and manifest["directories"] == []
    assert manifest["format"] == "tracking-env-results" and manifest["version"] == 2


def test_an_empty_directory_and_our_previous_results_are_replaced(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.mkdir()
    commit_set(target, "one")
    assert content_of(target) == "one"
    commit_set(target, "two")
    assert content_of(target) == "two" and siblings(target) == []


@pytest.mark.parametrize("kind", ["file", "foreign dir", "ours plus a user file", "unfinished", "symlink"])
def test_what_is_not_ours_is_refused_and_left_as_it_was(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "results"
    if kind == "file":
        target.write_text("thesis")
        message = "is a file"
    elif kind == "foreign dir":
        target.mkdir()
        (target / "thesis.tex").write_text("thesis")
        message = r"non-empty directory \(thesis.tex\) without our manifest"
    elif kind == "ours plus a user file":
        commit_set(target, "one")
        (target / "notes.txt").write_text("thesis")
        message = r"holding files we did not write \(notes.txt\)"
    elif kind == "unfinished":
        target.mkdir()
        outputs._write_manifest(target, "staging", ["test"], {}, [])
        message = r"is an unfinished results directory \(manifest state 'staging'\)"
    else:
        (tmp_path / "elsewhere").mkdir()
        target.symlink_to(tmp_path / "elsewhere")
        message = "is a symbolic link"
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    with pytest.raises(ResultsDirError, match=message + r".*pass --overwrite to move it aside"):
        ResultsDir.prepare(target)
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == before


def test_results_from_before_manifests_are_refused_with_a_hint(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.mkdir()
    for name in ("episodes.csv", "summary.json", "observed.png"):
        (target / name).write_text("old")
    with pytest.raises(
        ResultsDirError, match=r"looks like results of a version before manifests.*--overwrite"
    ):
        ResultsDir.prepare(target)
    (target / "notes.txt").write_text("mine")
    with pytest.raises(ResultsDirError) as refused:
        ResultsDir.prepare(target)
    assert "looks like" not in str(refused.value)


def test_overwrite_moves_a_foreign_directory_aside_whole(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.mkdir()
    (target / "thesis.tex").write_text("chapter 1")
    (target / "figures").mkdir()
    (target / "figures" / "a.png").write_bytes(b"png")
    results = write_set(target, "one", overwrite=True)
    # Nothing moves before the commit (the episodes run in between).
    assert (target / "thesis.tex").read_text() == "chapter 1"
    (note,) = results.commit()
    assert content_of(target) == "one"
    (old,) = siblings(target)
    assert old.startswith("results.old-") and note == f"moved what was at {target} to {tmp_path / old}"
    assert (tmp_path / old / "thesis.tex").read_text() == "chapter 1"
    assert (tmp_path / old / "figures" / "a.png").read_bytes() == b"png"


def test_overwrite_moves_a_file_aside(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.write_text("thesis")
    commit_set(target, "one", overwrite=True)
    (old,) = siblings(target)
    assert content_of(target) == "one" and (tmp_path / old).read_text() == "thesis"


def test_a_target_under_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(ResultsDirError, match=r"cannot be created: .*file is a file, not a directory"):
        ResultsDir.prepare(tmp_path / "file" / "sub" / "results", overwrite=True)
    assert (tmp_path / "file").read_text() == "x"


def deny_writes(monkeypatch: pytest.MonkeyPatch, denied: Path) -> None:
    """``os.access`` says ``denied`` is not writable (tests run as root, who may write anywhere)."""
    real = os.access

    def access(path: Any, mode: int, **kwargs: Any) -> bool:
        if Path(path) == denied and mode & os.W_OK:
            return False
        return real(path, mode, **kwargs)

    monkeypatch.setattr(outputs.os, "access", access)


def test_a_read_only_parent_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    deny_writes(monkeypatch, tmp_path)
    with pytest.raises(
        ResultsDirError, match=rf"--out {tmp_path / 'results'} cannot be written: .* not writable"
    ):
        ResultsDir.prepare(tmp_path / "results")
    # A missing parent that cannot be created, under the same read-only directory.
    with pytest.raises(ResultsDirError, match=rf"cannot be created: {tmp_path} is not writable"):
        ResultsDir.prepare(tmp_path / "missing" / "results")
    assert list(tmp_path.iterdir()) == []


def test_previous_results_that_cannot_be_removed_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "results"
    commit_set(target, "one")
    deny_writes(monkeypatch, target)
    with pytest.raises(ResultsDirError, match="cannot be removed"):
        ResultsDir.prepare(target)
    assert content_of(target) == "one" and siblings(target) == []


def test_discard_removes_the_staging_and_the_parents_it_created(tmp_path: Path) -> None:
    (tmp_path / "kept").mkdir()
    results = write_set(tmp_path / "kept" / "new" / "deeper" / "results", "one")
    results.discard()
    assert [p.name for p in tmp_path.rglob("*")] == ["kept"]


def test_the_current_directory_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for target in (".", str(tmp_path.parent)):
        with pytest.raises(ResultsDirError, match="is the current directory or holds it"):
            ResultsDir.prepare(target)


# --------------------------------------------------------------------------- interruptions


class Killed(BaseException):
    """The process died here: nothing after it runs, not even an except clause's clean-up."""


def kill_at(monkeypatch: pytest.MonkeyPatch, name: str, call: int) -> list[int]:
    """From call number ``call`` of ``os.<name>`` (1-based) on, raise :class:`Killed`."""
    real, calls = getattr(os, name), [0]

    def dying(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] >= call:
            raise Killed
        return real(*args, **kwargs)

    monkeypatch.setattr(outputs.os, name, dying)
    return calls


def interrupt_at(monkeypatch: pytest.MonkeyPatch, name: str, call: int) -> list[int]:
    """Call number ``call`` of ``os.<name>`` raises KeyboardInterrupt; every other call goes through."""
    real, calls = getattr(os, name), [0]

    def interrupted(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] == call:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(outputs.os, name, interrupted)
    return calls


# A replacing commit renames: (1) the staging manifest into place, (2) the old results aside,
# (3) the staging in; then removing the old set (4) rewrites its manifest and unlinks its files.
REPLACES = [1, 2, 3, 4]


@pytest.mark.parametrize("call", REPLACES)
def test_an_interrupt_at_each_rename_keeps_one_complete_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, call: int
) -> None:
    target = tmp_path / "results"
    commit_set(target, "old")
    results = write_set(target, "new")
    calls = interrupt_at(monkeypatch, "replace", call)
    with pytest.raises(KeyboardInterrupt):
        results.commit()
    results.discard()
    assert calls[0] >= call
    # Up to the third rename the old set stays (the third is undone); at the fourth the new set is in.
    assert content_of(target) == ("new" if call == 4 else "old")
    monkeypatch.setattr(outputs, "_alive", lambda pid: False)
    recover(target)
    assert content_of(target) == ("new" if call == 4 else "old") and siblings(target) == []


# Removing the old set unlinks its two files (1, 2) and its manifest (3), then removes its
# folder (rmdir 1): a kill between the last two leaves an empty folder of ours.
@pytest.mark.parametrize(
    ("name", "call"),
    [*(("replace", k) for k in REPLACES), ("unlink", 1), ("unlink", 2), ("unlink", 3), ("rmdir", 1)],
)
def test_a_kill_at_each_step_leaves_a_complete_set_that_the_next_run_recovers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, call: int
) -> None:
    target = tmp_path / "results"
    commit_set(target, "old")
    results = write_set(target, "new")
    kill_at(monkeypatch, name, call)
    with pytest.raises(Killed):
        results.commit()
    monkeypatch.undo()
    die(results)
    # Right after the kill: the target is a complete set or missing, never a mix, and a complete
    # set is at the target or at a sibling; the dead writer's lock file stays.
    at_target = content_of(target)
    assert at_target is not None or not target.exists()
    hidden = [tmp_path / s for s in siblings(target) if s != lock_name(target)]
    assert all(s.startswith(".results.tracking-env-") for s in siblings(target))
    assert at_target is not None or any(content_of(p) is not None for p in hidden)
    # The next run (the killed writer's pid no longer running) restores and cleans.
    monkeypatch.setattr(outputs, "_alive", lambda pid: False)
    notes = ResultsDir.prepare(target).notes
    assert len(notes) == len(hidden) and siblings(target) == [lock_name(target), *siblings(target)[1:]]
    assert [s for s in siblings(target) if "staging" not in s] == [lock_name(target)]
    expected = "old" if (name, call) in (("replace", 1), ("replace", 2)) else "new"
    assert content_of(target) == expected


def test_recovery_leaves_a_running_writer_and_what_is_not_ours_alone(tmp_path: Path) -> None:
    target = tmp_path / "results"
    commit_set(target, "old")
    running = write_set(target, "new")  # our own pid: a writer still running
    foreign = tmp_path / f".results.tracking-env-staging-{2**22 + 7}-x"
    foreign.mkdir()
    (foreign / "data.bin").write_bytes(b"not ours")
    assert recover(target) == []
    assert running.staging.exists() and (foreign / "data.bin").read_bytes() == b"not ours"
    assert content_of(target) == "old"


def test_the_next_prepare_removes_stale_staging(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "results"
    stale = write_set(target, "killed before its commit")
    die(stale)
    empty = tmp_path / ".results.tracking-env-staging-1-abc"
    empty.mkdir()
    monkeypatch.setattr(outputs, "_alive", lambda pid: False)
    results = ResultsDir.prepare(target)
    assert not stale.staging.exists() and not empty.exists()
    assert len(results.notes) == 2 and all("staging of an interrupted run" in n for n in results.notes)
    assert siblings(target) == [lock_name(target), results.staging.name]


# --------------------------------------------------------------------------- folders inside


def write_run(target: Path, content: str) -> ResultsDir:
    """Stage a run-like set with folders (``tb/PPO_1/events``, ``checkpoints/model_1.zip``, an
    empty ``logs/``) for ``target`` (not yet committed)."""
    results = ResultsDir.prepare(target, command=["test", content])
    (results.staging / "run.json").write_text(content)
    (results.staging / "tb" / "PPO_1").mkdir(parents=True)
    (results.staging / "tb" / "PPO_1" / "events").write_text(content)
    (results.staging / "checkpoints").mkdir()
    (results.staging / "checkpoints" / "model_1.zip").write_text(content)
    (results.staging / "logs").mkdir()
    return results


def test_a_set_with_folders_is_listed_whole_and_replaced_whole(tmp_path: Path) -> None:
    target = tmp_path / "run"
    write_run(target, "one").commit()
    manifest = json.loads((target / MANIFEST).read_text())
    assert manifest["files"] == ["checkpoints/model_1.zip", "run.json", "tb/PPO_1/events"]
    assert manifest["directories"] == ["checkpoints", "logs", "tb", "tb/PPO_1"]
    assert outputs._complete(target)
    write_run(target, "two").commit()
    assert (target / "tb" / "PPO_1" / "events").read_text() == "two" and siblings(target) == []


@pytest.mark.parametrize(
    ("added", "shown"),
    [
        ("checkpoints/my_best_model.zip", "checkpoints/my_best_model.zip"),
        ("tb/mynotes/important.txt", "tb/mynotes/)"),
        ("logs/notes.txt", "logs/notes.txt"),
        ("figures/", "figures/"),
    ],
)
def test_a_users_file_deep_inside_a_previous_set_is_refused_and_kept(
    tmp_path: Path, added: str, shown: str
) -> None:
    target = tmp_path / "run"
    write_run(target, "one").commit()
    path = target / added
    path.parent.mkdir(parents=True, exist_ok=True)
    if added.endswith("/"):
        path.mkdir()  # an empty folder of the user's
    else:
        path.write_text("precious")
    with pytest.raises(ResultsDirError, match=rf"holding files we did not write \({re.escape(shown)}"):
        ResultsDir.prepare(target)
    assert path.exists() and (target / "run.json").read_text() == "one"
    # --overwrite moves the whole set aside, the user's file with it.
    results = ResultsDir.prepare(target, overwrite=True)
    (results.staging / "run.json").write_text("two")
    results.commit()
    (old,) = siblings(target)
    assert (tmp_path / old / added).exists() and (tmp_path / old / "run.json").read_text() == "one"
    assert not (target / added).exists() and (target / "run.json").read_text() == "two"


def test_a_file_of_ours_that_was_changed_is_not_replaced(tmp_path: Path) -> None:
    target = tmp_path / "run"
    write_run(target, "one").commit()
    events = target / "tb" / "PPO_1" / "events"
    events.write_text("two")  # same size, edited later: no longer what we wrote
    os.utime(events, ns=(0, 10**9))
    with pytest.raises(ResultsDirError, match=r"tb/PPO_1/events \(changed since it was written\)"):
        ResultsDir.prepare(target)
    assert events.read_text() == "two"


def test_removing_a_previous_set_keeps_what_it_does_not_list(tmp_path: Path) -> None:
    """The last line of defence, for a file added between the check and the swap."""
    old = tmp_path / "old"
    write_run(old, "one").commit()
    (old / "tb" / "mine.txt").write_text("precious")
    (old / "checkpoints" / "model_1.zip").write_text("edited")
    assert not outputs._remove_ours(old)
    assert (old / "tb" / "mine.txt").read_text() == "precious"
    assert (old / "checkpoints" / "model_1.zip").read_text() == "edited"
    assert not (old / "run.json").exists() and not (old / "tb" / "PPO_1").exists()


def test_a_listed_path_through_a_symbolic_link_is_not_followed(tmp_path: Path) -> None:
    old = tmp_path / "old"
    write_run(old, "one").commit()
    recorded = os.stat(old / "tb" / "PPO_1" / "events")
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "PPO_1").mkdir(parents=True)
    # Not ours, though of the same name, size and time as the file the manifest lists.
    (elsewhere / "PPO_1" / "events").write_text("one")
    os.utime(elsewhere / "PPO_1" / "events", ns=(recorded.st_atime_ns, recorded.st_mtime_ns))
    (old / "tb" / "PPO_1" / "events").unlink()
    (old / "tb" / "PPO_1").rmdir()
    (old / "tb" / "PPO_1").symlink_to(elsewhere / "PPO_1")
    assert not outputs._remove_ours(old)
    assert (elsewhere / "PPO_1" / "events").read_text() == "one"


def test_a_manifest_that_names_paths_outside_is_not_obeyed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    size, mtime = victim.stat().st_size, victim.stat().st_mtime_ns
    old = tmp_path / "old"
    old.mkdir()
    names = ["../victim.txt", str(victim), "a/../../victim.txt"]
    manifest = {
        "format": "tracking-env-results",
        "version": 2,
        "state": "complete",
        "files": names,
        "file_stats": {name: [size, mtime] for name in names},
        "directories": ["..", "/", str(tmp_path)],
    }
    (old / MANIFEST).write_text(json.dumps(manifest))
    assert outputs._remove_ours(old) and not old.exists()
    assert victim.read_text() == "precious" and tmp_path.is_dir()


# --------------------------------------------------------------------------- one writer at a time

HOLDER = """
import sys
from baselines.outputs import ResultsDir
results = ResultsDir.prepare(sys.argv[1], command=["holder", "--seed", "100"])
(results.staging / "episodes.csv").write_text("seed 100")
print("ready", flush=True)
sys.stdin.readline()
results.commit()
print("committed", flush=True)
"""


def test_a_second_writer_is_refused_naming_the_first_and_nothing_is_lost(tmp_path: Path) -> None:
    import subprocess
    import sys

    target = tmp_path / "results"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(target)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "ready\n"
        with pytest.raises(
            ResultsDirError,
            match=rf"--out {target} is being written by process {holder.pid} on .*holder --seed 100.*started "
            r"\d{4}-.*: wait for it to finish, or name another directory",
        ):
            ResultsDir.prepare(target, command=["second", "--seed", "200"])
        assert sorted(p.name for p in tmp_path.iterdir())[0] == lock_name(target)
    finally:
        out, _ = holder.communicate("go\n", timeout=60)
    assert out == "committed\n" and (target / "episodes.csv").read_text() == "seed 100"
    assert siblings(target) == []  # the lock file went with the lock
    # Once the first has finished, the second may replace its results.
    commit_set(target, "seed 200")
    assert content_of(target) == "seed 200"


def test_the_lock_of_a_killed_writer_is_taken_over(tmp_path: Path) -> None:
    target = tmp_path / "results"
    dead = write_set(target, "killed")
    die(dead)
    assert lock_name(target) in siblings(target)
    monkeypatch_alive = outputs._alive
    try:
        outputs._alive = lambda pid: False  # type: ignore[assignment]
        results = write_set(target, "next")
        results.commit()
    finally:
        outputs._alive = monkeypatch_alive  # type: ignore[assignment]
    assert content_of(target) == "next" and siblings(target) == []


def test_a_refused_prepare_releases_the_lock(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.mkdir()
    (target / "thesis.tex").write_text("x")
    with pytest.raises(ResultsDirError, match="without our manifest"):
        ResultsDir.prepare(target)
    assert siblings(target) == []
    with pytest.raises(ResultsDirError, match="without our manifest"):
        ResultsDir.prepare(target)  # not "being written by": the first one let go


def test_a_lock_path_that_is_not_a_file_is_refused(tmp_path: Path) -> None:
    target = tmp_path / "results"
    (tmp_path / lock_name(target)).mkdir()
    with pytest.raises(ResultsDirError, match="cannot make its lock file"):
        ResultsDir.prepare(target)
    assert siblings(target) == [lock_name(target)]


# --------------------------------------------------------------------------- a full disk, a signal


def test_a_full_disk_at_prepare_leaves_nothing_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "results"
    commit_set(target, "old")

    def full(*args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x"))

    monkeypatch.setattr(outputs, "_write_manifest", full)
    with pytest.raises(
        ResultsDirError, match=rf"--out {target} cannot be written: no space left on the device of"
    ):
        ResultsDir.prepare(target)
    monkeypatch.undo()
    assert content_of(target) == "old" and siblings(target) == []
    with pytest.raises(ResultsDirError, match="no space left"):
        monkeypatch.setattr(outputs, "_write_manifest", full)
        ResultsDir.prepare(tmp_path / "new" / "results")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_the_no_space_message_names_the_path_and_the_space(tmp_path: Path) -> None:
    target = tmp_path / "results"
    results = write_set(target, "x" * 3000)
    err = OSError(errno.ENOSPC, "No space left on device", str(results.staging / "returns.png"))
    message = results.no_space_message(err)
    results.discard()
    assert message.startswith(f"no space left on the device writing {results.staging / 'returns.png'}: ")
    assert re.search(r"\d+\.\d MiB free, and the output had reached 0\.0 MiB", message)
    assert message.endswith(f"{target} is as it was") and "\n" not in message


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_commit_waits_for_its_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, signum: int
) -> None:
    """Ctrl-C (or SIGTERM) that arrives between two renames of the swap is held back: the new
    set is in, the old one removed, and only then the interrupt is raised."""
    from baselines.signals import Terminated, sigterm_as_interrupt

    target = tmp_path / "results"
    commit_set(target, "old")
    results = write_set(target, "new")
    real, calls = os.replace, [0]

    def replace(*args: Any, **kwargs: Any) -> None:
        calls[0] += 1
        if calls[0] == 2:  # the old set is about to be moved aside
            # To this thread, so that it has arrived when the call returns (a signal to the
            # process may be taken by another of its threads and handled some time later).
            signal.pthread_kill(threading.get_ident(), signum)
        real(*args, **kwargs)

    monkeypatch.setattr(outputs.os, "replace", replace)
    # Ctrl-C raises KeyboardInterrupt here whatever this process inherited (a shell starts its
    # background jobs with SIGINT ignored).
    interrupt = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with (
            sigterm_as_interrupt(),
            pytest.raises(Terminated if signum == signal.SIGTERM else KeyboardInterrupt),
        ):
            results.commit()
    finally:
        signal.signal(signal.SIGINT, interrupt)
    monkeypatch.undo()
    assert results.committed and content_of(target) == "new" and siblings(target) == []
