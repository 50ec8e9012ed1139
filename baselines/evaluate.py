"""Monte-Carlo evaluation: run policies on the paper's scenarios and write results and plots.

Usage::

    python -m baselines.evaluate --scenario fig9 --policy auction random --episodes 100 \\
        --seed 0 --workers 2 --out results/fig9

Every (scenario, sweep value, policy) group runs the same episode seeds ``seed, seed+1, …``
(common random numbers), in parallel worker processes. The output directory receives
``episodes.csv`` (one row per episode), ``summary.json`` (per group: means, medians, 95 %
bootstrap intervals), plots (``returns.png`` Fig. 8 style, ``observed.png`` Figs. 9/12 style,
``sweep.png`` Figs. 13/14 style for swept scenarios) and ``episode.gif`` of one episode. The
files appear together at the end: an interrupted run leaves nothing half written.
Policies: the names of :data:`baselines.policies.POLICIES`, or ``learned:PATH`` for a model
saved by ``python -m training.train``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from baselines.metrics import EpisodeRecord, episode_metrics, summarize
from baselines.policies import POLICIES, Policy, make_policy
from tracking_env.config import SCENARIOS, Config, ConfigError, make_config, sweep_point
from tracking_env.env import UrbanTrackingEnv


@dataclass(frozen=True)
class Group:
    """Episodes that share a scenario, a sweep value and a policy."""

    scenario: str
    sweep_value: float | None
    policy: str
    config: Config


def build_policy(spec: str, env: UrbanTrackingEnv, horizon: int | None = None) -> Policy:
    """A policy from a CLI name: a :data:`POLICIES` name or ``learned:PATH``."""
    if spec.startswith("learned:"):
        from training.policy import LearnedPolicy

        return LearnedPolicy.load(spec.split(":", 1)[1], env)
    options = {"horizon": horizon} if horizon is not None and spec not in ("random", "greedy") else {}
    return make_policy(spec, env, **options)


def run_episode(env: UrbanTrackingEnv, policy: Policy, seed: int) -> EpisodeRecord:
    """Play one episode to its end and record the per-step metrics inputs."""
    observations, infos = env.reset(seed=seed)
    policy.reset(seed)
    agents = tuple(env.possible_agents)
    observed, detected, joint, vehicle = [], [], [], []
    first = None
    while env.agents:
        observations, _, _, _, infos = env.step(policy.act(observations))
        info = next(iter(infos.values()))
        observed.append(info["observed"])
        detected.append(any(info["detected"].values()))
        joint.append(info["joint_pd"])
        vehicle.append([info["expected_pd"][a] for a in agents])
        first = info["first_detection_s"]
    return EpisodeRecord(
        dt_s=env.config.dt_s,
        observed=np.array(observed, dtype=bool),
        detected=np.array(detected, dtype=bool),
        joint_pd=np.array(joint),
        vehicle_pd=np.array(vehicle).reshape(len(joint), len(agents)),
        first_detection_s=first,
        agents=agents,
    )


_WORKER_CACHE: dict[tuple[Config, str, int | None], tuple[UrbanTrackingEnv, Policy]] = {}


def _run_job(job: tuple[Group, int, int | None]) -> tuple[Group, int, EpisodeRecord, float]:
    group, seed, horizon = job
    key = (group.config, group.policy, horizon)
    if key not in _WORKER_CACHE:
        env = UrbanTrackingEnv(config=group.config)
        _WORKER_CACHE[key] = (env, build_policy(group.policy, env, horizon))
    env, policy = _WORKER_CACHE[key]
    start = time.perf_counter()
    record = run_episode(env, policy, seed)
    return group, seed, record, time.perf_counter() - start


def make_groups(
    scenarios: Sequence[str],
    policies: Sequence[str],
    overrides: dict[str, Any],
    sweep: Sequence[float] | None,
) -> list[Group]:
    """Every (scenario, sweep value, policy) combination, with configs validated up front."""
    groups = []
    for name in scenarios:
        base = scenario_config(name, overrides)
        scenario = SCENARIOS[name]
        if sweep and not scenario.sweep_path:
            raise ValueError(f"--sweep was given but scenario {name!r} sweeps nothing (fig13 and fig14 do)")
        values: Sequence[float | None] = (sweep or scenario.sweep_values) if scenario.sweep_path else [None]
        for value in values:
            config = base if value is None else sweep_point(base, scenario.sweep_path or "", float(value))
            groups.extend(Group(name, value, policy, config) for policy in policies)
    return groups


def _nested(overrides: dict[str, Any]) -> dict[str, Any]:
    """Dotted ``{"uav.speed_mps": 12}`` overrides as the nested dicts :func:`make_config` takes."""
    nested: dict[str, Any] = {}
    for path, value in overrides.items():
        *heads, last = path.split(".")
        node = nested
        for head in heads:
            node = node.setdefault(head, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {path}: {head!r} is not a config section")
        node[last] = value
    return nested


def evaluate(
    groups: Sequence[Group],
    episodes: int | None,
    seed: int,
    workers: int,
    horizon: int | None = None,
    progress: bool = True,
) -> list[tuple[Group, int, EpisodeRecord, float]]:
    """Run every group's episodes (seeds ``seed..seed+n-1``); results in job order."""
    jobs = [
        (group, seed + k, horizon)
        for group in groups
        for k in range(episodes if episodes is not None else SCENARIOS[group.scenario].episodes)
    ]
    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress, file=sys.stderr)
    results = []
    if workers <= 1:
        for job in jobs:
            results.append(_run_job(job))
            bar.update()
    else:
        context = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            for result in pool.map(_run_job, jobs, chunksize=1):
                results.append(result)
                bar.update()
    bar.close()
    return results


def write_outputs(
    results: Sequence[tuple[Group, int, EpisodeRecord, float]],
    out: Path,
    gif: bool,
    horizon: int | None = None,
) -> dict:
    """Write episodes.csv, summary.json, plots and a GIF into ``out`` (atomically) and return the summary."""
    from baselines import plots

    out = out.resolve()
    if out == Path.cwd() or out in Path.cwd().parents:
        raise ValueError(f"--out {out} is the current directory or holds it: name a results directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        rows, grouped = [], {}
        for group, seed, record, seconds in results:
            metrics = episode_metrics(record)
            rows.append(
                {
                    "scenario": group.scenario,
                    "sweep_value": group.sweep_value,
                    "policy": group.policy,
                    "seed": seed,
                    **metrics,
                    "wall_s": seconds,
                }
            )
            grouped.setdefault((group.scenario, group.sweep_value, group.policy), []).append(rows[-1])
        _write_csv(staging / "episodes.csv", rows)
        summary = {
            "groups": [
                {"scenario": s, "sweep_value": v, "policy": p, **summarize(members)}
                for (s, v, p), members in grouped.items()
            ]
        }
        (staging / "summary.json").write_text(json.dumps(_finite(summary), indent=2, allow_nan=False))
        plots.returns_plot(results[0][2], staging / "returns.png", title=_label(results[0][0]))
        plots.observed_plot(summary["groups"], staging / "observed.png")
        if any(g["sweep_value"] is not None for g in summary["groups"]):
            plots.sweep_plot(summary["groups"], staging / "sweep.png")
        if gif:
            group, seed = results[0][0], results[0][1]
            plots.episode_gif(group.config, group.policy, seed, staging / "episode.gif", horizon=horizon)
        staging.chmod(0o755)
        if out.exists():
            shutil.rmtree(out)
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return summary


def _label(group: Group) -> str:
    sweep = (
        ""
        if group.sweep_value is None
        else f" @ {SCENARIOS[group.scenario].sweep_path}={group.sweep_value:g}"
    )
    return f"{group.scenario}{sweep}, {group.policy}"


def _finite(value: Any) -> Any:
    """JSON-ready copy: numpy scalars as Python numbers, NaN and infinities as None (null)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    fields = [k for k in rows[0] if k != "observed_percent_per_window"]
    width = max(len(r["observed_percent_per_window"]) for r in rows)
    header = fields + [f"observed_pct_w{k}" for k in range(width)]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in rows:
            windows = list(row["observed_percent_per_window"])
            values = ["" if row[f] is None else row[f] for f in fields]
            writer.writerow(values + [f"{w:.2f}" for w in windows] + [""] * (width - len(windows)))


def results_table(summary: dict) -> str:
    """A plain-text table of every group's headline numbers."""
    lines = [
        f"{'scenario':<9} {'sweep':>7} {'policy':<14} {'eps':>4} {'detected':>8} "
        f"{'T_s mean':>9} {'T_s med':>8} {'rho %':>7} {'rho|det %':>9} {'joint P_D':>9}"
    ]
    for g in summary["groups"]:
        sweep = "" if g["sweep_value"] is None else f"{g['sweep_value']:.3g}"
        lines.append(
            f"{g['scenario']:<9} {sweep:>7} {g['policy']:<14} {g['episodes']:>4} "
            f"{100 * g['detected_fraction']:>7.0f}% {_fmt(g['first_detection_s']['mean']):>9} "
            f"{_fmt(g['first_detection_s']['median']):>8} {_fmt(g['rho_percent']['mean']):>7} "
            f"{_fmt(g['rho_after_detection_percent']['mean']):>9} {g['mean_joint_pd']['mean']:>9.3f}"
        )
    return "\n".join(lines)


def _fmt(value: float) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.1f}"


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``PATH=VALUE`` strings (``--set``) as a dict; VALUE is parsed as JSON when it can be, else text."""
    overrides: dict[str, Any] = {}
    for item in items:
        path, sep, text = item.partition("=")
        if not sep or not path:
            raise ValueError(f"--set {item!r}: expected PATH=VALUE, e.g. n_uav=2 or target.motion=evasive")
        try:
            overrides[path] = json.loads(text)
        except json.JSONDecodeError:
            overrides[path] = text
    return overrides


def scenario_config(name: str, overrides: dict[str, Any]) -> Config:
    """The config of a scenario with dotted ``PATH: value`` overrides (as :func:`make_config` applies them)."""
    return make_config(name, **_nested(overrides))


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    parser = argparse.ArgumentParser(prog="python -m baselines.evaluate", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", nargs="+", default=["fig9"], help=f"one or more of {sorted(SCENARIOS)}")
    parser.add_argument(
        "--policy", nargs="+", default=["auction"], help=f"one or more of {sorted(POLICIES)} or learned:PATH"
    )
    parser.add_argument(
        "--episodes", type=int, default=None, help="episodes per group (default: the scenario's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes")
    parser.add_argument("--out", type=Path, required=True, help="output directory (replaced)")
    parser.add_argument("--horizon", type=int, default=None, help="planner look-ahead steps (default 3)")
    parser.add_argument("--sweep", type=float, nargs="+", default=None, help="sweep values for fig13/fig14")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="config PATH=VALUE override"
    )
    parser.add_argument("--no-gif", dest="gif", action="store_false", help="skip the episode GIF")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        unknown = sorted(set(args.scenario) - set(SCENARIOS))
        if unknown:
            raise ValueError(f"unknown scenario(s) {unknown}: expected some of {sorted(SCENARIOS)}")
        for spec in args.policy:
            if spec not in POLICIES and not spec.startswith("learned:"):
                raise ValueError(
                    f"policy={spec!r} is not known: expected one of {sorted(POLICIES)} or learned:PATH"
                )
        if args.episodes is not None and args.episodes < 1:
            raise ValueError(f"--episodes={args.episodes} must be at least 1")
        if args.workers < 1:
            raise ValueError(f"--workers={args.workers} must be at least 1")
        if args.horizon is not None and args.horizon < 1:
            raise ValueError(f"--horizon={args.horizon} must be at least 1")
        out = args.out.resolve()
        if out == Path.cwd() or out in Path.cwd().parents:
            raise ValueError(
                f"--out {args.out} is the current directory or holds it: name a results directory"
            )
        groups = make_groups(args.scenario, args.policy, parse_overrides(args.overrides), args.sweep)
        for spec in {g.policy for g in groups}:
            build_policy(spec, UrbanTrackingEnv(config=groups[0].config), args.horizon)
    except (ValueError, ConfigError, OSError) as err:
        parser.error(str(err))
    start = time.perf_counter()
    results = evaluate(groups, args.episodes, args.seed, args.workers, args.horizon, progress=not args.quiet)
    summary = write_outputs(results, args.out, args.gif, args.horizon)
    echo(results_table(summary))
    echo(f"{len(results)} episodes in {time.perf_counter() - start:.1f} s; results in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
