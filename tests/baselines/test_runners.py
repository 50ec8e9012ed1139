"""Where episodes run: the worker cap, stopping the pool, SIGTERM, and workers dying with the parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from baselines import runners
from baselines.runners import run_jobs
from baselines.signals import Terminated, sigterm_as_interrupt

ROOT = Path(__file__).resolve().parents[2]
linux_only = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc (Linux)")
# ``python -m baselines.evaluate`` as a terminal starts it. Python leaves SIGINT ignored when it
# starts with SIGINT ignored (a job that a non-interactive shell put in the background, as CI
# runners may, passes that on), and Ctrl-C then cannot stop it; a terminal's foreground job starts
# with the default disposition, which this restores before the CLI runs.
EVALUATE_AS_IN_A_TERMINAL = (
    "import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "runpy.run_module('baselines.evaluate', run_name='__main__', alter_sys=True)"
)


def square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def fail_on_two(x: int) -> int:
    if x == 2:
        raise ValueError("job 2 failed")
    time.sleep(0.2)
    return x


def children_of(pid: int) -> set[int]:
    """The live child processes of ``pid`` (from /proc)."""
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found.update(int(c) for c in (task / "children").read_text().split())
        except OSError:
            continue
    return {c for c in found if running(c)}


def running(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_for(condition: Callable[[], Any], timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_one_worker_or_one_job_runs_in_this_process() -> None:
    assert run_jobs(square_and_pid, [1, 2, 3], workers=1) == [
        (1, os.getpid()),
        (4, os.getpid()),
        (9, os.getpid()),
    ]
    assert run_jobs(square_and_pid, [5], workers=8) == [(25, os.getpid())]


def test_workers_are_capped_at_the_number_of_jobs(monkeypatch: pytest.MonkeyPatch) -> None:
    sizes: list[int] = []

    class Recording(ProcessPoolExecutor):
        def __init__(self, max_workers: int, **kwargs: Any) -> None:
            sizes.append(max_workers)
            super().__init__(max_workers=max_workers, **kwargs)

    monkeypatch.setattr(runners, "ProcessPoolExecutor", Recording)
    seen: list[tuple[int, int]] = []
    results = run_jobs(square_and_pid, [1, 2, 3], workers=100, on_result=seen.append)
    assert sizes == [3]
    assert [r[0] for r in results] == [1, 4, 9] and seen == results
    assert os.getpid() not in {r[1] for r in results}


@linux_only
def test_an_error_in_a_job_stops_every_worker() -> None:
    with pytest.raises(ValueError, match="job 2 failed"):
        run_jobs(fail_on_two, [0, 1, 2, 3, 4, 5], workers=2)
    assert wait_for(lambda: not children_of(os.getpid()), 5.0, "the workers to exit")


def test_sigterm_raises_terminated_inside_and_the_old_handler_comes_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated), sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler interrupts this
    assert signal.getsignal(signal.SIGTERM) == before
    assert issubclass(Terminated, KeyboardInterrupt)


@linux_only
def test_workers_die_when_the_parent_is_killed(tmp_path: Path) -> None:
    script = textwrap.dedent(
        """
        import time
        from baselines.runners import run_jobs

        def nap(x):
            time.sleep(60)
            return x

        if __name__ == "__main__":
            run_jobs(nap, [0, 1, 2, 3], workers=2)
        """
    )
    (tmp_path / "parent.py").write_text(script)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")], env=env, cwd=tmp_path)
    try:
        workers = wait_for(lambda: (c := children_of(parent.pid)) and len(c) == 2 and c, 30.0, "2 workers")
        time.sleep(0.5)
        parent.kill()  # SIGKILL: no handler, no clean-up in the parent
        parent.wait(10)
        assert wait_for(lambda: not any(running(w) for w in workers), 5.0, "the orphaned workers to die")
    finally:
        parent.kill()


@linux_only
@pytest.mark.parametrize(
    ("how", "code", "message"),
    [("sigterm", 143, "stopped by SIGTERM"), ("ctrl-c", 130, "stopped by an interrupt")],
)
def test_a_signal_stops_an_evaluation_with_its_workers_and_leaves_nothing(
    tmp_path: Path, how: str, code: int, message: str
) -> None:
    out = tmp_path / "results"
    argv = ["--scenario", "fig9", "--policy", "auction", "--episodes", "4", "--workers", "2", "--seed", "0"]
    argv += ["--set", "duration_s=1000", "--no-gif", "--quiet", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen(
        [sys.executable, "-c", EVALUATE_AS_IN_A_TERMINAL, *argv],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell job has
    )
    try:
        # The pool starts after the warm-up (kernels compiled, tables cached).
        workers = wait_for(lambda: (c := children_of(parent.pid)) and len(c) == 2 and c, 120.0, "2 workers")
        time.sleep(1.0)
        assert parent.poll() is None, "the episodes ended before the signal"
        if how == "sigterm":
            parent.send_signal(signal.SIGTERM)
        else:  # Ctrl-C in a terminal signals the whole foreground group, workers included
            os.killpg(parent.pid, signal.SIGINT)
        # A hang fails here; the exit code below says the signal, not the episodes' end, stopped it.
        _, err = parent.communicate(timeout=60)
    finally:
        parent.kill()
    assert parent.returncode == code, err
    assert f"{message}: no results written" in err
    assert "Traceback" not in err
    assert not any(running(w) for w in workers)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
