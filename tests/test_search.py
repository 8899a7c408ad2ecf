"""The keyframe search (core.search): chain solvers, re-learning, alternatives.

Small random chains check the solvers against brute force; the dev problem
(115_10 targets, 115_02 reference) checks the solvers, the re-learning
caches and the k-best alternatives on real candidate tables.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from core.pipeline import Generator, Options
from core.search import (
    Search,
    Settings,
    best_path_through,
    chain_values,
    chains_optimum,
    path_value,
    q_learning,
    value_iteration,
)
from core.targets import Target

from . import dev_problem
from .dev_problem import TRUTH_FRAMES

#: Q-learning on the dev problem (24 candidates x 7 keyframes), fraction of the DP optimum over seeds 0-4:
#: alpha 1, ε 0.5 -> 0.025: 4000 episodes (the default) 0.991-1.0, 20k and 50k 1.0 (0.5 s per 20k).
#: (with the earlier alpha 0.5, ε 0.3 -> 0: 50k 0.974-0.990, 100k 0.990-0.993, 150k 0.993-1.0)
DEV_EPISODES = 20_000
DEV_FRACTION = 0.999
#: small chains: 3000 episodes reach the optimum on all 25 chains x 10 seeds (alpha 1, ε 0.5)
SMALL_EPISODES = 3000


# --- small random chains ------------------------------------------------------------------

def random_chain(rng: np.random.Generator):
    T = int(rng.integers(2, 6))
    sizes = rng.integers(1, 6, T)
    nodes = [rng.normal(0.0, 1.0, n) for n in sizes]
    edges = [rng.normal(0.0, 2.0, (sizes[t], sizes[t + 1])) for t in range(T - 1)]
    return nodes, edges


CHAINS = [random_chain(np.random.default_rng(seed)) for seed in range(25)]


def brute_force(nodes, edges):
    """Every path and its return."""
    paths = list(itertools.product(*[range(len(n)) for n in nodes]))
    return paths, np.array([path_value(nodes, edges, p) for p in paths])


def test_random_chains_cover_the_intended_cases():
    T = {len(n) for n, _ in CHAINS}
    sizes = {len(x) for n, _ in CHAINS for x in n}
    assert T == {2, 3, 4, 5}
    assert sizes == {1, 2, 3, 4, 5}
    assert any(np.any(e < 0) for _, edges in CHAINS for e in edges)
    assert any(np.any(x < 0) for nodes, _ in CHAINS for x in nodes)


def test_path_value_sums_nodes_and_edges():
    nodes = [np.array([1.0, 2.0]), np.array([10.0, 20.0, 30.0])]
    edges = [np.array([[0.1, 0.2, 0.3], [0.4, 0.5, -0.6]])]
    assert path_value(nodes, edges, [1, 2]) == pytest.approx(2.0 + 30.0 - 0.6)
    assert path_value(nodes, edges, [0, 0]) == pytest.approx(1.0 + 10.0 + 0.1)


@pytest.mark.parametrize("i", range(len(CHAINS)))
def test_value_iteration_equals_brute_force(i):
    nodes, edges = CHAINS[i]
    _, values = brute_force(nodes, edges)
    path, value = value_iteration(nodes, edges)
    assert len(path) == len(nodes)
    assert all(0 <= u < len(n) for u, n in zip(path, nodes, strict=True))
    assert value == pytest.approx(values.max(), abs=1e-9)
    assert path_value(nodes, edges, path) == pytest.approx(value, abs=1e-9)


@pytest.mark.parametrize("i", range(len(CHAINS)))
def test_q_learning_reaches_the_value_iteration_optimum(i):
    nodes, edges = CHAINS[i]
    best, _ = value_iteration(nodes, edges)
    path = q_learning(nodes, edges, episodes=SMALL_EPISODES, seed=i)
    assert len(path) == len(nodes)
    assert path_value(nodes, edges, path) == pytest.approx(path_value(nodes, edges, best), abs=1e-9)


@pytest.mark.parametrize("i", range(len(CHAINS)))
def test_chain_values_give_the_best_return_through_each_posture(i):
    nodes, edges = CHAINS[i]
    paths, values = brute_force(nodes, edges)
    forward, backward = chain_values(nodes, edges)
    for t, n in enumerate(nodes):
        for u in range(len(n)):
            through = forward[t][u] + backward[t][u] - n[u]
            best = max(v for p, v in zip(paths, values, strict=True) if p[t] == u)
            assert through == pytest.approx(best, abs=1e-9), (t, u)
            path = best_path_through(edges, t, u, forward, backward)
            assert path[t] == u
            assert path_value(nodes, edges, path) == pytest.approx(best, abs=1e-9), (t, u)


# --- the dev problem ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dev(shared_data):
    problem = dev_problem.load(shared_data)
    char, qref, keys = problem.char, problem.qref, problem.keys()
    # the pipeline's own μ, σ and reference (cheap: the search is built lazily)
    gen = Generator(char, keys, qref, Options(metres_per_unit=0.056444))
    s = gen.search
    make = lambda keyframes=None, settings=None: Search(char, keyframes or list(s.keyframes), s.mu, s.sigma,
                                                         s.reference, settings or Settings())
    search = make()
    solution = search.solve()
    return {"char": char, "keys": list(s.keyframes), "make": make, "search": search, "solution": solution}


def test_dev_solution_is_bounded_by_the_upper_chain_optimum(dev):
    search, solution = dev["search"], dev["solution"]
    nodes, edges = search._last
    assert [len(n) for n in nodes] == [Settings().upper] * len(TRUTH_FRAMES)
    path, optimum = value_iteration(nodes, edges)
    # the upper edges score each transition's best swivel pair, the lower chains one swivel per keyframe:
    # the upper optimum bounds every completed sequence
    assert path_value(nodes, edges, solution.upper) <= optimum + 1e-9
    assert solution.value <= optimum + 1e-9
    # the solution is at least as good as completing the upper chain's own optimum
    assert solution.value >= search._complete(path, nodes).value - 1e-9
    assert solution.value > 0.95 * optimum
    assert solution.q.shape == (len(TRUTH_FRAMES), dev["char"].dof)
    assert solution.balance.shape == (len(TRUTH_FRAMES),)
    for part, choice in solution.limbs.items():
        assert choice.shape == (len(TRUTH_FRAMES),), part


def test_pruned_completions_find_the_best_of_all(dev):
    """``solve`` completes only the sequences whose upper-chain value could beat the best so far (a
    completion never scores above its chain); the best of every completion through each keyframe's
    top ``k_best`` is the same solution."""
    search, solution = dev["search"], dev["solution"]
    everything = [s for t in range(len(search.keyframes)) for s in search._through(t, Settings().k_best)]
    best = max(everything, key=lambda s: s.value)
    assert best.value <= solution.value + 1e-9 * abs(solution.value)
    np.testing.assert_array_equal(best.upper, solution.upper)
    nodes, edges = search._last
    for s in everything:  # the bound the pruning relies on
        assert s.value <= path_value(nodes, edges, s.upper) + 1e-9


@pytest.mark.parametrize("posture_weight", [0.0, 100.0])
def test_solution_value_is_the_sum_of_the_reward_terms(dev, posture_weight):
    """The search's tables and the poses it returns agree: every term recomputed from the poses
    with ``reward``'s functions adds up to ``Solution.value``, for the solution and its alternatives."""
    search = dev["make"](settings=Settings(posture_weight=posture_weight))
    solution = search.solve()
    for sol in [solution, *search.alternatives(2, 3)[1:]]:
        terms = search.terms(sol)
        assert set(terms) == {"balance", "torso", "posture", "reach", "left_arm", "right_arm", "left_leg",
                              "right_leg"}
        assert sum(terms.values()) == pytest.approx(sol.value, rel=1e-9, abs=1e-9)
        assert (terms["posture"] != 0.0) == (posture_weight > 0)
        assert terms["torso"] > 0 and min(terms[p] for p in ("left_arm", "right_arm", "left_leg", "right_leg")) > 0


def test_dev_q_learning_reaches_the_dp_optimum(dev):
    search = dev["make"](settings=Settings(solver="qlearning", qlearning_episodes=DEV_EPISODES))
    solution = search.solve()
    nodes, edges = search._last
    _, optimum = value_iteration(nodes, edges)
    # same candidates and tables as the DP search (per-keyframe seeds)
    dp_nodes, dp_edges = dev["search"]._last
    for a, b in zip(nodes + edges, dp_nodes + dp_edges, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    reached = path_value(nodes, edges, solution.upper)
    assert reached >= DEV_FRACTION * optimum, reached / optimum
    assert reached <= optimum + 1e-9


def moved_keyframes(keys, t=3, effector="right_hand", up=1.0):
    key = keys[t]
    targets = dict(key.targets)
    targets[effector] = Target(targets[effector].position + np.array([0.0, up, 0.0]))
    out = list(keys)
    out[t] = replace(key, targets=targets)
    return out


def test_relearning_equals_a_fresh_search(dev):
    search = dev["make"]()
    first = search.solve()
    np.testing.assert_allclose(first.q, dev["solution"].q, atol=1e-12)  # deterministic
    built = search.rebuilt
    assert built == len(TRUTH_FRAMES)
    moved = moved_keyframes(dev["keys"])
    search.set_keyframe(3, moved[3])
    again = search.solve()
    assert search.rebuilt == built + 3  # keyframe 3 and its neighbours (seeded from its solved seed)
    fresh = dev["make"](moved).solve()
    np.testing.assert_allclose(again.q, fresh.q, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(again.upper, fresh.upper)
    for part, choice in fresh.limbs.items():
        np.testing.assert_array_equal(again.limbs[part], choice, err_msg=part)
    assert again.value == pytest.approx(fresh.value, abs=1e-9)
    # and the edit did change keyframe 3 (the moved hand is met)
    assert not np.allclose(again.q[3], first.q[3])


def test_a_neighbour_builds_only_the_postures_a_drag_changed(dev):
    """After a drag at keyframe 3, keyframes 2 and 4 build only the postures sampled around 3's seed
    (their other seeds' postures are known), and every candidate set equals one built whole, to rounding:
    numpy's vectorised sines and roots round the last bit by where a row sits in the batch (1e-15), as
    two fresh builds in different memory already do; the polish starts from a 1e-9 grid
    (``refine.canonical``), and ``test_relearning_equals_a_fresh_search`` shows the same solution."""
    search = dev["make"]()
    search.solve()
    before, upper = search.rows_built, search.settings.upper
    moved = moved_keyframes(dev["keys"])
    search.set_keyframe(3, moved[3])
    search.solve()
    assert upper < search.rows_built - before < 2 * upper  # keyframe 3 whole, a third of 2 and of 4
    fresh = dev["make"](moved)
    fresh.solve()
    for t in range(len(moved)):
        a, b = search.candidates(t), fresh.candidates(t)
        np.testing.assert_array_equal(a.q, b.q)  # the sampled postures themselves: exact
        np.testing.assert_allclose(a.reach_excess, b.reach_excess, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.world_pos, b.world_pos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(search._balance[t], fresh._balance[t], rtol=0, atol=1e-12)
        for part in a.limb_values:
            np.testing.assert_allclose(a.limb_values[part], b.limb_values[part], rtol=0, atol=1e-12, err_msg=part)
            np.testing.assert_allclose(a.limb_error[part], b.limb_error[part], rtol=0, atol=1e-12, err_msg=part)


def test_a_changed_reference_pose_rebuilds_its_keyframe_as_a_fresh_search_would(dev):
    """Balance costs are scored against the support polygon of a set's first posture (its own solved
    seed), so a remembered posture is reused only while that seed is the same: after the reference
    pose of keyframe 3 changes (another suggested frame), every candidate set equals a fresh one."""
    search = dev["make"]()
    search.solve()
    reference = search.reference.copy()
    reference[3] = reference[2]  # keyframe 3's reference frame moved (its seed changes; targets do not)
    search.update(list(search.keyframes), search.mu, search.sigma, reference)
    again = search.solve()
    fresh = Search(dev["char"], list(search.keyframes), search.mu, search.sigma, reference, Settings())
    expected = fresh.solve()
    for t in range(len(search.keyframes)):
        np.testing.assert_allclose(search._balance[t], fresh._balance[t], rtol=0, atol=1e-9, err_msg=str(t))
    np.testing.assert_allclose(again.q, expected.q, rtol=0, atol=1e-9)


def test_a_rebuild_with_every_posture_known_builds_nothing(dev):
    search = dev["make"]()
    first = search.solve()
    before, rebuilt = search.rows_built, search.rebuilt
    search.set_keyframe(3, search.keyframes[3])  # the same targets: every posture is known
    again = search.solve()
    assert search.rows_built == before and search.rebuilt == rebuilt + 3  # sets 2-4 rebuilt from the memo
    np.testing.assert_array_equal(again.q, first.q)
    assert again.value == first.value


@pytest.mark.parametrize("k", [3, 6])
def test_alternatives_differ_at_the_keyframe_and_start_with_the_optimum(dev, k):
    search, solution = dev["search"], dev["solution"]
    for t in range(len(TRUTH_FRAMES)):
        alts = search.alternatives(t, k)
        assert len(alts) == k, t
        for a, b in itertools.combinations(alts, 2):
            assert a.upper[t] != b.upper[t], t
            assert not np.allclose(a.q[t], b.q[t]), t  # distinct postures, not only distinct indices
        np.testing.assert_array_equal(alts[0].upper, solution.upper)
        np.testing.assert_allclose(alts[0].q, solution.q, atol=1e-12)
        assert alts[0].value == pytest.approx(solution.value, abs=1e-9)
        values = [a.value for a in alts[1:]]
        assert all(x >= y - 1e-9 for x, y in itertools.pairwise(values)), (t, values)  # the rest best first
        # measured: at most 0.05 % above the solution (the upper chain ranks limbs optimistically)
        assert max(values) <= solution.value + 1e-3 * abs(solution.value), (t, values, solution.value)


def test_alternatives_default_to_k_best(dev):
    assert len(dev["search"].alternatives(2)) == Settings().k_best


def test_unknown_solver_is_named(dev):
    search = dev["make"](settings=Settings(solver="simulated-annealing", upper=2, swivels=1))
    with pytest.raises(ValueError, match="simulated-annealing"):
        search.solve()


@pytest.mark.parametrize("seed", range(6))
def test_chains_solved_together_are_each_solved_as_alone(seed):
    """``chains_optimum`` batches the limbs' chains (their sizes differ; -inf pads them): each path is
    ``value_iteration``'s for that chain alone, ties (integer edges, odd seeds) included."""
    rng = np.random.default_rng(seed)
    T, chains = int(rng.integers(2, 7)), []
    for _ in range(4):
        sizes = rng.integers(1, 5, T)
        chains.append([rng.integers(0, 3, (sizes[t], sizes[t + 1])).astype(float) if seed % 2
                       else rng.normal(size=(sizes[t], sizes[t + 1])) for t in range(T - 1)])
    for chain, path in zip(chains, chains_optimum(chains), strict=True):
        alone, _ = value_iteration([np.zeros(e.shape[0]) for e in chain] + [np.zeros(chain[-1].shape[1])], chain)
        assert path.tolist() == alone.tolist()
