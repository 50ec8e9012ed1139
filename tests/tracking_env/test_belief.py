"""The belief filter: hand-worked motion and update cases, a transition-by-transition reference,
recovery, the floor, batching, and invariants over random predict/update sequences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking_env.belief import BeliefFilter, BeliefRecoveryError
from tracking_env.city import build_city
from tracking_env.config import ConfigError, make_config
from tracking_env.grid import DIRECTIONS

# The compass moves as (d_row, d_col), rows north and columns east, written out independently.
N, NE, E, SE, S, SW, W, NW = range(8)
MOVES = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
PC = 0.9
Q = (1.0 - PC) / 7.0


def admissible_of(free: np.ndarray) -> np.ndarray:
    """(8, R, C): move d from a free cell lands on a free cell of the grid (plain loops)."""
    rows, cols = free.shape
    adm = np.zeros((8, rows, cols), dtype=bool)
    for d, (dr, dc) in enumerate(MOVES):
        for r in range(rows):
            for c in range(cols):
                rr, cc = r + dr, c + dc
                adm[d, r, c] = free[r, c] and 0 <= rr < rows and 0 <= cc < cols and free[rr, cc]
    return adm


def make_filter(
    free: np.ndarray,
    p_continue: float = PC,
    moves_per_step: float = 1.0,
    floor: float = 0.0,
    turn_split: str = "all",
) -> BeliefFilter:
    return BeliefFilter(
        admissible_of(free), p_continue, moves_per_step, floor, free=free, turn_split=turn_split
    )


def reference_substep(
    free: np.ndarray, belief: np.ndarray, p_continue: float, turn_split: str = "all"
) -> np.ndarray:
    """One cell move applied state by state from the model's definition, then normalized.

    ``turn_split="no_reverse"``: the reverse weighs 0 and the other six (1 - P_c) / 6; with no
    admissible move of positive weight, an admissible reverse takes everything.
    """
    rows, cols = free.shape
    sides = 7.0 if turn_split == "all" else 6.0
    q = (1.0 - p_continue) / sides
    out = np.zeros_like(belief)
    for d in range(8):
        for r in range(rows):
            for c in range(cols):
                mass = belief[d, r, c]
                if mass == 0.0 or not free[r, c]:
                    continue
                moves, back = [], []
                for d2, (dr, dc) in enumerate(MOVES):
                    rr, cc = r + dr, c + dc
                    weight = p_continue if d2 == d else q
                    reverse = turn_split == "no_reverse" and d2 == (d + 4) % 8
                    inside = 0 <= rr < rows and 0 <= cc < cols and free[rr, cc]
                    if inside and reverse:
                        back.append((d2, rr, cc, 1.0))
                    elif inside and weight > 0.0:
                        moves.append((d2, rr, cc, weight))
                moves = moves or back
                if not moves:
                    out[d, r, c] += mass
                    continue
                total = sum(m[3] for m in moves)
                for d2, rr, cc, weight in moves:
                    out[d2, rr, cc] += mass * (weight / total)
    return out / out.sum()


def heading(shape: tuple[int, int], d: int, row: int, col: int) -> np.ndarray:
    """All mass at (row, col) having last moved in direction d."""
    belief = np.zeros((8, *shape))
    belief[d, row, col] = 1.0
    return belief


def random_belief(rng: np.random.Generator, free: np.ndarray, batch: tuple[int, ...] = ()) -> np.ndarray:
    belief = rng.random((*batch, 8, *free.shape)) * free
    belief *= rng.random(belief.shape) < 0.5
    belief[..., 0, :, :] += free * 1e-3
    return belief / belief.sum(axis=(-3, -2, -1), keepdims=True)


def floored(belief: np.ndarray, floor: float, free: np.ndarray) -> np.ndarray:
    """The floor by its definition: normalize, lift every free entry below ``floor`` to it, renormalize."""
    out = belief / belief.sum()
    out = np.where((out < floor) & free[None], floor, out)
    return out / out.sum()


@pytest.fixture(scope="module")
def paper_map() -> tuple[BeliefFilter, np.ndarray]:
    config = make_config("fig6")
    city = build_city(config)
    return BeliefFilter.from_config(config, city), city.free


def test_direction_order_matches_the_grid() -> None:
    assert DIRECTIONS.tolist() == [list(m) for m in MOVES]


def test_open_space_one_substep_heading_east() -> None:
    free = np.ones((7, 7), dtype=bool)
    predicted = make_filter(free).predict(heading((7, 7), E, 3, 3))
    expected = np.zeros_like(predicted)
    for d, (dr, dc) in enumerate(MOVES):
        expected[d, 3 + dr, 3 + dc] = PC if d == E else Q
    np.testing.assert_allclose(predicted, expected, rtol=1e-13, atol=1e-16)
    assert predicted[E, 3, 4] == pytest.approx(0.9, rel=1e-13)
    assert predicted[N, 4, 3] == pytest.approx(0.1 / 7, rel=1e-13)


def test_open_space_two_substeps_heading_east() -> None:
    free = np.ones((7, 7), dtype=bool)
    predicted = make_filter(free, moves_per_step=2).predict(heading((7, 7), E, 3, 3))
    marginal = predicted.sum(axis=0)
    # Two cells east: E, E is the only path ending in direction E; NE, SE and SE, NE also arrive.
    assert predicted[E, 3, 5] == pytest.approx(PC**2, rel=1e-13)
    assert predicted[SE, 3, 5] == pytest.approx(Q * Q, rel=1e-13)
    assert predicted[NE, 3, 5] == pytest.approx(Q * Q, rel=1e-13)
    assert marginal[3, 5] == pytest.approx(PC**2 + 2 * Q * Q, rel=1e-13)
    # One north, two east: E then NE (stored under NE), or NE then E (stored under E).
    assert predicted[NE, 4, 5] == pytest.approx(PC * Q, rel=1e-13)
    assert predicted[E, 4, 5] == pytest.approx(Q * Q, rel=1e-13)
    assert marginal[4, 5] == pytest.approx(PC * Q + Q * Q, rel=1e-13)
    # Back home: any first move d (weight P_c for E, q otherwise), then its reverse (q).
    assert predicted[W, 3, 3] == pytest.approx(PC * Q, rel=1e-13)
    assert predicted[S, 3, 3] == pytest.approx(Q * Q, rel=1e-13)
    assert marginal[3, 3] == pytest.approx(Q * (PC + 7 * Q), rel=1e-13)
    assert predicted.sum() == pytest.approx(1.0, abs=1e-14)


def test_forward_move_into_a_building_is_dropped() -> None:
    free = np.ones((7, 7), dtype=bool)
    free[3, 4] = False
    predicted = make_filter(free).predict(heading((7, 7), E, 3, 3))
    expected = np.zeros_like(predicted)
    for d, (dr, dc) in enumerate(MOVES):
        if d != E:
            expected[d, 3 + dr, 3 + dc] = 1.0 / 7.0
    np.testing.assert_allclose(predicted, expected, rtol=1e-13, atol=1e-16)


def test_facing_a_wall_the_remaining_moves_share_equally() -> None:
    free = np.ones((7, 7), dtype=bool)
    free[2:5, 4] = False
    predicted = make_filter(free).predict(heading((7, 7), E, 3, 3))
    expected = np.zeros_like(predicted)
    for d in (N, S, SW, W, NW):
        dr, dc = MOVES[d]
        expected[d, 3 + dr, 3 + dc] = 1.0 / 5.0
    np.testing.assert_allclose(predicted, expected, rtol=1e-13, atol=1e-16)


def test_along_the_grid_edge_the_forward_move_is_renormalized() -> None:
    free = np.ones((7, 7), dtype=bool)
    predicted = make_filter(free).predict(heading((7, 7), E, 0, 3))
    z = PC + 4 * Q
    expected = np.zeros_like(predicted)
    expected[E, 0, 4] = PC / z
    for d, (r, c) in ((N, (1, 3)), (NE, (1, 4)), (W, (0, 2)), (NW, (1, 2))):
        expected[d, r, c] = Q / z
    np.testing.assert_allclose(predicted, expected, rtol=1e-13, atol=1e-16)
    assert predicted[E, 0, 4] == pytest.approx(0.9 / (0.9 + 0.4 / 7), rel=1e-13)


def test_walled_in_cell_and_certain_forward_move_keep_their_mass() -> None:
    free = np.zeros((7, 7), dtype=bool)
    free[3, 3] = True
    free[0, :] = True
    filt = make_filter(free)
    belief = filt.uniform()
    predicted = filt.predict(belief)
    np.testing.assert_allclose(predicted[:, 3, 3], belief[:, 3, 3], rtol=1e-13)
    assert predicted.sum() == pytest.approx(1.0, abs=1e-14)

    open_free = np.ones((7, 7), dtype=bool)
    open_free[3, 4] = False
    stuck = make_filter(open_free, p_continue=1.0).predict(heading((7, 7), E, 3, 3))
    assert stuck[E, 3, 3] == 1.0
    assert stuck.sum() == 1.0


def test_predict_matches_the_reference_on_the_paper_map(paper_map) -> None:
    filt, free = paper_map
    belief = random_belief(np.random.default_rng(1), free)
    one_move = BeliefFilter(admissible_of(free), filt.p_continue, 1, filt.floor, free=free)
    expected = floored(reference_substep(free, belief, filt.p_continue), filt.floor, free)
    np.testing.assert_allclose(one_move.predict(belief), expected, rtol=1e-12, atol=1e-24)


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(3, 9),
    cols=st.integers(3, 9),
    p_continue=st.sampled_from([0.0, 0.9, 1.0]) | st.floats(0.0, 1.0),
    moves=st.sampled_from([1.0, 2.4]),
    turn_split=st.sampled_from(["all", "no_reverse"]),
)
def test_predict_matches_the_reference_on_random_maps(
    seed: int, rows: int, cols: int, p_continue: float, moves: float, turn_split: str
) -> None:
    rng = np.random.default_rng(seed)
    free = rng.random((rows, cols)) < 0.7
    free[rng.integers(rows), rng.integers(cols)] = True
    belief = random_belief(rng, free)
    expected = belief
    for _ in range(int(moves)):
        expected = reference_substep(free, expected, p_continue, turn_split)
    fraction = moves - int(moves)
    if fraction:
        expected = (1 - fraction) * expected + fraction * reference_substep(
            free, expected, p_continue, turn_split
        )
    predicted = make_filter(free, p_continue, moves, turn_split=turn_split).predict(belief)
    assert predicted.min() >= 0.0
    np.testing.assert_allclose(predicted, expected, rtol=1e-11, atol=1e-15)


def test_the_split_that_never_reverses_by_hand() -> None:
    # Open space heading east: 0.9 on, 0.1 / 6 to each side move, nothing back west.
    free = np.ones((7, 7), dtype=bool)
    predicted = make_filter(free, turn_split="no_reverse").predict(heading((7, 7), E, 3, 3))
    expected = np.zeros_like(predicted)
    for d, (dr, dc) in enumerate(MOVES):
        expected[d, 3 + dr, 3 + dc] = 0.0 if d == W else PC if d == E else (1 - PC) / 6
    np.testing.assert_allclose(predicted, expected, rtol=1e-13, atol=1e-16)
    assert predicted[W, 3, 2] == 0.0
    # Facing a wall: the 4 side moves left (N, S, NW, SW) share everything, west still gets 0.
    free[2:5, 4] = False
    predicted = make_filter(free, turn_split="no_reverse").predict(heading((7, 7), E, 3, 3))
    for d in (N, S, SW, NW):
        dr, dc = MOVES[d]
        assert predicted[d, 3 + dr, 3 + dc] == pytest.approx(0.25, rel=1e-13)
    assert predicted[W, 3, 2] == 0.0
    # A dead end of a one-cell corridor: heading east into it, the only way is back west.
    corridor = np.zeros((3, 7), dtype=bool)
    corridor[1, :] = True
    predicted = make_filter(corridor, turn_split="no_reverse").predict(heading((3, 7), E, 1, 6))
    assert predicted[W, 1, 5] == 1.0
    # The split over all 7 keeps the reverse's share: (1 - P_c) / 7 back west in open space.
    open_space = make_filter(np.ones((7, 7), dtype=bool)).predict(heading((7, 7), E, 3, 3))
    assert open_space[W, 3, 2] == pytest.approx((1 - PC) / 7, rel=1e-13)


def test_the_split_comes_from_the_config() -> None:
    config = make_config("fig9", belief={"turn_split": "no_reverse"})
    assert BeliefFilter.from_config(config, build_city(config)).turn_split == "no_reverse"
    assert BeliefFilter.from_config(make_config("fig9"), build_city(config)).turn_split == "all"
    with pytest.raises(ValueError, match="turn_split='back'"):
        make_filter(np.ones((3, 3), dtype=bool), turn_split="back")
    with pytest.raises(ValueError, match=r"belief\.turn_split"):
        make_config("fig9", belief={"turn_split": "back"})


def test_miss_scales_the_seen_cells_by_one_minus_pd() -> None:
    free = np.ones((7, 7), dtype=bool)
    filt = make_filter(free)
    likelihood = np.ones((7, 7))
    likelihood[:3, :3] = 1.0 - 0.8
    posterior, recovered = filt.update(filt.uniform(), likelihood)
    assert recovered is False
    norm = 8 * (9 * 0.2 + 40 * 1.0)
    np.testing.assert_allclose(posterior[:, :3, :3], 0.2 / norm, rtol=1e-13)
    np.testing.assert_allclose(posterior[:, 3:, :], 1.0 / norm, rtol=1e-13)
    np.testing.assert_allclose(posterior[:, :3, 3:], 1.0 / norm, rtol=1e-13)


def test_miss_on_the_paper_map_matches_the_hand_normalization(paper_map) -> None:
    filt, _ = paper_map
    predicted = filt.predict(filt.prior(), steps=3)
    rows, cols = np.mgrid[0:49, 0:49]
    pd = np.exp(-((rows - 25) ** 2 + (cols - 24) ** 2) / (2 * 20.0))
    seen = pd > 0.05
    likelihood = np.where(seen, 1.0 - pd, 1.0)
    expected = predicted.copy()
    expected[:, seen] *= 1.0 - pd[seen]
    expected = floored(expected, filt.floor, filt.free)
    posterior, recovered = filt.update(predicted, likelihood)
    assert not recovered
    np.testing.assert_allclose(posterior, expected, rtol=1e-12, atol=1e-24)


def test_all_zero_likelihood_recovers_to_the_predicted_belief(paper_map) -> None:
    filt, free = paper_map
    predicted = filt.predict(filt.prior(), steps=2)
    fallback = floored(predicted, filt.floor, free)
    posterior, recovered = filt.update(predicted, np.zeros(free.shape))
    assert recovered is True
    np.testing.assert_allclose(posterior, fallback, rtol=1e-12)
    # Ruled out exactly where the mass is, allowed elsewhere: the same model mismatch. The
    # floor keeps mass on every free cell, so only building cells hold none.
    away = (filt.marginal(predicted) == 0).astype(float)
    assert (away == ~free).all()
    posterior, recovered = filt.update(predicted, away)
    assert recovered is True
    np.testing.assert_allclose(posterior, fallback, rtol=1e-12)
    # An infinite likelihood is a mismatch too; a NaN one is a caller's bug and is refused.
    posterior, recovered = filt.update(predicted, np.full(free.shape, np.inf))
    assert recovered is True
    np.testing.assert_allclose(posterior, fallback, rtol=1e-12)
    with pytest.raises(ValueError, match="negative or NaN"):
        filt.update(predicted, np.full(free.shape, np.nan))


def test_predict_update_equals_update_of_predict(paper_map) -> None:
    filt, free = paper_map
    rng = np.random.default_rng(8)
    for belief in (random_belief(rng, free), filt.predict(filt.prior(), steps=4)):
        likelihood = np.where(rng.random(free.shape) < 0.3, 0.1, 1.0)
        posterior, marginal, recovered = filt.predict_update(belief, likelihood)
        predicted = filt.predict(belief)
        want, want_recovered = filt.update(predicted, likelihood)
        assert recovered is want_recovered is False
        # The floor applies once here and twice there (lifting entries to it and rescaling the
        # rest by 1 / (1 + added), added <= 8 x free cells x floor): they differ by about that.
        lift = 8 * free.sum() * filt.floor
        np.testing.assert_allclose(posterior, want, rtol=2 * lift, atol=2 * filt.floor)
        np.testing.assert_allclose(marginal, filt.marginal(predicted), rtol=2 * lift, atol=8 * filt.floor)
        assert posterior.sum() == pytest.approx(1.0, abs=1e-12)
    # A likelihood that rules the predicted mass out falls back like update.
    predicted = filt.predict(belief)
    away = (filt.marginal(predicted) == 0).astype(float)
    posterior, marginal, recovered = filt.predict_update(belief, away)
    assert recovered is True
    np.testing.assert_allclose(posterior, floored(predicted, filt.floor, free), rtol=1e-12)
    np.testing.assert_allclose(marginal, filt.marginal(predicted), rtol=1e-14)
    for bad in (-np.ones(free.shape), np.full(free.shape, np.nan)):
        with pytest.raises(ValueError, match="negative or NaN"):
            filt.predict_update(belief, bad)
    with pytest.raises(ValueError, match="likelihood has shape"):
        filt.predict_update(belief, np.ones((3, 3)))
    with pytest.raises(ValueError, match="no positive finite mass"):
        filt.predict_update(np.zeros(filt.shape), np.ones(free.shape))


@pytest.mark.parametrize("moves_per_step", [0.5, 1.0, 2.0, 2.4, 3.0, 3.4])
def test_predict_and_predict_update_match_the_reference_for_any_move_count(moves_per_step: float) -> None:
    # Whole reference moves, then (1 - f) b + f T(b) for the fraction f; floor 0 so nothing is
    # dropped. Steps 1-3 on a batch of two exercise the scratch planes' rotation.
    rng = np.random.default_rng(int(moves_per_step * 10))
    free = rng.random((11, 13)) < 0.75
    filt = make_filter(free, moves_per_step=moves_per_step, floor=0.0)
    whole, fraction = int(moves_per_step), moves_per_step - int(moves_per_step)

    def reference(belief: np.ndarray) -> np.ndarray:
        for _ in range(whole):
            belief = reference_substep(free, belief, PC)
        if fraction > 0:
            belief = (1 - fraction) * belief + fraction * reference_substep(free, belief, PC)
        return belief / belief.sum()

    batch = random_belief(rng, free, (2,))
    for steps in (1, 2, 3):
        want = batch.copy()
        for _ in range(steps):
            want = np.stack([reference(item) for item in want])
        np.testing.assert_allclose(filt.predict(batch, steps), want, rtol=1e-11, atol=1e-16)
    likelihood = np.where(rng.random(free.shape) < 0.4, 0.2, 1.0)
    posterior, marginal, recovered = filt.predict_update(batch[0], likelihood)
    expected = reference(batch[0]) * likelihood
    assert recovered is False
    np.testing.assert_allclose(posterior, expected / expected.sum(), rtol=1e-11, atol=1e-16)
    np.testing.assert_allclose(marginal, reference(batch[0]).sum(axis=0), rtol=1e-11, atol=1e-16)


def test_a_vanishing_move_count_keeps_the_belief() -> None:
    free = np.ones((5, 5), dtype=bool)
    filt = make_filter(free, moves_per_step=1e-13)
    belief = random_belief(np.random.default_rng(0), free)
    np.testing.assert_allclose(filt.predict(belief), belief, rtol=1e-14)
    posterior, marginal, _ = filt.predict_update(belief, np.ones((5, 5)))
    np.testing.assert_allclose(posterior, belief, rtol=1e-14)
    np.testing.assert_allclose(marginal, belief.sum(axis=0), rtol=1e-14)


def test_predict_update_refuses_beliefs_without_mass_on_free_cells(paper_map) -> None:
    filt, free = paper_map
    on_buildings = np.zeros(filt.shape)
    on_buildings[:, ~free] = 1.0 / (8 * (~free).sum())
    for belief in (on_buildings, np.full(filt.shape, np.nan)):
        with pytest.raises(ValueError, match="no positive finite mass"):
            filt.predict_update(belief, np.ones(free.shape))


def test_recovery_from_an_empty_belief_is_uniform_over_free_cells(paper_map) -> None:
    filt, free = paper_map
    posterior, recovered = filt.update(np.zeros(filt.shape), np.zeros(free.shape))
    assert recovered is True
    n_free = 2401 - 36 * 25
    np.testing.assert_allclose(posterior[:, free], 1.0 / (8 * n_free), rtol=1e-14)
    assert (posterior[:, ~free] == 0).all()


def test_bad_likelihoods_and_beliefs_are_rejected(paper_map) -> None:
    filt, free = paper_map
    belief = filt.uniform()
    with pytest.raises(ValueError, match="negative"):
        filt.update(belief, -np.ones(free.shape))
    with pytest.raises(ValueError, match="likelihood has shape"):
        filt.update(belief, np.ones((3, 3)))
    with pytest.raises(ValueError, match="no positive finite mass"):
        filt.predict(np.zeros(filt.shape))
    with pytest.raises(ValueError, match="float64 C-contiguous"):
        filt.predict(belief.astype(np.float32))
    with pytest.raises(ValueError, match="overlap"):
        filt.predict(belief, out=belief)


def test_priors(paper_map) -> None:
    filt, free = paper_map
    prior = filt.prior()
    uniform = filt.uniform()
    # fig6: a point prior at the origin, the centre cell of the 49 x 49 grid, with 1 % of the
    # mass spread uniformly over the 1501 free cells: full support.
    n_free = 2401 - 36 * 25
    np.testing.assert_allclose(prior[:, 24, 24], 0.99 / 8 + 0.01 / (8 * n_free), rtol=1e-13)
    np.testing.assert_allclose(prior[:, 0, 0], 0.01 / (8 * n_free), rtol=1e-13)
    assert prior.sum() == pytest.approx(1.0, abs=1e-14)
    assert (prior[:, free] > 0).all() and (prior[:, ~free] == 0).all()
    # Each call gives a fresh array: changing one leaves the next prior with the same numbers.
    prior[:] = 0.0
    again = filt.prior()
    np.testing.assert_allclose(again[:, 24, 24], 0.99 / 8 + 0.01 / (8 * n_free), rtol=1e-13)
    np.testing.assert_allclose(again[:, 0, 0], 0.01 / (8 * n_free), rtol=1e-13)
    assert again.sum() == pytest.approx(1.0, abs=1e-14) and (again[:, ~free] == 0).all()
    assert uniform.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.unique(uniform[:, free]).size == 1 and (uniform[:, ~free] == 0).all()
    with pytest.raises(ValueError, match="building cell"):
        filt.point(27, 27)
    with pytest.raises(ValueError, match="outside"):
        filt.point(49, 0)
    config = make_config("fig6", belief={"prior_point": ((20.0, 20.0),)})
    with pytest.raises(ValueError, match="building cell"):
        BeliefFilter.from_config(config, build_city(config))
    default = BeliefFilter.from_config(make_config(None), build_city(make_config(None)))
    np.testing.assert_array_equal(default.prior(), default.uniform())


def test_from_config_takes_the_derived_moves_per_step(paper_map) -> None:
    filt, free = paper_map
    assert filt.moves_per_step == pytest.approx(2.4) and filt.p_continue == 0.9 and filt.floor == 1e-12
    belief = random_belief(np.random.default_rng(2), free)
    one_move = BeliefFilter(admissible_of(free), 0.9, 1, 0.0, free=free)
    two = one_move.predict(belief, 2)
    # 2.4 moves: two whole sub-steps, then 0.4 of the mass takes a third move; then the floor.
    expected = floored(0.6 * two + 0.4 * one_move.predict(two), 1e-12, free)
    np.testing.assert_allclose(filt.predict(belief), expected, rtol=1e-12, atol=1e-300)


def test_fractional_moves_give_the_target_speed_on_average() -> None:
    # A straight corridor with P_c = 1: the mass moves east only, 2 cells then 0.4 of it a third.
    free = np.zeros((3, 12), dtype=bool)
    free[1] = True
    filt = make_filter(free, p_continue=1.0, moves_per_step=2.4)
    predicted = filt.predict(heading((3, 12), E, 1, 0))
    assert predicted[E, 1, 2] == pytest.approx(0.6, abs=1e-12)
    assert predicted[E, 1, 3] == pytest.approx(0.4, abs=1e-12)
    assert predicted.sum() == pytest.approx(1.0, abs=1e-12)
    mean_col = float((filt.marginal(filt.predict(heading((3, 12), E, 1, 0), 3))[1] * np.arange(12)).sum())
    assert mean_col == pytest.approx(3 * 2.4, abs=1e-9)


def test_floor_lifts_tiny_mass_and_renormalizes() -> None:
    free = np.ones((7, 7), dtype=bool)
    filt = make_filter(free, floor=1e-12)
    likelihood = np.ones((7, 7))
    likelihood[:, :3] = 1e-3
    belief = filt.uniform()
    for _ in range(3):
        belief, _ = filt.update(belief, likelihood)
    # West cells hold 1e-9 relative weight: above the floor, untouched.
    np.testing.assert_allclose(belief[:, :, :3], 1e-9 / (8 * (21e-9 + 28)), rtol=1e-12)
    belief, _ = filt.update(belief, likelihood)
    # Now 1e-12 / 224 < floor: the 168 west entries are lifted to 1e-12, then all is rescaled
    # by 1 / (1 + added), added = 168 (1e-12 - 1e-12 / (8 (21e-12 + 28))).
    west = 1e-12 / (8 * (21e-12 + 28))
    east = 1.0 / (8 * (21e-12 + 28))
    added = 168 * (1e-12 - west)
    np.testing.assert_allclose(belief[:, :, :3], 1e-12 / (1 + added), rtol=1e-12)
    np.testing.assert_allclose(belief[:, :, 3:], east / (1 + added), rtol=1e-12)
    assert belief.sum() == pytest.approx(1.0, abs=1e-14)


def test_a_floor_no_belief_can_keep_is_refused() -> None:
    free = np.ones((25, 25), dtype=bool)
    with pytest.raises(ValueError, match=r"floor=0.001 must be below 1 / \(8 x 625 free cells\)"):
        make_filter(free, floor=1e-3)


def test_a_floor_near_every_entry_lifts_and_never_zeroes() -> None:
    # Every entry of the uniform belief (2e-4) lies just above the floor, so a likelihood that
    # halves part of the map puts thousands of entries below it at once: each is lifted, none
    # is zeroed, whatever order the compiler sums in.
    free = np.ones((25, 25), dtype=bool)
    floor = 0.9 / (8 * 625)
    filt = make_filter(free, floor=floor)
    likelihood = np.where(np.arange(625).reshape(25, 25) % 3 == 0, 0.5, 1.0)
    posterior, recovered = filt.update(filt.uniform(), likelihood)
    assert recovered is False
    np.testing.assert_allclose(posterior, floored(filt.uniform() * likelihood, floor, free), rtol=1e-12)
    assert posterior.min() > 0.0
    predicted = filt.predict(posterior)
    assert predicted.min() > 0.0
    np.testing.assert_allclose(predicted.sum(), 1.0, rtol=1e-13)


def test_every_free_entry_keeps_the_floor_after_many_tiny_updates(paper_map) -> None:
    filt, free = paper_map
    unfloored = BeliefFilter(admissible_of(free), 0.9, 1, 0.0, free=free)
    unfloored_step = BeliefFilter(admissible_of(free), 0.9, 2.4, 0.0, free=free)
    rng = np.random.default_rng(3)
    belief = filt.prior()
    raw = belief.copy()
    emulated = belief.copy()
    saw_tiny = False
    for _ in range(15):
        likelihood = np.where(rng.random(free.shape) < 0.5, 1e-6, 1.0)
        belief, _ = filt.update(filt.predict(belief), likelihood)
        raw, _ = unfloored_step.update(unfloored_step.predict(raw), likelihood)
        # The floor applies once per env step: after the 2.4 moves, not between them.
        two = unfloored.predict(unfloored.predict(emulated))
        emulated = floored(0.6 * two + 0.4 * unfloored.predict(two), filt.floor, free)
        emulated = floored(unfloored.update(emulated, likelihood)[0], filt.floor, free)
        saw_tiny |= bool(((raw > 0) & (raw < filt.floor)).any())
        # Lifted entries end at floor / (1 + added), added <= 8 x 1501 x floor.
        assert belief[:, free].min() >= filt.floor * (1 - 1e-6)
        assert (belief[:, ~free] == 0).all()
        assert belief.sum() == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(belief, emulated, rtol=1e-9, atol=1e-24)
    assert saw_tiny


def test_batched_predict_and_update_equal_single_ones(paper_map) -> None:
    filt, free = paper_map
    rng = np.random.default_rng(4)
    batch = random_belief(rng, free, (3,))
    predicted = filt.predict(batch)
    for b in range(3):
        np.testing.assert_allclose(predicted[b], filt.predict(batch[b]), rtol=1e-15, atol=1e-18)
    likelihoods = rng.random((3, *free.shape))
    likelihoods[1] = 0.0
    posterior, recovered = filt.update(predicted, likelihoods)
    assert recovered.tolist() == [False, True, False]
    for b in range(3):
        single, flag = filt.update(predicted[b], likelihoods[b])
        assert flag == recovered[b]
        np.testing.assert_allclose(posterior[b], single, rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(filt.marginal(predicted), predicted.sum(axis=1), rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(filt.marginal(predicted[1]), predicted[1].sum(axis=0), rtol=1e-14, atol=1e-18)
    shared, _ = filt.update(predicted, likelihoods[0])
    np.testing.assert_allclose(
        shared[2], filt.update(predicted[2], likelihoods[0])[0], rtol=1e-15, atol=1e-18
    )


def test_predict_many_equals_repeated_predict(paper_map) -> None:
    filt, free = paper_map
    belief = filt.prior()
    stack = filt.predict_many(belief, 5)
    assert stack.shape == (6, *filt.shape)
    np.testing.assert_array_equal(stack[0], belief)
    current = belief
    for k in range(1, 6):
        current = filt.predict(current)
        np.testing.assert_allclose(stack[k], current, rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(filt.predict(belief, steps=5), current, rtol=1e-15, atol=1e-18)
    batch = random_belief(np.random.default_rng(5), free, (2,))
    many = filt.predict_many(batch, 2)
    assert many.shape == (3, 2, *filt.shape)
    np.testing.assert_allclose(many[2, 1], filt.predict(batch[1], steps=2), rtol=1e-15, atol=1e-18)


def test_update_in_place_and_into_out(paper_map) -> None:
    filt, free = paper_map
    predicted = filt.predict(filt.prior())
    likelihood = np.random.default_rng(6).random(free.shape)
    expected, _ = filt.update(predicted, likelihood)
    out = np.empty_like(predicted)
    result, _ = filt.update(predicted, likelihood, out=out)
    assert result is out
    np.testing.assert_array_equal(out, expected)
    inplace = predicted.copy()
    filt.update(inplace, likelihood, out=inplace)
    np.testing.assert_array_equal(inplace, expected)


OPS = st.lists(st.tuples(st.sampled_from(["predict", "update", "zero", "sparse"]), st.integers(0, 2**32 - 1)))


def check_invariants(filt: BeliefFilter, free: np.ndarray, belief: np.ndarray) -> None:
    assert belief.dtype == filt.dtype and not np.isnan(belief).any()
    assert belief.min() >= 0.0
    # float32 beliefs (test_belief_precision.py) round to about 6e-8 per operation.
    assert abs(belief.sum(dtype=np.float64) - 1.0) < (1e-9 if belief.dtype == np.float64 else 1e-5)
    assert (belief[:, ~free] == 0).all()
    # Full support: every free entry keeps about the floor (lifted entries end at
    # floor / (1 + added), added <= 8 x free cells x floor).
    assert belief[:, free].min() >= filt.floor * (1 - 1e-6)


def run_ops(filt: BeliefFilter, free: np.ndarray, belief: np.ndarray, ops: list[tuple[str, int]]) -> None:
    for op, seed in ops:
        rng = np.random.default_rng(seed)
        if op == "predict":
            belief = filt.predict(belief, steps=int(rng.integers(1, 3)))
        else:
            likelihood = rng.random(free.shape)
            if op == "zero":
                likelihood[:] = 0.0
            elif op == "sparse":
                likelihood *= rng.random(free.shape) < 0.02
            ruled_out = not np.sum(likelihood * filt.marginal(belief)) > 0
            belief, recovered = filt.update(belief, likelihood)
            assert recovered == ruled_out
        check_invariants(filt, free, belief)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), ops=OPS)
def test_random_sequences_on_small_maps_keep_a_distribution(seed: int, ops: list[tuple[str, int]]) -> None:
    rng = np.random.default_rng(seed)
    free = rng.random((7, 7)) < 0.75
    free[3, 3] = True
    filt = make_filter(
        free,
        p_continue=float(rng.uniform(0.5, 1.0)),
        moves_per_step=float(rng.choice([1.0, 2.0, 2.4])),
        floor=1e-12,
    )
    run_ops(filt, free, filt.uniform() if seed % 2 else filt.point(3, 3), ops)


@settings(max_examples=25, deadline=None)
@given(ops=OPS)
def test_random_sequences_on_the_paper_map_keep_a_distribution(paper_map, ops: list[tuple[str, int]]) -> None:
    filt, free = paper_map
    run_ops(filt, free, filt.prior(), ops)


def test_recovery_rules(paper_map) -> None:
    filt, free = paper_map
    config = make_config("fig6", belief={"recovery": "uniform"})
    to_uniform = BeliefFilter.from_config(config, build_city(config))
    predicted = filt.predict(filt.prior())
    posterior, recovered = to_uniform.update(predicted, np.zeros(free.shape))
    assert recovered is True
    np.testing.assert_array_equal(posterior, to_uniform.uniform())
    posterior, _, recovered = to_uniform.predict_update(filt.prior(), np.zeros(free.shape))
    assert recovered is True
    np.testing.assert_array_equal(posterior, to_uniform.uniform())
    # A likelihood that keeps some mass is an ordinary update under every rule.
    likelihood = np.where(free, 0.5, 0.0)
    np.testing.assert_array_equal(
        to_uniform.update(predicted, likelihood)[0], filt.update(predicted, likelihood)[0]
    )
    config = make_config("fig6", belief={"recovery": "error"})
    strict = BeliefFilter.from_config(config, build_city(config))
    with pytest.raises(BeliefRecoveryError, match="rules out every free cell"):
        strict.update(predicted, np.zeros(free.shape))
    with pytest.raises(BeliefRecoveryError):
        strict.predict_update(filt.prior(), np.zeros(free.shape))
    with pytest.raises(ValueError, match="recovery='lost' must be one of"):
        BeliefFilter(admissible_of(free), recovery="lost")
    with pytest.raises(ConfigError, match=r"belief\.recovery"):
        make_config("fig6", belief={"recovery": "lost"})
