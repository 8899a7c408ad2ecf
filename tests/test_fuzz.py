"""Issue 9's CLI fuzz, short and seeded: a few hundred mutated BVH, TARGETS.json, mapping and option
inputs (``scripts/fuzz.py``, which runs 10,000 and writes results/reliability.md) with no traceback, no
hang, no multi-line error and no silent wrong result."""

from __future__ import annotations

from .conftest import script_module


def test_seeded_fuzz_has_no_traceback_hang_or_multiline_error(shared_data):
    fuzz = script_module("fuzz")
    tallies = fuzz.fuzz(300, seed=20260915, timeout=60)
    for family, t in tallies.items():
        o = t.outcomes
        assert t.cases > 0 and o["ok"] + o["refused"] == t.cases, (family, dict(o), t.tracebacks, t.multiline,
                                                                    t.wrong)
        assert o["refused"] > 0, family  # the mutations do reach the checks
    assert sum(t.outcomes["ok"] for t in tallies.values()) > 0  # and some still succeed
