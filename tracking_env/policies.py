"""Team policies: the protocol every policy implements, and the registry that finds them by name.

A policy acts for a whole team of a tracking env. It is built from the env by a *factory*
(``factory(env, **options)``, usually the policy's class) and has two methods:

- ``reset(seed)``: a new episode starts (seed any randomness of the policy from ``seed``);
- ``act(observations) -> {agent: action}``: one integer action per agent of ``observations``
  (the env's observations of the live agents, in the env's own observation format).

An optional attribute ``observation_only = True`` tells the evaluation harness that ``act``
reads nothing but its observations (not the env's state through ``env.team_knowledge()``, as
the tree planners do), so it may play several episodes at once on the worlds of one vector env,
each with a shallow copy of the policy reset with that episode's seed.

The protocol lives here, in the package that both the planners (``baselines``) and the learned
policies (``training``) build on, so neither imports the other to be found.

## The registry

Factories are found through the entry points of group :data:`ENTRY_POINT_GROUP`, the way pytest
finds its plugins: any installed distribution can add one in its ``pyproject.toml``::

    [project.entry-points."tracking_env.policies"]
    my_planner = "my_package.planner:MyPlanner"

and ``python -m baselines.evaluate --policy my_planner`` then runs it beside ours. tracking-env
registers its own planners (``auction``, ``centralized``, ...) and its learned-model loaders
(``learned``, ``learned+trust``) the same way.

A policy spec is ``NAME`` or ``NAME:ARGUMENT``. The text after the first colon goes to the
factory as its keyword ``argument`` (``learned:runs/ppo`` calls the ``learned`` factory with
``argument="runs/ppo"``): a factory whose signature has a parameter called ``argument`` takes
one, any other takes none.
"""

from __future__ import annotations

import functools
import importlib.metadata
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

#: The entry-point group policy factories are registered under.
ENTRY_POINT_GROUP = "tracking_env.policies"
#: The keyword through which a factory receives the text after the colon of ``NAME:ARGUMENT``.
ARGUMENT = "argument"
#: The names tracking-env itself registers (in its ``pyproject.toml``): when they are missing the
#: install predates the registry, which :class:`UnknownPolicyError` says.
OWN_POLICIES = (
    "auction",
    "auction+value",
    "centralized",
    "greedy",
    "independent",
    "learned",
    "learned+trust",
    "lookahead",
    "random",
)

Observations = Mapping[str, Any]
Actions = dict[str, int]


@runtime_checkable
class Policy(Protocol):
    """A team policy: one action per live agent, built from an env by its factory."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; seed the policy's randomness from ``seed`` (None: keep it)."""

    def act(self, observations: Observations) -> Actions:
        """One integer action for every agent of ``observations`` (agent name -> observation)."""


#: What a registry entry loads: ``factory(env, **options)`` (and ``argument=...`` for
#: ``NAME:ARGUMENT`` specs) returns a :class:`Policy`.
PolicyFactory = Callable[..., Policy]


class UnknownPolicyError(ValueError):
    """A policy spec names no registered policy."""


def observation_only(policy: Any) -> bool:
    """Whether ``policy`` says that it acts on its observations alone (``observation_only = True``)."""
    return getattr(policy, "observation_only", False) is True


@dataclass(frozen=True)
class PolicySpec:
    """A parsed policy spec: ``NAME`` or ``NAME:ARGUMENT``.

    Attributes:
        name: the registered name.
        argument: the text after the first colon, or None when there is no colon.
    """

    name: str
    argument: str | None = None

    @classmethod
    def parse(cls, spec: str) -> PolicySpec:
        """Split ``spec`` at its first colon.

        Raises:
            ValueError: not a string, or an empty name.
        """
        if not isinstance(spec, str):
            raise ValueError(f"policy={spec!r} is not allowed: expected a name or NAME:ARGUMENT string")
        name, colon, argument = spec.partition(":")
        if not name:
            raise ValueError(f"policy={spec!r} has no name before the colon: expected NAME or NAME:ARGUMENT")
        return cls(name, argument if colon else None)


@functools.cache
def registered() -> dict[str, importlib.metadata.EntryPoint]:
    """Every registered policy name and its entry point, sorted by name (read once per process).

    Raises:
        ValueError: two installed distributions register one name with different factories.
    """
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        other = found.get(entry.name)
        if other is not None and other.value != entry.value:
            raise ValueError(
                f"policy name {entry.name!r} is registered twice in the entry points "
                f"{ENTRY_POINT_GROUP!r}: {other.value} ({_distribution(other)}) and {entry.value} "
                f"({_distribution(entry)}); uninstall one of them"
            )
        found[entry.name] = entry
    return dict(sorted(found.items()))


def _distribution(entry: importlib.metadata.EntryPoint) -> str:
    dist = getattr(entry, "dist", None)
    return f"from {dist.name}" if dist is not None else "of an unknown distribution"


def load_factory(name: str) -> PolicyFactory:
    """The factory registered as ``name``, imported.

    Raises:
        UnknownPolicyError: no policy of that name (the message lists the registered ones).
        ImportError: the factory's module does not import (the message names the entry point).
    """
    entries = registered()
    entry = entries.get(name)
    if entry is None:
        raise UnknownPolicyError(_unknown_message(name, entries))
    try:
        factory = entry.load()
    except Exception as err:
        raise ImportError(
            f"policy {name!r}: its entry point {entry.value} ({_distribution(entry)}) does not load: "
            f"{type(err).__name__}: {err}"
        ) from err
    if not callable(factory):
        raise ValueError(f"policy {name!r}: its entry point {entry.value} is not callable")
    return factory


def _unknown_message(name: str, entries: Mapping[str, Any]) -> str:
    message = f"policy={name!r} is not known: expected one of {spec_names()}"
    missing = [own for own in OWN_POLICIES if own not in entries]
    if missing:
        message += (
            f"; tracking-env's own {missing} are not registered either: the installed package's "
            f"metadata predates them or it runs from a source tree, so reinstall it (pip install -e .)"
        )
    return message


def takes_argument(factory: PolicyFactory) -> bool:
    """Whether ``factory`` takes the ``ARGUMENT`` of a ``NAME:ARGUMENT`` spec (a parameter called
    ``argument``)."""
    try:
        return ARGUMENT in inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False


def spec_names() -> list[str]:
    """The registered names as specs are written: ``NAME``, or ``NAME:ARGUMENT`` for a factory
    that takes an argument (judged from its signature; an entry that does not load shows as ``NAME``)."""
    names = []
    for name in registered():
        try:
            needs = takes_argument(load_factory(name))
        except (ImportError, ValueError):
            needs = False
        names.append(f"{name}:ARGUMENT" if needs else name)
    return names


def check_spec(spec: str) -> PolicySpec:
    """Parse ``spec`` and check that it names a registered factory that takes an argument exactly
    when the spec gives one, without building anything.

    Raises:
        UnknownPolicyError: no policy of that name.
        ValueError: a bad spec, an argument where none is taken or none where one is needed.
        ImportError: the factory does not import.
    """
    parsed = PolicySpec.parse(spec)
    factory = load_factory(parsed.name)
    if takes_argument(factory) and not parsed.argument:
        raise ValueError(f"policy={spec!r}: {parsed.name} needs an argument, {parsed.name}:ARGUMENT")
    if parsed.argument is not None and not takes_argument(factory):
        raise ValueError(f"policy={spec!r}: {parsed.name} takes no argument, write it as {parsed.name!r}")
    return parsed


def accepted_options(spec: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``options`` that the factory of ``spec`` names as parameters (a ``**kwargs``
    catch-all accepts none of them): how the command line's planner options reach every policy
    that has them and no other."""
    factory = load_factory(PolicySpec.parse(spec).name)
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return {}
    return {
        key: value
        for key, value in options.items()
        if key in parameters and parameters[key].kind is not inspect.Parameter.VAR_KEYWORD
    }


def make_policy(spec: str, env: Any, **options: Any) -> Policy:
    """The policy of ``spec`` (``NAME`` or ``NAME:ARGUMENT``, see the module) built for ``env``.

    Args:
        spec: a registered name, or ``NAME:ARGUMENT``.
        env: the env the policy acts in (its factory's first argument).
        options: keyword options of the factory.

    Raises:
        UnknownPolicyError: no policy of that name.
        ValueError: a bad spec, options the factory does not take, any error of the factory, or a
            factory that returns no :class:`Policy`.
        ImportError: the factory does not import.
    """
    parsed = check_spec(spec)
    factory = load_factory(parsed.name)
    if ARGUMENT in options:
        raise ValueError(f"policy {spec!r}: the argument comes from the spec (NAME:ARGUMENT), not an option")
    arguments = dict(options) if parsed.argument is None else {ARGUMENT: parsed.argument, **options}
    try:
        inspect.signature(factory).bind(env, **arguments)
    except TypeError as err:
        raise ValueError(f"bad options {options} for policy {parsed.name!r}: {err}") from err
    except ValueError:  # no signature to check (a builtin): the call says
        pass
    policy = factory(env, **arguments)
    if not isinstance(policy, Policy):
        raise ValueError(
            f"policy {parsed.name!r}: its factory returned a {type(policy).__name__}, which has no "
            "reset(seed) and act(observations) methods"
        )
    return policy
