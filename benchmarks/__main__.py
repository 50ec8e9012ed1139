"""``python -m benchmarks``: every speed and memory figure of the project, and its peers', in one run.

From the repository's root (see ``docs/speed.md``)::

    python -m benchmarks            # the full run, about 10 minutes on 2 cores
    python -m benchmarks --quick    # the same figures from shorter runs, about 3 minutes
    python -m benchmarks --install-dsse   # first, once: DSSE into .peers/ (see below)

What it prints, as Markdown tables (aligned, so they read as text too):

1. env-steps/s of ``vector_env(num_envs=B, scenario="fig9")`` for every B and belief
   precision, ``parallel_env()`` (fig9 and the default scenario) and the peers (DSSE, VMAS
   transport at 1,024 CPU worlds, mpe2's simple_spread, PettingZoo's pursuit), with
   ``NUMBA_NUM_THREADS`` = 1 and 2, each thread count one process in which every case is
   measured round-robin (:mod:`benchmarks.rates`);
2. the auction planner's decision times in real episodes, in the same processes;
3. the machine's bandwidth per cache level and, at one thread, each kernel of the batched
   step per world-step next to its memory floor (:mod:`benchmarks.kernels`);
4. the peak resident memory of a process holding 1,024 fig9 worlds, each precision;
5. every figure that has a goal (ratios, floors, memory, decision time) against it.

DSSE 1.1.9 pins matplotlib 3.8.4 and pulls pygame (which would replace pygame-ce), so it is not in
the ``bench`` extra: ``--install-dsse`` runs ``pip install --no-deps --target DIR DSSE==1.1.9``
(DIR: ``--dsse-dir``, by default ``.peers/DSSE-1.1.9`` beside ``benchmarks/``), and DIR is put on
the workers' path whenever it exists. A peer that cannot be built is printed with the reason.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from benchmarks import report
from benchmarks.rates import DEFAULT_DSSE_DIR, DSSE_VERSION

ROOT = Path(__file__).resolve().parents[1]
#: Each mode's run lengths: seconds per timed run and rounds of runs (rates), the breakdown's
#: rounds (B up to LARGE_BATCH, above) and the vector env's steps before its snapshot, auction
#: decisions per thread count, steps before the memory figure, bytes moved per bandwidth figure.
MODES: dict[str, dict[str, Any]] = {
    "full": {
        "seconds": 1.0,
        "rounds": 5,
        "repeats": (21, 9),
        "warm_steps": 10,
        "decisions": 300,
        "memory_steps": 50,
        "moved": 1 << 30,
    },
    "quick": {
        "seconds": 0.25,
        "rounds": 3,
        "repeats": (7, 5),
        "warm_steps": 3,
        "decisions": 60,
        "memory_steps": 10,
        "moved": 1 << 28,
    },
}
#: Batches above this many worlds take the second repeat count of a mode in the breakdown.
LARGE_BATCH = 256


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (about 3 minutes)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="NUMBA_NUM_THREADS values")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 256, 1024], help="vector env B")
    parser.add_argument(
        "--precisions", nargs="+", default=["float64", "float32"], choices=["float64", "float32"]
    )
    parser.add_argument("--kernel-sizes", type=int, nargs="+", default=[64, 1024], help="B of the breakdown")
    parser.add_argument("--memory-worlds", type=int, default=1024, help="B of the memory figure")
    parser.add_argument("--vmas-worlds", type=int, default=1024, help="VMAS worlds")
    parser.add_argument("--no-peers", action="store_true", help="measure our envs only")
    parser.add_argument(
        "--only", nargs="+", choices=["rates", "kernels", "memory"], default=["rates", "kernels", "memory"]
    )
    parser.add_argument("--seconds", type=float, help="seconds per timed run (default by mode)")
    parser.add_argument("--rounds", type=int, help="rounds of runs per case (default by mode)")
    parser.add_argument("--decisions", type=int, help="auction decisions timed per thread count (0: none)")
    parser.add_argument("--dsse-dir", type=Path, default=DEFAULT_DSSE_DIR, help="where DSSE is installed")
    parser.add_argument(
        "--install-dsse", action="store_true", help=f"pip install DSSE=={DSSE_VERSION} there first"
    )
    parser.add_argument("--markdown", type=Path, help="also write the report to this file")
    parser.add_argument("--json", type=Path, help="also write every raw figure to this file")
    parser.add_argument(
        "--from-json", type=Path, help="print the report of a --json file instead of measuring"
    )
    args = parser.parse_args(argv)
    for name in ("threads", "sizes", "kernel_sizes"):
        if min(getattr(args, name)) < 1:
            parser.error(f"--{name.replace('_', '-')} must be integers >= 1, got {getattr(args, name)}")
    for name in ("memory_worlds", "vmas_worlds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seconds is not None and args.seconds <= 0:
        parser.error(f"--seconds must be > 0, got {args.seconds}")
    if args.rounds is not None and args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.decisions is not None and args.decisions < 0:
        parser.error(f"--decisions must be >= 0, got {args.decisions}")
    return args


def install_dsse(target: Path) -> None:
    """``pip install --no-deps --target target DSSE==<version>``, unless ``target`` holds DSSE
    already (pip's output goes to stderr, the report alone to stdout)."""
    if (target / "DSSE").is_dir():
        print(f"DSSE is installed in {target} already", file=sys.stderr, flush=True)
        return
    command = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--no-deps",
        "--target",
        str(target),
        f"DSSE=={DSSE_VERSION}",
    ]
    print(f"installing DSSE: {' '.join(command)}", file=sys.stderr, flush=True)
    subprocess.run(command, check=True, stdout=sys.stderr)


def worker_env(threads: int, dsse_dir: Path) -> dict[str, str]:
    """The environment of a worker: ``threads`` threads for numba and torch, the repository and
    DSSE's folder (when it exists) on the path, headless SDL."""
    paths = [str(ROOT)] + ([str(dsse_dir)] if dsse_dir.is_dir() else [])
    if os.environ.get("PYTHONPATH"):
        paths.append(os.environ["PYTHONPATH"])
    count = str(threads)
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(paths),
        "NUMBA_NUM_THREADS": count,
        "OMP_NUM_THREADS": count,
        "MKL_NUM_THREADS": count,
        "SDL_VIDEODRIVER": os.environ.get("SDL_VIDEODRIVER", "dummy"),
        "SDL_AUDIODRIVER": os.environ.get("SDL_AUDIODRIVER", "dummy"),
    }


def run_worker(section: str, parameters: Mapping[str, Any], threads: int, dsse_dir: Path) -> dict[str, Any]:
    """One section in a worker process with ``threads`` threads; {"error": ...} when it fails
    (its traceback is on stderr)."""
    with tempfile.TemporaryDirectory(prefix="tracking_env_bench_") as folder:
        out = Path(folder) / "figures.json"
        command = [sys.executable, "-m", "benchmarks.worker", section, json.dumps(parameters), str(out)]
        done = subprocess.run(
            command, env=worker_env(threads, dsse_dir), stdout=subprocess.DEVNULL, check=False
        )
        if done.returncode != 0 or not out.exists():
            return {"threads": threads, "error": f"the {section} worker exited with code {done.returncode}"}
        return json.loads(out.read_text())


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def header(mode: str) -> dict[str, Any]:
    """What is run, where and when."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "mode": mode,
        "when": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "commit": commit,
        "python": platform.python_version(),
        "versions": {name: _version(name) for name in ("numpy", "numba", "gymnasium", "pettingzoo")},
        "cpus": os.cpu_count(),
        "load": os.getloadavg(),
    }


class Document:
    """The report: printed section by section as it is made, kept for ``--markdown``."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def add(self, text: str) -> None:
        self.parts.append(text)
        print(text + "\n", flush=True)

    def text(self) -> str:
        return "\n\n".join(self.parts) + "\n"


def _timed(label: str, call: Callable[[], Any]) -> Any:
    start = time.perf_counter()
    print(f"[{label} ...]", file=sys.stderr, flush=True)
    value = call()
    print(f"[{label}: {time.perf_counter() - start:.0f} s]", file=sys.stderr, flush=True)
    return value


def collect_rates(args: argparse.Namespace, settings: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One rates worker per thread count (a failed one as {"threads", "error"})."""
    parameters = {
        "sizes": args.sizes,
        "precisions": args.precisions,
        "seconds": settings["seconds"],
        "rounds": settings["rounds"],
        "vmas_worlds": args.vmas_worlds,
        "peers": not args.no_peers,
        "decisions": settings["decisions"],
        "episodes": 3 if settings["decisions"] >= 100 else 1,
    }
    return [
        _timed(f"rates, {t} thread(s)", lambda t=t: run_worker("rates", parameters, t, args.dsse_dir))
        for t in args.threads
    ]


def collect_kernels(args: argparse.Namespace, settings: Mapping[str, Any]) -> dict[str, Any]:
    """The machine and the breakdown, in one worker at one thread."""
    parameters = {
        "sizes": args.kernel_sizes,
        "precisions": args.precisions,
        "repeats": {str(b): settings["repeats"][b > LARGE_BATCH] for b in args.kernel_sizes},
        "warm_steps": settings["warm_steps"],
        "moved": settings["moved"],
    }
    figures = _timed("kernels, 1 thread", lambda: run_worker("kernels", parameters, 1, args.dsse_dir))
    return figures | {"repeats": parameters["repeats"]}


def collect_memory(args: argparse.Namespace, settings: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One memory worker per precision, at 2 threads."""
    measurements = []
    for precision in args.precisions:
        parameters = {
            "num_envs": args.memory_worlds,
            "steps": settings["memory_steps"],
            "precision": precision,
        }
        result = _timed(
            f"memory, {precision}", lambda p=parameters: run_worker("memory", p, 2, args.dsse_dir)
        )
        measurements.append(result | parameters)
    return measurements


#: Each section: how its figures are collected and how they are shown.
SECTIONS: dict[
    str, tuple[Callable[[argparse.Namespace, Mapping[str, Any]], Any], Callable[[Mapping[str, Any]], str]]
] = {
    "rates": (collect_rates, report.rates_section),
    "kernels": (collect_kernels, report.kernels_section),
    "memory": (collect_memory, report.memory_section),
}


def main(argv: Sequence[str] | None = None) -> None:
    args = parse(argv)
    if args.from_json:
        figures = json.loads(args.from_json.read_text())
        doc = Document()
        doc.add(report.header_section(figures))
        for name, (_, show) in SECTIONS.items():
            if name in figures:
                doc.add(show(figures))
        doc.add(report.goals_section(figures))
        if args.markdown:
            args.markdown.write_text(doc.text())
        return
    mode = "quick" if args.quick else "full"
    settings = dict(MODES[mode])
    for name in ("seconds", "rounds", "decisions"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    if args.install_dsse:
        install_dsse(args.dsse_dir)
    started = time.perf_counter()
    arguments = {name: str(value) if isinstance(value, Path) else value for name, value in vars(args).items()}
    figures: dict[str, Any] = {"header": header(mode), "settings": settings, "arguments": arguments}
    doc = Document()
    doc.add(report.header_section(figures))
    for name, (collect, show) in SECTIONS.items():
        if name not in args.only:
            continue
        figures[name] = collect(args, settings)
        if args.json:
            args.json.write_text(json.dumps(figures, indent=1))
        doc.add(show(figures))
    doc.add(report.goals_section(figures))
    minutes = (time.perf_counter() - started) / 60
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    doc.add(f"Whole run: {minutes:.1f} min; load average {load} at the end.")
    if args.markdown:
        args.markdown.write_text(doc.text())


if __name__ == "__main__":
    # A reader that stops early (``python -m benchmarks | head``) ends the run quietly, as it
    # would any Unix tool, instead of a BrokenPipeError traceback.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    main()
