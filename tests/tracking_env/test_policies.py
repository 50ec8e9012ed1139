"""The policy protocol and its registry (:mod:`tracking_env.policies`): the names tracking-env
registers, how specs are read, the options each factory takes, and the errors of a bad spec, a
broken or doubly registered entry point."""

from __future__ import annotations

import ast
import importlib.metadata
from pathlib import Path

import pytest

import tracking_env
from baselines.policies import AuctionPlanner, GreedyPolicy, PlannerOptions, RandomPolicy
from tracking_env import policies
from tracking_env.policies import (
    ENTRY_POINT_GROUP,
    OWN_POLICIES,
    Policy,
    PolicySpec,
    UnknownPolicyError,
    accepted_options,
    check_spec,
    make_policy,
    observation_only,
    registered,
    spec_names,
)

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "training" / "models" / "mppo_mixed_dagger_ppo"


@pytest.fixture
def fake_entry_points(monkeypatch: pytest.MonkeyPatch):
    """``install(*entry_points)`` makes the registry see only those (the real ones come back after)."""

    def install(*entries: importlib.metadata.EntryPoint) -> None:
        monkeypatch.setattr(
            policies.importlib.metadata,
            "entry_points",
            lambda group: [e for e in entries if e.group == group],
        )
        registered.cache_clear()

    yield install
    registered.cache_clear()


def _entry(name: str, value: str) -> importlib.metadata.EntryPoint:
    return importlib.metadata.EntryPoint(name, value, ENTRY_POINT_GROUP)


def test_the_registry_holds_what_pyproject_registers() -> None:
    """The installed entry points are those of pyproject.toml's table, and OWN_POLICIES names them."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11 and later
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"][ENTRY_POINT_GROUP]
    ours = {name: entry.value for name, entry in registered().items() if name in table}
    assert ours == table
    assert sorted(table) == sorted(OWN_POLICIES)
    assert spec_names()[:5] == ["auction", "auction+value:ARGUMENT", "centralized", "greedy", "independent"]
    assert "learned:ARGUMENT" in spec_names() and "learned+trust:ARGUMENT" in spec_names()


def test_every_own_policy_is_built_by_name_and_says_whether_it_reads_the_env() -> None:
    """Each registered planner builds from the default env and satisfies the protocol; only the
    observation-only policies (random, a learned model) may be batched."""
    env = tracking_env.parallel_env(scenario="fig6")
    built = {
        name: make_policy(name, env)
        for name in ("auction", "centralized", "greedy", "independent", "lookahead")
    }
    built["random"] = make_policy("random", env)
    built["learned"] = make_policy(f"learned:{SHIPPED}", env)
    assert type(built["auction"]) is AuctionPlanner and type(built["greedy"]) is GreedyPolicy
    for name, policy in built.items():
        assert isinstance(policy, Policy), name
        assert observation_only(policy) == (name in ("random", "learned")), name
    observations, _ = env.reset(seed=0)
    for name, policy in built.items():
        policy.reset(0)
        actions = policy.act(observations)
        assert sorted(actions) == sorted(env.agents), name
        assert all(type(a) is int and 0 <= a < 5 for a in actions.values()), name


def test_specs_split_at_the_first_colon() -> None:
    assert PolicySpec.parse("auction") == PolicySpec("auction", None)
    assert PolicySpec.parse("learned:runs/a:b") == PolicySpec("learned", "runs/a:b")
    assert PolicySpec.parse("learned:") == PolicySpec("learned", "")
    with pytest.raises(ValueError, match=r"policy=':x' has no name before the colon"):
        PolicySpec.parse(":x")
    with pytest.raises(ValueError, match=r"policy=3 is not allowed: expected a name or NAME:ARGUMENT string"):
        PolicySpec.parse(3)  # type: ignore[arg-type]


def test_bad_specs_are_refused_by_name() -> None:
    with pytest.raises(UnknownPolicyError, match=r"policy='nope' is not known: expected one of \['auction'"):
        check_spec("nope")
    with pytest.raises(
        ValueError, match=r"policy='auction:3': auction takes no argument, write it as 'auction'"
    ):
        check_spec("auction:3")
    with pytest.raises(ValueError, match=r"policy='learned': learned needs an argument, learned:ARGUMENT"):
        check_spec("learned")
    assert check_spec(f"learned:{SHIPPED}") == PolicySpec("learned", str(SHIPPED))
    env = tracking_env.parallel_env()
    with pytest.raises(
        ValueError, match=r"the argument comes from the spec \(NAME:ARGUMENT\), not an option"
    ):
        make_policy("learned:x", env, argument="y")


def test_planner_options_reach_the_factories_that_name_them() -> None:
    """--horizon, --tie-break and --tie-tolerance go to every factory with a parameter of that name:
    the tree planners (greedy has no horizon), not random or the learned loaders."""
    options = PlannerOptions(horizon=2, tie_break="random", tie_tolerance=0.5)
    full = {"tie_break": "random", "tie_tolerance": 0.5, "horizon": 2}
    assert options.for_policy("auction") == full
    assert options.for_policy("centralized") == full
    assert options.for_policy("greedy") == {"tie_break": "random", "tie_tolerance": 0.5}
    assert options.for_policy("random") == {}
    assert options.for_policy(f"learned:{SHIPPED}") == {}
    assert PlannerOptions().for_policy("lookahead") == {"tie_break": "first", "tie_tolerance": 0.0}
    assert accepted_options("random", {"seed": 3, "horizon": 1}) == {"seed": 3}


def test_a_policy_package_is_found_and_built(fake_entry_points) -> None:
    """An entry point of another distribution is a policy like ours; a factory taking ``argument``
    gets the text after the colon."""
    fake_entry_points(
        _entry("random", "baselines.policies:RandomPolicy"),
        _entry("seeded", "baselines.policies:RandomPolicy"),
    )
    env = tracking_env.parallel_env()
    assert type(make_policy("seeded", env, seed=1)) is RandomPolicy
    assert [name for name in registered()] == ["random", "seeded"]
    with pytest.raises(UnknownPolicyError, match=r"tracking-env's own \['auction', .*reinstall it"):
        make_policy("auction", env)


def test_broken_doubled_and_non_policy_entry_points_fail_clearly(fake_entry_points) -> None:
    fake_entry_points(_entry("broken", "no_such_module_anywhere:Policy"))
    with pytest.raises(
        ImportError, match=r"policy 'broken': its entry point no_such_module_anywhere:Policy .*does not load"
    ):
        check_spec("broken")
    fake_entry_points(
        _entry("twice", "baselines.policies:RandomPolicy"), _entry("twice", "baselines.policies:GreedyPolicy")
    )
    with pytest.raises(
        ValueError, match=r"policy name 'twice' is registered twice .*RandomPolicy.*GreedyPolicy"
    ):
        registered()
    fake_entry_points(_entry("number", "math:pi"), _entry("text", "builtins:str"))
    env = tracking_env.parallel_env()
    with pytest.raises(ValueError, match=r"policy 'number': its entry point math:pi is not callable"):
        make_policy("number", env)
    with pytest.raises(ValueError, match=r"policy 'text': its factory returned a str, which has no reset"):
        make_policy("text", env)


def test_baselines_imports_nothing_of_training() -> None:
    """No module of baselines/ names the training package in an import (the registry finds the
    learned loaders through entry points instead)."""
    for path in sorted((ROOT / "baselines").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = (
                [alias.name for alias in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            assert not any(name == "training" or name.startswith("training.") for name in names), path.name
