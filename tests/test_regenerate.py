"""Regenerate after any sequence of drags equals a fresh generate (issue 9, item 4), in the core.

Random seeded drag sequences on the development problem (tests/dev_problem.py:
115_10's wrists and ankles at 7 keyframes, 115_02 as the reference, (d)'s
options): after every ``Generator.move_targets`` the keyframe poses equal a
fresh ``Generator`` on the same targets within 1 mm on every joint (real mm),
with the reference frames fixed and with them suggested (which follow the
targets). A failed edit changes nothing and does not poison the next one.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.errors import DataPoseError
from core.hierarchy import LIMBS
from core.pipeline import Generator, Options
from core.search import Settings, first_max, ranked, value_iteration
from core.targets import EFFECTORS

from . import dev_problem
from .dev_problem import TRUTH_FRAMES, UNIT

TOLERANCE_MM = 1.0
MAX_DRAG_M = 0.20


def options() -> Options:
    """(d) of scripts/evaluate.py: σ estimated, the absolute-posture term at 100 (the defaults)."""
    return Options(sigma="estimated", metres_per_unit=UNIT, settings=Settings(posture_weight=100.0))


@pytest.fixture(scope="module")
def dev(shared_data):
    return dev_problem.load(shared_data)


def joint_distance_mm(model, a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance (real mm) between the joints of keyframe poses ``a`` and ``b`` (T, D)."""
    _, pa = model.forward(a)
    _, pb = model.forward(b)
    return float(np.linalg.norm(pa - pb, axis=-1).max() * UNIT * 1000.0)


def fresh(dev, gen: Generator, given: list) -> Generator:
    """A Generator from scratch on ``gen``'s current targets and the user's reference frames."""
    keys = [replace(k, reference_frame=g) for k, g in zip(gen.keyframes, given, strict=True)]
    return Generator(dev.char, keys, dev.qref, options())


def drags(rng, gen: Generator, count: int):
    """``count`` random drags: (keyframe, effector, new position), 0–20 cm (real) from the current target;
    about one in three moves two targets at once (one regenerate for both)."""
    for _ in range(count):
        moves = []
        for _ in range(1 + (rng.random() < 0.3)):
            t, e = int(rng.integers(len(gen.keyframes))), EFFECTORS[int(rng.integers(len(EFFECTORS)))]
            d = rng.normal(size=3)
            d *= rng.uniform(0.0, MAX_DRAG_M) / np.linalg.norm(d) / UNIT
            moves.append((t, e, gen.keyframes[t].targets[e].position + d, None))
        yield moves


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "fixed"), [(0, True), (1, False)], ids=["fixed-frames", "suggested-frames"])
def test_every_regenerate_equals_a_fresh_generate(dev, seed, fixed):
    keys = dev.keys(with_reference=fixed)
    given = [k.reference_frame for k in keys]
    gen = Generator(dev.char, keys, dev.qref, options())
    gen.run()
    rng = np.random.default_rng(seed)
    worst = 0.0
    for i, moves in enumerate(drags(rng, gen, 8)):
        result = gen.move_targets(moves)
        f = fresh(dev, gen, given)
        expected = f.run()
        assert [k.reference_frame for k in gen.keyframes] == [k.reference_frame for k in f.keyframes]
        mm = joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q)
        worst = max(worst, mm)
        assert mm <= TOLERANCE_MM, (i, moves, mm)
        np.testing.assert_array_equal(gen.solution.upper, f.solution.upper)  # the same postures chosen
        for part, choice in gen.solution.limbs.items():
            np.testing.assert_array_equal(choice, f.solution.limbs[part], err_msg=part)
    print(f"worst joint distance from a fresh generate: {worst:.4f} mm")


def test_a_failed_edit_changes_nothing_and_does_not_poison_the_next(dev):
    """A move list with a bad entry is refused before any target changes; the next edit still equals a
    fresh generate."""
    keys = dev.keys()
    given = [k.reference_frame for k in keys]
    gen = Generator(dev.char, keys, dev.qref, options())
    gen.run()
    before = [dict(k.targets) for k in gen.keyframes]
    good = (2, "left_hand", gen.keyframes[2].targets["left_hand"].position + [0.0, 1.0, 0.0], None)
    with pytest.raises(DataPoseError, match="left_elbow"):
        gen.move_targets([good, (3, "left_elbow", np.zeros(3), None)])
    with pytest.raises(DataPoseError, match="out of range"):
        gen.move_targets([good, (7, "left_hand", np.zeros(3), None)])
    assert [dict(k.targets) for k in gen.keyframes] == before
    result = gen.move_targets([good])
    expected = fresh(dev, gen, given).run()
    assert joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q) <= TOLERANCE_MM


def test_the_search_sees_an_edit_it_was_not_told_of(dev):
    """``Search.update`` compares every keyframe's targets with its own: an edit left out of ``moved``
    is rebuilt all the same."""
    keys = dev.keys()
    given = [k.reference_frame for k in keys]
    gen = Generator(dev.char, keys, dev.qref, options())
    gen.run()
    t, e = 4, "right_hand"
    gen.keyframes[t] = replace(gen.keyframes[t], targets={**gen.keyframes[t].targets,
                                                          e: replace(gen.keyframes[t].targets[e],
                                                                     position=gen.keyframes[t].targets[e].position
                                                                     + [0.0, 0.0, 2.0])})
    s = gen.search
    s.update(gen.keyframes, s.mu, s.sigma, s.reference, moved=set())
    result = gen.run()
    expected = fresh(dev, gen, given).run()
    assert joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q) <= TOLERANCE_MM


def test_ties_go_to_the_first_whatever_the_rounding():
    """Values equal up to rounding noise are a tie, won by the first index, in every chooser."""
    noise = 1e-13
    assert first_max(np.array([1.0, 3.0, 3.0 + noise, 2.0])) == 1
    assert first_max(np.array([1.0, 3.0 + noise, 3.0, 2.0])) == 1
    assert first_max(np.array([1.0, 3.0, 3.1])) == 2  # a real difference still wins
    assert ranked(np.array([2.0, 5.0 + noise, 5.0, 2.0 - noise]), 4) == [1, 2, 0, 3]
    nodes = [np.zeros(3), np.array([1.0, 1.0 + noise, 0.0])]
    edges = [np.zeros((3, 3))]
    for jitter in (0.0, noise, -noise):
        path, _ = value_iteration([nodes[0] + [0.0, jitter, 0.0], nodes[1]], edges)
        assert path.tolist() == [0, 0]


def test_preview_meets_the_dragged_target_and_changes_nothing_else(dev):
    """``Generator.preview`` (live mode, during a drag): the moved keyframe polished onto its new
    target within 1 mm, every other keyframe as it was, the generator's own targets unchanged, so the
    ``move_targets`` that follows is still the fresh generate."""
    gen = Generator(dev.char, dev.keys(), dev.qref, options())
    before = gen.run()
    t = 3
    target = gen.keyframes[t].targets["right_hand"].position + np.array([0.05, 0.08, -0.03]) / UNIT
    shown = gen.preview([(t, "right_hand", target, None)])
    _, pos = dev.char.forward(shown.keyframe_q[[t]])
    assert np.linalg.norm(pos[0, dev.char.joint["right_hand"]] - target) * UNIT < 1e-3
    assert shown.report["keyframes"][t]["effector_error_mm"]["right_hand"] < 1.0
    others = [s for s in range(len(gen.keyframes)) if s != t]
    np.testing.assert_array_equal(shown.keyframe_q[others], before.keyframe_q[others])
    assert not np.array_equal(gen.keyframes[t].targets["right_hand"].position, target)
    moved = gen.move_targets([(t, "right_hand", target, None)])
    scratch = Generator(dev.char, [replace(k) for k in gen.keyframes], dev.qref, options()).run()
    assert joint_distance_mm(dev.char, moved.keyframe_q, scratch.keyframe_q) <= TOLERANCE_MM
    with pytest.raises(DataPoseError, match="unknown effector"):
        gen.preview([(t, "nose", target, None)])


def test_a_live_drag_out_of_reach_takes_the_quick_closest_reach(dev, monkeypatch):
    """A target dragged out of reach in a live preview: the closest reach's first solve from the chosen
    pose only (its later solves and second start had tripled the preview: 330-540 -> 765-1450 ms);
    ``settle=True`` (the add-on's rig-following bakes) and ``move_targets`` run them, and the reach they
    name is the same within the slack (1 mm)."""
    import core.refine

    gen = Generator(dev.char, dev.keys(), dev.qref, options())
    gen.run()
    t = 3
    far = gen.keyframes[t].targets["right_hand"].position + np.array([0.0, 0.0, 2.0]) / UNIT
    calls = []
    solver = core.refine.minimize
    monkeypatch.setattr(core.refine, "minimize", lambda *a, **k: calls.append(1) or solver(*a, **k))
    quick = gen.preview([(t, "right_hand", far, None)])
    n_quick, calls[:] = len(calls), []
    settled = gen.preview([(t, "right_hand", far, None)], settle=True)
    assert 0 < n_quick < len(calls), (n_quick, len(calls))
    reach = [r.report["keyframes"][t]["out_of_reach_mm"] for r in (quick, settled)]
    assert list(reach[0]) == list(reach[1]) == ["right_hand"], reach
    assert abs(reach[0]["right_hand"] - reach[1]["right_hand"]) <= 1.0 + 1e-6, reach


def test_a_changed_suggested_frame_rebuilds_only_what_it_touches(dev):
    """A drag that changes a suggested reference frame rebuilds the tables beside the moved and the
    re-suggested keyframes only (σ is normalised per pair, ``reward.estimate_sigma``): the others are
    kept as they were, and the result equals a fresh generate."""
    keys = dev.keys(with_reference=False)
    gen = Generator(dev.char, keys, dev.qref, options())
    gen.run()
    T = len(keys)
    for dz in (0.1, 0.2, 0.3, -0.1, -0.2, -0.3):  # metres, up then down, until keyframe 1's frame changes
        frames = [k.reference_frame for k in gen.keyframes]
        tables = list(gen.search._tables)
        target = gen.keyframes[1].targets["right_hand"].position + np.array([0.0, dz / UNIT, 0.0])
        result = gen.move_targets([(1, "right_hand", target, None)])
        changed = {t for t in range(T) if gen.keyframes[t].reference_frame != frames[t]}
        if changed:
            break
    assert changed, "no drag changed a suggested reference frame"
    touched = {pair for t in changed | {1} for pair in range(t - 2, t + 2) if 0 <= pair < T - 1}
    kept = [pair for pair in range(T - 1) if gen.search._tables[pair] is tables[pair]]
    assert kept and set(kept) == set(range(T - 1)) - touched, (changed, kept)
    expected = fresh(dev, gen, [None] * T).run()
    assert joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q) <= TOLERANCE_MM



def test_a_table_beside_a_drag_computes_only_the_new_rows_pairs_and_equals_one_built_whole(dev):
    """After a drag at t, the tables t-2..t-1 and t+1..t+2 keep the pairs of the neighbours' unchanged
    postures (``Search._limb_pair``) and compute the rest: every number equals the table built whole
    from the same candidates, bit for bit, and fewer pairs are computed than rebuilding the four
    tables whole does."""
    gen = Generator(dev.char, dev.keys(), dev.qref, options())
    gen.run()
    t, search = 3, gen.search
    before = search.pairs_built
    target = gen.keyframes[t].targets["right_hand"].position + np.array([0.0, 0.05 / UNIT, 0.0])
    gen.move_targets([(t, "right_hand", target, None)])
    computed = search.pairs_built - before
    built = [search.table(pair) for pair in range(len(gen.keyframes) - 1)]
    search._pairs.clear()  # the same candidates, every table built whole
    search._tables = [None] * len(search._tables)
    whole = search.pairs_built
    for pair, (_, _, limbs) in enumerate(built):
        for part, parts in limbs.items():
            for got, expected in zip(parts, search.table(pair)[2][part], strict=True):
                np.testing.assert_array_equal(got, expected, err_msg=f"table {pair}, {part}")
    sizes = [len(search.candidates(s).q) for s in range(len(gen.keyframes))]
    inner = sum(sizes[p] * sizes[p + 1] for p in (t - 1, t)) * len(LIMBS)  # beside t: every pair is new
    outer = sum(sizes[p] * sizes[p + 1] for p in (t - 2, t + 1)) * len(LIMBS)
    assert search.pairs_built - whole == sum(sizes[p] * sizes[p + 1] for p in range(len(sizes) - 1)) * len(LIMBS)
    assert inner < computed < inner + outer


@pytest.mark.parametrize("mu", ["estimated", "zero"])
def test_a_regenerate_follows_a_borrowed_heading(dev, mu):
    """Keyframes with one target borrow the nearest keyframe's heading (``Search._borrowed_yaws``): a drag
    that turns the lender, adds a second target to a borrower or moves a lone target equals a fresh
    generate, so the borrowers are rebuilt when what they borrow changes."""
    sets = [EFFECTORS, ("left_hand",), ("left_hand",), ("right_foot",), ("left_hand",), ("left_hand",), EFFECTORS]
    keys = [replace(k, targets={e: k.targets[e] for e in s}) for k, s in zip(dev.keys(), sets, strict=True)]
    qref = dev.qref if mu == "estimated" else None
    opts = replace(options(), mu=mu)
    gen = Generator(dev.char, keys, qref, opts)
    gen.run()
    feet = gen.keyframes[0].targets
    mid = (feet["left_foot"].position + feet["right_foot"].position) / 2
    quarter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    moves = [[(0, e, mid + quarter @ (feet[e].position - mid), None) for e in ("left_foot", "right_foot")],
             [(3, "left_foot", gen.keyframes[3].targets["right_foot"].position + [3.0, 0.0, 0.5], None)],
             [(4, "left_hand", gen.keyframes[4].targets["left_hand"].position + [1.0, 0.0, 1.0], None)]]
    for i, move in enumerate(moves):
        before = list(gen.search._borrowed_yaws())
        result = gen.move_targets(move)
        expected = Generator(dev.char, [replace(k) for k in gen.keyframes], qref, opts).run()
        assert joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q) <= TOLERANCE_MM, move
        # the lender turned and the borrower given a pair change what is borrowed; a lone target's move does not
        assert (gen.search._borrowed_yaws() != before) == (i < 2), (i, before, gen.search._borrowed_yaws())


def test_a_drag_that_moves_the_floor_of_a_keyframe_leaving_its_feet_free_equals_a_fresh_generate(dev):
    """Keyframes that target no foot stand on the floor the foot targets give (``hierarchy.floor_level``);
    a drag of the lowest foot targets moves it, and their candidates are rebuilt (``Search.set_keyframe``):
    the regenerate equals a fresh generate."""
    keys = [k if t in (0, len(TRUTH_FRAMES) - 1) else
            replace(k, targets={e: k.targets[e] for e in ("left_hand", "right_hand")})
            for t, k in enumerate(dev.keys())]
    given = [k.reference_frame for k in keys]
    gen = Generator(dev.char, keys, dev.qref, options())
    gen.run()
    up = np.array([0.0, 0.1 / UNIT, 0.0])  # both feet of a keyframe 10 cm up: its floor rises
    for moves in ([(0, "left_foot", up), (0, "right_foot", up)], [(6, "left_foot", up), (6, "right_foot", up)],
                  [(3, "left_hand", up)]):
        result = gen.move_targets([(t, e, gen.keyframes[t].targets[e].position + d, None) for t, e, d in moves])
        expected = fresh(dev, gen, given).run()
        assert joint_distance_mm(dev.char, result.keyframe_q, expected.keyframe_q) <= TOLERANCE_MM, moves
