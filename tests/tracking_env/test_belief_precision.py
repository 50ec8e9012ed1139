"""A float32 belief (``belief.precision="float32"``): the float64 filter's results to within
rounding, the same invariants, and episodes that differ from float64's only in the belief."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_belief import admissible_of, run_ops

import tracking_env
from baselines.policies import AuctionPlanner
from tracking_env.belief import BeliefFilter, predict_update_batch
from tracking_env.city import build_city
from tracking_env.config import ConfigError, make_config

RTOL, ATOL = 1e-4, 1e-9  # float32 rounds to 6e-8; a step chains a few dozen operations


def pair(free: np.ndarray, **kwargs) -> tuple[BeliefFilter, BeliefFilter]:
    """The same filter in float64 and in float32."""
    adm = admissible_of(free)
    return tuple(BeliefFilter(adm, free=free, precision=p, **kwargs) for p in ("float64", "float32"))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    p_continue=st.floats(0.0, 1.0),
    moves=st.sampled_from([0.5, 1.0, 2.4, 3.0]),
    turn_split=st.sampled_from(["all", "no_reverse"]),
)
def test_float32_filter_matches_float64_to_rounding(seed, p_continue, moves, turn_split) -> None:
    rng = np.random.default_rng(seed)
    free = rng.random((9, 8)) < 0.8
    free[4, 4] = True
    f64, f32 = pair(free, p_continue=p_continue, moves_per_step=moves, floor=1e-12, turn_split=turn_split)
    belief = rng.random((8, *free.shape)) * free
    belief /= belief.sum()
    # Zeros included, and now and then a likelihood that rules every cell out (recovery).
    likelihood = rng.random(free.shape) * (rng.random(free.shape) < rng.choice([0.0, 0.7]))
    b32 = belief.astype(np.float32)
    assert f32.update(b32, likelihood)[1] == f64.update(belief, likelihood)[1]
    for got, want in (
        (f32.predict(b32, steps=2), f64.predict(belief, steps=2)),
        (f32.update(b32, likelihood)[0], f64.update(belief, likelihood)[0]),
        (f32.predict_update(b32, likelihood)[0], f64.predict_update(belief, likelihood)[0]),
        (f32.predict_many(b32, 3), f64.predict_many(belief, 3)),
    ):
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)
    marginal32 = f32.predict_update(b32, likelihood)[1]
    assert marginal32.dtype == np.float64
    np.testing.assert_allclose(marginal32, f64.predict_update(belief, likelihood)[1], rtol=RTOL, atol=ATOL)


@settings(max_examples=30, deadline=None)
@given(
    ops=st.lists(
        st.tuples(st.sampled_from(["predict", "update", "zero", "sparse"]), st.integers(0, 2**32 - 1))
    )
)
def test_float32_beliefs_stay_distributions_with_full_support(ops) -> None:
    config = make_config("fig6", belief={"precision": "float32"})
    filt = BeliefFilter.from_config(config, build_city(config))
    belief = filt.prior()
    assert belief.dtype == np.float32
    run_ops(filt, filt.free, belief, ops)


def test_the_batched_kernel_gives_each_world_its_single_result() -> None:
    config = make_config("fig9", belief={"precision": "float32"})
    filt = BeliefFilter.from_config(config, build_city(config))
    rng = np.random.default_rng(0)
    beliefs = np.stack([filt.predict(filt.point(20 + k, 24)) for k in range(3)])
    likelihood = rng.random((3, *filt.shape[1:]))  # float64: converted to the filter's type
    posterior, marginal, _, recovered = predict_update_batch(filt, beliefs, likelihood)
    for b in range(3):
        one, one_marginal, _ = filt.predict_update(beliefs[b], likelihood[b])
        np.testing.assert_array_equal(posterior[b], one)
        np.testing.assert_array_equal(marginal[b], one_marginal)
    assert posterior.dtype == np.float32 and not recovered.any()


def test_the_wrong_type_and_an_unknown_precision_are_refused() -> None:
    free = np.ones((5, 5), dtype=bool)
    f64, f32 = pair(free)
    with pytest.raises(ValueError, match="must be a float32 C-contiguous"):
        f32.predict(f64.uniform())
    with pytest.raises(ValueError, match="must be a float64 C-contiguous"):
        f64.update(f32.uniform(), np.ones((5, 5)))
    with pytest.raises(ValueError, match="out must be a float32"):
        f32.predict(f32.uniform(), out=np.empty((8, 5, 5)))
    with pytest.raises(ValueError, match=r"precision='float16' must be one of \('float64', 'float32'\)"):
        BeliefFilter(admissible_of(free), free=free, precision="float16")
    with pytest.raises(ConfigError, match=r"belief.precision='half' is not allowed: expected one of"):
        make_config("fig6", belief={"precision": "half"})
    # A float32 floor must be a normal float32 (or 0); float64 takes any floor in range.
    with pytest.raises(
        ConfigError, match=r"belief.floor=1e-35.*0 or at least 1e-30 with belief.precision='float32'"
    ):
        make_config("fig6", belief={"precision": "float32", "floor": 1e-35})
    with pytest.raises(ValueError, match=r"floor=1e-40 must be 0 or at least 1e-30 with precision='float32'"):
        BeliefFilter(admissible_of(free), free=free, floor=1e-40, precision="float32")
    assert make_config("fig6", belief={"floor": 1e-35}).belief.floor == 1e-35
    assert BeliefFilter(admissible_of(free), free=free, floor=0.0, precision="float32").floor == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"scenario": "fig9"}, {"scenario": "fig12", "n_uav": 2, "n_ugv": 2}],
    ids=["fig6", "fig9", "fig12-2+2"],
)
def test_a_float32_episode_is_the_float64_one_up_to_the_beliefs_rounding(kwargs) -> None:
    """Detections depend on the poses and the target only, so under the same actions the two
    episodes move, detect and reward alike, and only the belief and what is read from it round."""
    envs = [
        tracking_env.parallel_env(observation="dict", **kwargs, belief={"precision": p}, duration_s=300.0)
        for p in ("float64", "float32")
    ]
    observations = [env.reset(seed=4)[0] for env in envs]
    rng = np.random.default_rng(1)
    while envs[0].agents:
        actions = {}
        for agent in envs[0].agents:
            mask = observations[0][agent]["action_mask"]
            actions[agent] = int(rng.choice(np.flatnonzero(mask)))
        steps = [env.step(actions) for env in envs]
        observations = [step[0] for step in steps]
        (obs64, rew64, _, trunc64, info64), (obs32, rew32, _, trunc32, info32) = steps
        assert trunc64 == trunc32
        for agent in obs64:
            np.testing.assert_array_equal(info64[agent]["detected"], info32[agent]["detected"])
            np.testing.assert_array_equal(info64[agent]["target_position"], info32[agent]["target_position"])
            np.testing.assert_array_equal(obs64[agent]["vector"], obs32[agent]["vector"])
            np.testing.assert_allclose(obs32[agent]["map"], obs64[agent]["map"], rtol=RTOL, atol=1e-6)
            # A float32 marginal may sum past 1 by a rounding: the map still lies in its space.
            assert envs[1].observation_space(agent).contains(obs32[agent])
            assert rew32[agent] == pytest.approx(rew64[agent], rel=RTOL, abs=1e-9)
        state64, state32 = (env.world_state for env in envs)
        for row64, row32 in zip(state64.vehicles, state32.vehicles, strict=True):
            np.testing.assert_array_equal(row64, row32)
        assert state32.belief.dtype == np.float32
        assert np.abs(state32.belief - state64.belief).sum() < 1e-5


def test_the_planners_score_a_float32_belief_in_float64() -> None:
    env = tracking_env.parallel_env(scenario="fig12", belief={"precision": "float32"})
    env.reset(seed=2)
    planner = AuctionPlanner(env)
    knowledge = env.team_knowledge()
    weights = planner.model.predicted_beliefs(knowledge)
    assert knowledge.belief.dtype == np.float32 and weights.dtype == np.float64
    stack = env.world.belief.predict_many(knowledge.belief, planner.horizon)
    np.testing.assert_array_equal(weights, stack.astype(np.float64).sum(axis=1))
