"""Monte-Carlo evaluation: run policies on the paper's scenarios and write results and plots.

Usage::

    python -m baselines.evaluate --scenario fig9 --policy auction random --episodes 100 \\
        --seed 0 --workers 2 --out results/fig9

Every (scenario, sweep value, policy) group runs the same episode seeds ``seed, seed+1, …``
(common random numbers), in parallel worker processes (``--backend processes``) or as Ray
tasks on a local Ray or the cluster of ``RAY_ADDRESS`` (``--backend ray``; same rows, same
order). The output directory receives ``episodes.csv`` (one row per episode), ``summary.json``
(per group: means, medians, 95 % bootstrap intervals; T_s both over the detected runs and as the
restricted mean with censored runs at the episode length), plots (``returns.png`` Fig. 8 style, ``observed.png`` Figs. 9/12
style, ``sweep.png`` Figs. 13/14 style for swept scenarios), ``episode.gif`` of one episode and
the manifest ``.tracking_env_results.json`` that marks the directory as ours.

Every option and every group's config is checked, and ``--out`` with it, before the first
episode; the kernels and line-of-sight tables are then prepared once in this process. ``--out``
may be missing, empty or a results directory of ours (replaced); anything else is refused unless
``--overwrite`` moves it aside, and so is an ``--out`` another run is writing (see
:mod:`baselines.outputs`). The files appear together at the end, by renames: an interrupted run
(Ctrl-C, SIGTERM) or a full disk leaves the previous results as they were, and says so in one line.
Policies: the names registered through the entry points of :mod:`tracking_env.policies` (our
planners, ``learned:PATH`` for a model saved by ``python -m training.train``, and any installed
package's), each built for an env of the default observation format (what
``tracking_env.parallel_env()`` gives).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from baselines.batched import can_batch, run_episodes
from baselines.metrics import DEFAULT_WINDOW_S, EpisodeRecord, episode_metrics, summarize
from baselines.outputs import ResultsDir, run_command
from baselines.planning import TIE_BREAKS
from baselines.policies import PlannerOptions
from baselines.provenance import portable_value
from baselines.runners import BACKENDS, require_ray, run_jobs, run_jobs_ray
from baselines.signals import exit_quietly_on_signals
from tracking_env.config import SCENARIOS, Config, make_config, sweep_point
from tracking_env.distributions import HELDOUT, heldout_configs
from tracking_env.env import UrbanTrackingEnv
from tracking_env.policies import Policy, check_spec, make_policy, spec_names
from tracking_env.vector import VectorTrackingEnv


@dataclass(frozen=True)
class Group:
    """Episodes that share a scenario, a sweep value and a policy."""

    scenario: str
    sweep_value: float | None
    policy: str
    config: Config


def build_policy(spec: str, env: UrbanTrackingEnv, planner: PlannerOptions | None = None) -> Policy:
    """A policy from a CLI spec (a registered name or ``NAME:ARGUMENT``, see
    :mod:`tracking_env.policies`); the ``planner`` options (default: each planner's own) go to the
    policies whose factories take them."""
    return make_policy(spec, env, **(planner or PlannerOptions()).for_policy(spec))


def run_episode(env: UrbanTrackingEnv, policy: Policy, seed: int) -> EpisodeRecord:
    """Play one episode to its end and record the per-step metrics inputs."""
    observations, infos = env.reset(seed=seed)
    policy.reset(seed)
    agents = tuple(env.possible_agents)
    observed, detected, joint, vehicle, messages, message_bytes = [], [], [], [], [], []
    counted = env.config.comms.limited
    first = None
    while env.agents:
        actions = policy.act(observations)
        sent = (getattr(policy, "messages", 0), getattr(policy, "message_bytes", 0))
        observations, _, _, _, infos = env.step(actions)
        info = next(iter(infos.values()))
        observed.append(info["observed"])
        detected.append(bool(info["detected"].any()))
        joint.append(info["joint_pd"])
        vehicle.append(info["expected_pd"].tolist())
        if counted:
            messages.append(info["messages"] + sent[0])
            message_bytes.append(info["message_bytes"] + sent[1])
        # +inf until the first detection.
        first = info["first_detection_s"] if math.isfinite(info["first_detection_s"]) else None
    return EpisodeRecord(
        dt_s=env.config.dt_s,
        observed=np.array(observed, dtype=bool),
        detected=np.array(detected, dtype=bool),
        joint_pd=np.array(joint),
        vehicle_pd=np.array(vehicle).reshape(len(joint), len(agents)),
        first_detection_s=first,
        agents=agents,
        messages=np.array(messages, dtype=np.int64) if counted else None,
        message_bytes=np.array(message_bytes, dtype=np.int64) if counted else None,
    )


_WORKER_CACHE: dict[tuple[Config, str, PlannerOptions | None], tuple[UrbanTrackingEnv, Policy]] = {}


def _worker_env(group: Group, planner: PlannerOptions | None) -> tuple[UrbanTrackingEnv, Policy]:
    """The env and policy of a group, built once per process."""
    key = (group.config, group.policy, planner)
    if key not in _WORKER_CACHE:
        env = UrbanTrackingEnv(config=group.config)
        _WORKER_CACHE[key] = (env, build_policy(group.policy, env, planner))
    return _WORKER_CACHE[key]


_WORKER_VENVS: dict[tuple[Config, int], VectorTrackingEnv] = {}

#: Episodes an observation-only policy plays at once on batched worlds (``--batch-worlds``).
DEFAULT_BATCH_WORLDS = 16


def _run_job(
    job: tuple[Group, tuple[int, ...], PlannerOptions | None],
) -> list[tuple[Group, int, EpisodeRecord, float]]:
    """The episodes of one group's consecutive ``seeds``: on batched worlds when there are several
    (only observation-only policies get several, see :func:`evaluate`), each episode's wall time
    then the batch's share; otherwise one after another."""
    group, seeds, planner = job
    env, policy = _worker_env(group, planner)
    if len(seeds) > 1 and _batchable(env, policy):
        key = (group.config, len(seeds))
        if key not in _WORKER_VENVS:
            _WORKER_VENVS[key] = VectorTrackingEnv(
                num_envs=len(seeds), config=group.config, observation=env.observation_format
            )
        start = time.perf_counter()
        records = run_episodes(_WORKER_VENVS[key], policy, seeds)
        share = (time.perf_counter() - start) / len(seeds)
        return [(group, seed, record, share) for seed, record in zip(seeds, records, strict=True)]
    results = []
    for seed in seeds:
        start = time.perf_counter()
        record = run_episode(env, policy, seed)
        results.append((group, seed, record, time.perf_counter() - start))
    return results


def _batchable(env: UrbanTrackingEnv, policy: Policy) -> bool:
    """Whether ``policy`` may play several episodes at once on the worlds of a vector env of
    ``env``'s format: it acts on observations alone, and the vector env takes the format (a
    "flat" one needs every agent to have one action count)."""
    counts = {env.action_space(agent).n for agent in env.possible_agents}
    return can_batch(policy) and (env.observation_format != "flat" or len(counts) == 1)


def warm_up(groups: Sequence[Group], seed: int, planner: PlannerOptions | None = None) -> None:
    """Build every group's env and policy and play one reset and one step, in this process.

    This compiles the kernels and builds (and caches) the line-of-sight tables before the
    progress bar starts, so its estimate is not swamped by the first run's one-off cost; forked
    workers inherit the built envs. Construction errors (a bad config or policy option) propagate.
    """
    for group in groups:
        env, policy = _worker_env(group, planner)
        observations, _ = env.reset(seed=seed)
        policy.reset(seed)
        env.step(policy.act(observations))


def make_groups(
    scenarios: Sequence[str],
    policies: Sequence[str],
    overrides: dict[str, Any],
    sweep: Sequence[float] | None,
) -> list[Group]:
    """Every (scenario, sweep value, policy) combination, with configs validated up front.

    A held-out set ``heldout:NAME`` (:data:`tracking_env.distributions.HELDOUT`) gives one group
    per member config and policy, all under the scenario name ``heldout:NAME`` (so its episodes
    share one summary row per policy); ``--episodes N`` runs N seeds on each member.
    """
    groups = []
    for name in scenarios:
        if name in HELDOUT:
            for config in heldout_configs(name, _nested(overrides)):
                groups.extend(Group(name, None, policy, config) for policy in policies)
            continue
        base = scenario_config(name, overrides)
        scenario = SCENARIOS[name]
        if sweep and not scenario.sweep_path:
            raise ValueError(f"--sweep was given but scenario {name!r} sweeps nothing (fig13 and fig14 do)")
        values: Sequence[float | None] = (sweep or scenario.sweep_values) if scenario.sweep_path else [None]
        for value in values:
            config = base if value is None else sweep_point(base, scenario.sweep_path or "", float(value))
            groups.extend(Group(name, value, policy, config) for policy in policies)
    return groups


def _section_type(config_field: dataclasses.Field) -> type | None:
    """The section class of a :class:`Config` field that holds a section, None for a value."""
    factory = config_field.default_factory
    return factory if isinstance(factory, type) and dataclasses.is_dataclass(factory) else None


def _check_override_path(path: str, value: Any) -> None:
    """Refuse a dotted override that gives a section a plain value, or a value a sub-field.

    Unknown keys are left to the config, whose error lists the allowed ones.
    """
    section: type = Config
    parts = path.split(".")
    for depth, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(section)}
        if part not in fields:
            return
        prefix, sub = ".".join(parts[: depth + 1]), _section_type(fields[part])
        if sub is None and depth < len(parts) - 1:
            raise ValueError(f"--set {path}=…: {prefix} is a value, not a config section")
        if sub is not None and depth == len(parts) - 1 and not isinstance(value, dict):
            names = [f.name for f in dataclasses.fields(sub)]
            raise ValueError(
                f"--set {path}={json.dumps(value)}: {prefix} is a config section, not a value; "
                f"set one of its fields, e.g. --set {prefix}.{names[0]}=…, from {names}"
            )
        if sub is None:
            return
        section = sub


def _nested(overrides: dict[str, Any]) -> dict[str, Any]:
    """Dotted ``{"uav.speed_mps": 12}`` overrides as the nested dicts :func:`make_config` takes."""
    nested: dict[str, Any] = {}
    for path, value in overrides.items():
        _check_override_path(path, value)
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
    planner: PlannerOptions | None = None,
    progress: bool = True,
    backend: str = "processes",
    batch_worlds: int = DEFAULT_BATCH_WORLDS,
) -> list[tuple[Group, int, EpisodeRecord, float]]:
    """Run every group's episodes (seeds ``seed..seed+n-1``) in at most ``workers`` processes
    (never more than there are episodes), or as Ray tasks with ``backend="ray"``
    (:func:`baselines.runners.run_jobs_ray`); results in seed order either way.

    The episodes of policies that act on observations alone (``observation_only``: ``random``,
    ``learned:``) run ``batch_worlds`` at a time on the worlds of one vector env
    (:mod:`baselines.batched`; fewer when that would leave workers idle), with the same records
    as one at a time; the planners play one episode per job. Each group's env and policy are
    built in this process first (:func:`warm_up` does it once), to see which policy is which.
    """
    jobs = []
    for group in groups:
        n = episodes if episodes is not None else _default_episodes(group.scenario)
        batchable = _batchable(*_worker_env(group, planner))
        size = max(1, min(batch_worlds, math.ceil(n / max(1, workers)))) if batchable else 1
        jobs.extend(
            (group, tuple(range(seed + k, seed + min(n, k + size))), planner) for k in range(0, n, size)
        )
    total = sum(len(job[1]) for job in jobs)
    bar = tqdm(total=total, desc="episodes", unit="ep", disable=not progress, file=sys.stderr)
    try:
        runner = run_jobs_ray if backend == "ray" else run_jobs
        chunks = runner(_run_job, jobs, workers, on_result=lambda chunk: bar.update(len(chunk)))
        return [result for chunk in chunks for result in chunk]
    finally:
        bar.close()


def _default_episodes(scenario: str) -> int:
    """Episodes per group when ``--episodes`` is not given: the scenario's, 2 per held-out member."""
    return 2 if scenario in HELDOUT else SCENARIOS[scenario].episodes


def write_results(
    results: Sequence[tuple[Group, int, EpisodeRecord, float]],
    directory: Path,
    gif: bool,
    planner: PlannerOptions | None = None,
    window_s: float = DEFAULT_WINDOW_S,
) -> dict:
    """Write episodes.csv, summary.json, plots and a GIF into the existing ``directory``; return
    the summary. ``window_s`` is the window of the observed-% curves (s)."""
    from baselines import plots

    rows, grouped = [], {}
    for group, seed, record, seconds in results:
        metrics = episode_metrics(record, window_s)
        rows.append(
            {
                "scenario": group.scenario,
                "sweep_value": group.sweep_value,
                "policy": portable_value(group.policy),
                "seed": seed,
                **metrics,
                "wall_s": seconds,
            }
        )
        grouped.setdefault((group.scenario, group.sweep_value, rows[-1]["policy"]), []).append(rows[-1])
    _write_csv(directory / "episodes.csv", rows)
    summary = {
        "groups": [
            {"scenario": s, "sweep_value": v, "policy": p, **summarize(members)}
            for (s, v, p), members in grouped.items()
        ]
    }
    group, seed, record, _ = showcase(results)
    plots.returns_plot(record, directory / "returns.png", title=f"{_label(group)}, seed {seed}")
    summary["shown"] = {"returns_png": {"policy": portable_value(group.policy), "seed": seed}}
    plots.observed_plot(summary["groups"], directory / "observed.png", window_s)
    if any(g["sweep_value"] is not None for g in summary["groups"]):
        plots.sweep_plot(summary["groups"], directory / "sweep.png")
    if gif:
        group, seed = results[0][0], results[0][1]
        shown = plots.episode_gif(
            group.config, group.policy, seed, directory / "episode.gif", planner=planner
        )
        summary["shown"]["episode_gif"] = {"policy": portable_value(group.policy), "seed": shown.seed}
    (directory / "summary.json").write_text(json.dumps(_finite(summary), indent=2, allow_nan=False))
    return summary


def showcase(
    results: Sequence[tuple[Group, int, EpisodeRecord, float]], window_s: tuple[float, float] = (20.0, 80.0)
) -> tuple[Group, int, EpisodeRecord, float]:
    """The episode ``returns.png`` shows: the first of the first group's episodes whose first
    detection comes within ``window_s`` (s), so that the plot shows a search and then the
    tracking; the first episode when none does."""
    first_group = results[0][0]
    for result in results:
        detected = result[2].first_detection_s
        if result[0] is first_group and detected is not None and window_s[0] <= detected <= window_s[1]:
            return result
    return results[0]


def write_outputs(
    results: Sequence[tuple[Group, int, EpisodeRecord, float]],
    out: Path,
    gif: bool,
    planner: PlannerOptions | None = None,
    overwrite: bool = False,
    window_s: float = DEFAULT_WINDOW_S,
) -> dict:
    """Write the results into ``out`` as :func:`write_results` does, staged and swapped in by
    renames (see :mod:`baselines.outputs`); return the summary.

    Raises:
        baselines.outputs.ResultsDirError: ``out`` holds something not ours (without ``overwrite``),
            another run is writing it, or it cannot be written.
    """
    with ResultsDir.prepare(out, overwrite) as results_dir:
        summary = write_results(results, results_dir.staging, gif, planner, window_s)
        results_dir.commit()
    return summary


def _label(group: Group) -> str:
    sweep = (
        ""
        if group.sweep_value is None
        else f" @ {SCENARIOS[group.scenario].sweep_path}={group.sweep_value:g}"
    )
    return f"{group.scenario}{sweep}, {portable_value(group.policy)}"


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
    # Every row's keys in first-seen order (the message counts are only in limited-comms groups).
    fields = [k for k in dict.fromkeys(k for row in rows for k in row) if k != "observed_percent_per_window"]
    width = max(len(r["observed_percent_per_window"]) for r in rows)
    header = fields + [f"observed_pct_w{k}" for k in range(width)]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in rows:
            windows = list(row["observed_percent_per_window"])
            values = ["" if row.get(f) is None else row[f] for f in fields]
            writer.writerow(values + [f"{w:.2f}" for w in windows] + [""] * (width - len(windows)))


def results_table(summary: dict) -> str:
    """A plain-text table of every group's headline numbers.

    ``T_s det`` is the mean first-detection time over the detected runs, ``T_s rmst`` the
    restricted mean over every run with a censored one counted at the episode length, ``cens``
    the number of censored runs.
    """
    lines = [
        f"{'scenario':<9} {'sweep':>7} {'policy':<14} {'eps':>4} {'detected':>8} {'cens':>4} "
        f"{'T_s det':>8} {'T_s rmst':>8} {'T_s med':>8} {'rho %':>7} {'rho|det %':>9} {'joint P_D':>9}"
    ]
    for g in summary["groups"]:
        sweep = "" if g["sweep_value"] is None else f"{g['sweep_value']:.3g}"
        lines.append(
            f"{g['scenario']:<9} {sweep:>7} {g['policy']:<14} {g['episodes']:>4} "
            f"{100 * g['detected_fraction']:>7.0f}% {g['censored_runs']:>4} "
            f"{_fmt(g['first_detection_s']['mean']):>8} {_fmt(g['first_detection_restricted_s']['mean']):>8} "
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
        except ValueError:  # a number of more digits than Python converts
            raise ValueError(
                f"--set {path}={text[:12]}… ({len(text):,} characters): a number of more digits than are "
                f"read (at most {sys.get_int_max_str_digits():,}); {path} takes a value in its range"
            ) from None
    return overrides


def scenario_config(name: str, overrides: dict[str, Any]) -> Config:
    """The config of a scenario with dotted ``PATH: value`` overrides (as :func:`make_config` applies them)."""
    return make_config(name, **_nested(overrides))


_EPILOG = """\
--out may be missing (created), an empty directory, or a results directory of ours (recognised by
its manifest .tracking_env_results.json, nothing in it changed or added, and replaced). Anything
else (a file, a directory with other files) is refused before the first episode, unless
--overwrite is given: it is then moved aside whole, at the end of the run, to OUT.old-<UTC time>
beside it; nothing is deleted. One run at a time writes OUT: a second is refused, naming the
first. The new results are staged in a hidden sibling and swapped in by renames; Ctrl-C or SIGTERM
stops the run (exit 130 or 143) and a full disk (exit 1) leaves OUT as it was, each in one line.
Exit 2: a bad option, config or --out."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m baselines.evaluate",
        description=__doc__.split("\n")[0],
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--scenario",
        nargs="+",
        default=["fig9"],
        help=f"one or more of {sorted(SCENARIOS)}, or a held-out set of scenarios never trained on, "
        + ", ".join(f"{name} ({text})" for name, (text, _) in sorted(HELDOUT.items()))
        + "; --episodes seeds on each of its members, 2 by default (default: fig9)",
    )
    parser.add_argument(
        "--policy",
        nargs="+",
        default=["auction"],
        help="one or more of the registered policies, "
        + ", ".join(spec_names())
        + " (learned:PATH: a model saved by python -m training.train; any installed package adds its own "
        "under the entry-point group tracking_env.policies) (default: auction)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per group (default: the scenario's, "
        + ", ".join(f"{name} {s.episodes}" for name, s in sorted(SCENARIOS.items()))
        + ")",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the first episode, >= 0 (default: %(default)s)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes, at most one per episode (default: the CPU count, %(default)s)",
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="results directory (required; see below for what it may be)"
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="move whatever is at --out that is not our results aside to OUT.old-<UTC time> "
        "instead of refusing (default: refuse)",
    )
    parser.add_argument("--horizon", type=int, default=None, help="planner look-ahead steps (default: 3)")
    parser.add_argument(
        "--tie-break",
        choices=TIE_BREAKS,
        default="first",
        help="how planners decide between equally good paths or bidders: first (the first leaf in action "
        "order, the first bidder in agent order) or random (seeded by the episode seed) (default: %(default)s)",
    )
    parser.add_argument(
        "--tie-tolerance",
        type=float,
        default=0.0,
        help="planner returns within this of the best count as tied, >= 0 (default: %(default)s, exact ties)",
    )
    parser.add_argument(
        "--window-s",
        type=float,
        default=DEFAULT_WINDOW_S,
        help="window of the observed-%% curves (s), > 0: the paper's Figs. 9 and 12 use 20 s "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--sweep",
        type=float,
        nargs="+",
        default=None,
        help="sweep values for fig13/fig14 (default: the scenario's; "
        + "; ".join(
            f"{name} {s.sweep_path} {[round(v, 3) for v in s.sweep_values]}"
            for name, s in sorted(SCENARIOS.items())
            if s.sweep_path
        )
        + ")",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="config override, repeatable, e.g. n_uav=2 or uav.speed_mps=12 (default: none)",
    )
    parser.add_argument(
        "--no-gif", dest="gif", action="store_false", help="skip the episode GIF (default: write it)"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bar or preparation line (default: shown)"
    )
    parser.add_argument(
        "--batch-worlds",
        type=int,
        default=DEFAULT_BATCH_WORLDS,
        help="episodes that random and learned policies play at once on batched worlds (the same "
        "results as one at a time; 1: one at a time), >= 1 (default: %(default)s)",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="processes",
        help="where episodes run: processes (a local process pool) or ray (Ray tasks: the cluster of "
        "$RAY_ADDRESS, else a local Ray; needs Ray); the same seeds and results either way "
        "(default: %(default)s)",
    )
    return parser


def _groups_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Group]:
    """The run's groups, every option and every group's config checked; ``parser.error`` (exit 2)
    on the first problem."""
    try:
        unknown = sorted(set(args.scenario) - set(SCENARIOS) - set(HELDOUT))
        if unknown:
            raise ValueError(
                f"unknown scenario(s) {unknown}: expected some of {sorted(SCENARIOS)} or {sorted(HELDOUT)}"
            )
        for spec in args.policy:
            check_spec(spec)
        if args.episodes is not None and args.episodes < 1:
            raise ValueError(f"--episodes={args.episodes} must be at least 1")
        if args.seed < 0:
            raise ValueError(f"--seed={args.seed} must be at least 0 (episode seeds are seed, seed+1, …)")
        if args.workers < 1:
            raise ValueError(f"--workers={args.workers} must be at least 1")
        if args.batch_worlds < 1:
            raise ValueError(f"--batch-worlds={args.batch_worlds} must be at least 1")
        if args.horizon is not None and args.horizon < 1:
            raise ValueError(f"--horizon={args.horizon} must be at least 1")
        if not 0.0 <= args.tie_tolerance < math.inf:
            raise ValueError(f"--tie-tolerance={args.tie_tolerance} must be a finite number >= 0")
        if not 0.0 < args.window_s < math.inf:
            raise ValueError(f"--window-s={args.window_s} must be a finite number of seconds > 0")
        if args.backend == "ray":
            require_ray()
        overrides = parse_overrides(args.overrides)
    except (ValueError, ImportError) as err:  # ImportError: a registered policy that does not import
        parser.error(str(err))
    try:
        groups = make_groups(args.scenario, args.policy, overrides, args.sweep)
    except ValueError as err:  # ConfigError included
        parser.error(str(err))
    except Exception as err:  # a wrong value type the config let through
        parser.error(
            f"--set {' '.join(args.overrides) or '(none)'}: not a valid config: {type(err).__name__}: {err}"
        )
    shortest = min(group.config.duration_s for group in groups)
    if args.window_s > shortest:
        parser.error(f"--window-s={args.window_s} must be at most the shortest episode, {shortest:g} s")
    return groups


def _planner_options(args: argparse.Namespace) -> PlannerOptions:
    """The planners' options of the command line."""
    return PlannerOptions(args.horizon, args.tie_break, args.tie_tolerance)


def _prepare(
    parser: argparse.ArgumentParser,
    groups: Sequence[Group],
    args: argparse.Namespace,
    results_dir: ResultsDir,
) -> None:
    """Warm up every group (see :func:`warm_up`); a construction error drops the staging and exits 2."""
    if not args.quiet:
        print(
            "preparing: compiling kernels and line-of-sight tables (first run only, ~1 min)", file=sys.stderr
        )
    try:
        warm_up(groups, args.seed, _planner_options(args))
    except (ValueError, TypeError, AttributeError, OSError) as err:
        results_dir.discard()
        parser.error(
            f"{err}"
            if isinstance(err, ValueError)
            else f"building an environment: {type(err).__name__}: {err}"
        )


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """The CLI; returns the exit code (0; 1 when the disk filled or the results could not be
    swapped in; 130 on Ctrl-C, 143 on SIGTERM; bad options, a refused ``--out`` or one that
    another run is writing exit 2 through ``parser.error``). Every early end says one line
    (:func:`baselines.outputs.run_command`)."""
    parser = _parser()
    args = parser.parse_args(argv)
    groups = _groups_from_args(parser, args)
    command = ["python", "-m", "baselines.evaluate", *(sys.argv[1:] if argv is None else argv)]

    def work(results_dir: ResultsDir) -> list[str]:
        for note in results_dir.notes:
            print(note, file=sys.stderr)
        start = time.perf_counter()
        _prepare(parser, groups, args, results_dir)
        prepared = time.perf_counter()
        planner = _planner_options(args)
        results = evaluate(
            groups,
            args.episodes,
            args.seed,
            args.workers,
            planner,
            not args.quiet,
            args.backend,
            args.batch_worlds,
        )
        summary = write_results(results, results_dir.staging, args.gif, planner, args.window_s)
        return [
            results_table(summary),
            f"{len(results)} episodes in {time.perf_counter() - prepared:.1f} s "
            f"(after {prepared - start:.1f} s preparing); results in {args.out}/",
        ]

    return run_command(parser, args.out, args.overwrite, command, work, echo=echo)


if __name__ == "__main__":
    code = main()
    exit_quietly_on_signals("the evaluation had ended")
    raise SystemExit(code)
