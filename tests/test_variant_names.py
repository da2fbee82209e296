"""The variant-name grammar: count, round trips, hyphenated tokens, validity rules, error hints."""

import collections

import pytest

from rdrl_jax.variants import names as vn
from rdrl_jax.variants.names import Variant, all_variants, parse


def test_exactly_the_papers_119_variants():
    vs = all_variants()
    assert len(vs) == 119
    assert len({v.name for v in vs}) == 119
    assert vs[0].name == vn.SAC == "none-none-none-none"
    # by hand: source none 6*4-1 (resrl+bc) = 23; demos 3*(6*4-1-5 cheq) = 54; rollout 3*(5*4-1-5) = 42
    counts = collections.Counter(v.source for v in vs)
    assert counts == {"none": 23, "demos": 54, "rollout": 42}


def test_round_trip_and_hyphenated_tokens():
    for v in all_variants():
        assert parse(v.name) == v
    assert parse("rollout-prefill-auxbc-calql-ibrl") == Variant("rollout", True, True, "calql", "ibrl")
    assert parse("none-none-cql-rho-none") == Variant("none", False, False, "cql-rho", "none")
    assert parse("demos-prefill-bc-none") == Variant("demos", True, False, "bc", "none")
    assert parse("demos-auxbc-cql-h-resrl") == Variant("demos", False, True, "cql-h", "resrl")
    assert parse("  Demos-Prefill-BC-None ") == Variant("demos", True, False, "bc", "none")


def test_strategies():
    assert parse("none-none-none-none").strategies == frozenset()
    assert parse("demos-prefill-none-none").strategies == {"A"}
    assert parse("none-none-calql-none").strategies == {"B"}
    assert parse("none-none-none-cheq").strategies == {"C"}
    assert parse("rollout-auxbc-mcq-ibrl").strategies == {"A", "B", "C"}
    assert parse("demos-prefill-none-resrl").strategies == {"A", "C"}


@pytest.mark.parametrize(
    "name, why",
    [
        ("demos-none-bc-none", "if and only if"),
        ("none-prefill-bc-none", "if and only if"),
        ("rollout-prefill-none-none", "rollout"),
        ("none-none-bc-resrl", "resrl"),
        ("demos-auxbc-mcq-cheq", "cheq"),
        ("demos-prefil-bc-none", "unknown"),
        ("sac", "unknown"),
    ],
)
def test_invalid_names_raise_with_reason_and_hint(name, why):
    with pytest.raises(ValueError, match=why) as info:
        parse(name)
    if name != "sac":
        assert "nearest valid:" in str(info.value)
    if name == "demos-prefil-bc-none":
        assert "demos-prefill-bc-none" in str(info.value)


def test_rules_are_exactly_the_listed_ones():
    assert parse("none-none-mcq-cheq").valid  # cheq without a data source: any pretraining
    assert parse("demos-prefill-auxbc-none-cheq").valid
    assert parse("rollout-prefill-bc-ibrl").valid
    assert not Variant("demos", False, False, "bc", "none").valid
    assert not Variant("demos", True, False, "dqn", "none").valid
    assert vn.is_valid("none-none-bc-none") and not vn.is_valid("none-none-bc-resrl")
