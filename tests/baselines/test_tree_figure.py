"""The look-ahead tree figure (Figs. 4-5): its leaves' returns against the planner's own scoring
of the same paths, its nodes against the env's moves, and the files the command writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from baselines import figures
from baselines.policies import AuctionPlanner
from baselines.tree_figure import TREE_ROW_HEIGHT, TREE_WIDTH, check_decision, tree_decision
from tracking_env.config import make_config
from tracking_env.env import UrbanTrackingEnv

CONFIG = make_config("fig6", duration_s=20.0)


@pytest.fixture(scope="module", params=[0, 6])
def decision(request: pytest.FixtureRequest):
    """fig6 seed 0 at its first decision (the prior, searching) and at 12 s (its first detection)."""
    return tree_decision(CONFIG, seed=0, step=request.param, scenario="fig6")


def _env_at(step: int) -> tuple[UrbanTrackingEnv, AuctionPlanner, dict]:
    env = UrbanTrackingEnv(config=CONFIG)
    planner = AuctionPlanner(env)
    planner.reset(0)
    observations, _ = env.reset(seed=0)
    for _ in range(step):
        observations, *_ = env.step(planner.act(observations))
    return env, planner, observations


def test_every_leaf_scores_as_the_planner_scores_its_path_beside_the_fixed_ones(decision) -> None:
    tree_of, _ = decision
    assert check_decision(tree_of) == []
    _, planner, observations = _env_at(tree_of.step)
    plans = planner.plan(observations)
    assert [t.agent for t in tree_of.trees] == [r.winner for r in planner.rounds]
    rng = np.random.default_rng(0)
    fixed: dict[str, tuple[int, ...]] = {}
    for tree in tree_of.trees:
        assert tree.sequence(tree.chosen) == plans[tree.agent]
        legal = np.flatnonzero(tree.legal)
        assert np.isnan(tree.leaf_j[~tree.legal]).all() and np.isfinite(tree.leaf_j[legal]).all()
        worst = int(legal[np.argmin(tree.leaf_j[legal])])
        for leaf in {tree.chosen, worst, *rng.choice(legal, 5).tolist()}:
            # Eq. 12 of the earlier winners' paths and this leaf's, summed by the planner itself.
            want = planner.joint_return(observations, {**fixed, tree.agent: tree.sequence(leaf)})
            assert tree.leaf_j[leaf] == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert tree.fixed_j == pytest.approx(planner.joint_return(observations, fixed) if fixed else 0.0)
        assert tree.bid == pytest.approx(np.nanmax(tree.leaf_j), rel=1e-12, abs=1e-12)
        fixed[tree.agent] = tree.sequence(tree.chosen)


def test_the_nodes_are_the_poses_the_env_moves_the_vehicles_to(decision) -> None:
    tree_of, _ = decision
    env, planner, observations = _env_at(tree_of.step)
    trees = {t.agent: t for t in tree_of.trees}
    for tree in tree_of.trees:
        np.testing.assert_allclose(
            tree.positions[0], env.world_state.vehicles[env.possible_agents.index(tree.agent)][:2]
        )
    plans = planner.plan(observations)
    # Two steps along the chosen paths: the vehicles arrive at the chosen paths' depth-1 and 2 nodes.
    for depth in (1, 2):
        observations, *_ = env.step({agent: plans[agent][depth - 1] for agent in env.agents})
        for i, agent in enumerate(env.possible_agents):
            tree = trees[agent]
            node = tree.path(tree.chosen)[depth]
            np.testing.assert_allclose(tree.positions[node], env.world_state.vehicles[i][:2], atol=1e-9)
    # The UAV's tree holds every roll sequence; the road UGV's only moves along the road graph.
    uav, ugv = trees["uav_0"], trees["ugv_0"]
    assert uav.legal.all() and len(uav.legal) == 125 and uav.actions[0] == "-30°"
    assert 0 < ugv.legal.sum() < 125 and ugv.actions == ("stay", "N", "E", "S", "W")
    steps = np.diff(ugv.positions[ugv.path(int(np.flatnonzero(ugv.legal)[-1]))], axis=0)
    assert set(np.round(np.abs(steps).sum(axis=1), 9)) <= {0.0, 5.0}


def test_the_command_writes_the_figure_and_every_legal_leaf(tmp_path: Path) -> None:
    lines: list[str] = []
    argv = ["tree", "--scenario", "fig6", "--step", "1", "--out", str(tmp_path)]
    assert figures.main(argv, echo=lines.append) == 0
    with Image.open(tmp_path / "tree.png") as image:
        assert image.size == (round(TREE_WIDTH * figures.DPI), round(2 * TREE_ROW_HEIGHT * figures.DPI))
    data = json.loads((tmp_path / "tree.json").read_text())
    assert data["step"] == 1 and data["time_s"] == 2.0
    decision, _ = tree_decision(make_config("fig6"), 0, 1, "fig6")
    for written, tree in zip(data["vehicles"], decision.trees, strict=True):
        assert written["agent"] == tree.agent and written["legal_leaves"] == int(tree.legal.sum())
        assert len(written["leaves"]) == written["legal_leaves"]
        assert max(leaf["j"] for leaf in written["leaves"]) == pytest.approx(written["bid"])
        assert written["chosen"] == [tree.actions[a] for a in tree.sequence(tree.chosen)]
    assert any("round 1" in line for line in lines)


@pytest.mark.parametrize(
    ("argv", "message"), [(["--step", "150"], "--step=150"), (["--horizon", "0"], "--horizon")]
)
def test_the_command_refuses_a_decision_the_episode_does_not_have(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        figures.main(["tree", *argv, "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
