"""Metric functions on hand-made tables; every expected number is worked out by hand in the comments."""

import math

import numpy as np
import pandas as pd
import pytest

from rdrl_jax import metrics as m

SAC = "none-none-none-none"


def curve(variant, seed, steps, success, task="PickCube", robot="panda", diverged=()):
    return pd.DataFrame(
        {
            "variant": variant,
            "task": task,
            "robot": robot,
            "seed": seed,
            "env_step": steps,
            "eval_success": success,
            "eval_return": 0.0,
            "diverged": [i in diverged for i in range(len(steps))],
        }
    )


def aucs(rows, task="PickCube", robot="panda"):
    """rows: (variant, seed, auc) -> an AUC table as auc_table returns it."""
    return pd.DataFrame([(v, task, robot, s, a) for v, s, a in rows], columns=[*m.RUN, "auc"])


def test_auc_trapezoid_uneven_steps_duplicates_and_single_point():
    df = pd.concat(
        [
            curve("a", 0, [0, 10, 20], [0.0, 0.5, 1.0]),  # 10*(0+.5)/2 + 10*(.5+1)/2 = 10
            curve("a", 1, [0, 10, 30], [1.0, 1.0, 0.0]),  # 10*1 + 20*(1+0)/2 = 20
            curve("b", 0, [0, 10, 10, 20], [0.0, 0.0, 1.0, 0.5]),  # step 10 -> 0.5: 2.5 + 5 = 7.5
            curve("c", 0, [5000], [1.0]),  # one point: no area
        ]
    )
    t = m.auc_table(df).set_index(["variant", "seed"])
    assert t.loc[("a", 0), "auc"] == pytest.approx(10)
    assert t.loc[("a", 1), "auc"] == pytest.approx(20)
    assert t.loc[("b", 0), "auc"] == pytest.approx(7.5)
    assert t.loc[("b", 0), "n_evals"] == 3
    assert t.loc[("c", 0), "auc"] == 0
    clipped = m.auc_table(df, horizon={("PickCube", "panda"): 10}).set_index(["variant", "seed"])
    assert clipped.loc[("a", 1), "auc"] == pytest.approx(10) and clipped.loc[("a", 1), "last_step"] == 10


def test_missing_columns_is_a_clear_error():
    with pytest.raises(ValueError, match="lacks column.*eval_success"):
        m.auc_table(pd.DataFrame({"variant": [], "task": [], "robot": [], "seed": [], "env_step": []}))


def test_sign_normalise_ties_one_sided_and_zero():
    out = m.sign_normalise([2, 4, -1, -3, 0, np.nan])
    np.testing.assert_allclose(out, [0.5, 1, -1 / 3, -1, 0, np.nan])
    np.testing.assert_array_equal(m.sign_normalise([4, 4, -2, -2]), [1, 1, -1, -1])
    np.testing.assert_allclose(m.sign_normalise([-1, -2]), [-0.5, -1])  # no positives
    np.testing.assert_allclose(m.sign_normalise([3, 1]), [1, 1 / 3])  # no negatives
    np.testing.assert_array_equal(m.sign_normalise([0, 0]), [0, 0])


def two_settings():
    # PickCube: SAC seeds 0,1 AUC 10,20 (mean 15).
    #   x: seeds 0,1 AUC 20,20 -> paired (20-10)/10=1, (20-20)/20=0 -> 0.5
    #   y: seed 0 AUC 5 (paired: -0.5), seed 2 AUC 45 (no SAC seed 2: (45-15)/15 = 2) -> 0.75
    #   z: seed 0 AUC 0 -> -1
    #   normalised: y 1, x 0.5/0.75 = 2/3, z -1, SAC 0
    a = aucs([(SAC, 0, 10), (SAC, 1, 20), ("x", 0, 20), ("x", 1, 20), ("y", 0, 5), ("y", 2, 45), ("z", 0, 0)])
    # PushCube: SAC 10; x 5 -> -0.5 -> normalised -1 (only negative); z 10 -> 0; y missing here.
    b = aucs([(SAC, 0, 10), ("x", 0, 5), ("z", 0, 10)], task="PushCube")
    return pd.concat([a, b], ignore_index=True)


def test_sei_paired_by_seed_negative_changes_and_missing_variant():
    per, summary = m.sei(two_settings())
    p = per.set_index(["task", "variant"])
    assert p.loc[("PickCube", "x"), "improvement"] == pytest.approx(0.5)
    assert p.loc[("PickCube", "y"), "improvement"] == pytest.approx(0.75)
    assert p.loc[("PickCube", "y"), "n_paired"] == 1
    assert p.loc[("PickCube", "x"), "normalised"] == pytest.approx(2 / 3)
    assert p.loc[("PickCube", "z"), "normalised"] == pytest.approx(-1)
    assert p.loc[("PushCube", "x"), "normalised"] == pytest.approx(-1)
    s = summary.set_index("variant")
    # x: (2/3 - 1)/2 = -1/6; y: 1 over one setting; z: (-1 + 0)/2 = -0.5; SAC 0
    assert s.loc["x", "sei"] == pytest.approx(-1 / 6)
    assert s.loc["y", "sei"] == pytest.approx(1) and s.loc["y", "n_settings"] == 1
    assert s.loc["z", "sei"] == pytest.approx(-0.5)
    assert s.loc[SAC, "sei"] == 0
    assert (s.loc["x", "n_seeds"], s.loc["x", "min_seeds"]) == (3, 1)
    assert list(summary.variant) == ["y", SAC, "x", "z"]


def test_sei_mean_pairing_differs():
    # mean baseline 15: x (20-15)/15 = 1/3; y ((5-15)/15 + (45-15)/15)/2 = 2/3 -> x normalised 0.5
    per, _ = m.sei(two_settings(), pairing="mean")
    p = per.set_index(["task", "variant"])
    assert p.loc[("PickCube", "x"), "improvement"] == pytest.approx(1 / 3)
    assert p.loc[("PickCube", "x"), "normalised"] == pytest.approx(0.5)


def test_sei_single_setting_ties_and_sac_zero():
    # SAC never succeeds: absolute AUCs are used (a common denominator cancels in the normalisation).
    t = aucs([(SAC, 0, 0), (SAC, 1, 0), ("x", 0, 10), ("w", 0, 20), ("w2", 0, 20), ("v", 0, 0)])
    per, summary = m.sei(t)
    p = per.set_index("variant")
    assert p.sac_zero.all()
    assert p.normalised.to_dict() == pytest.approx({SAC: 0, "x": 0.5, "w": 1, "w2": 1, "v": 0})
    assert list(summary.variant[:2]) == ["w", "w2"]  # tie broken by name
    # paired SAC seed with AUC 0 falls back to SAC's mean: SAC 0 and 20 (mean 10), x seed 0 AUC 30 -> 2
    per, _ = m.sei(aucs([(SAC, 0, 0), (SAC, 1, 20), ("x", 0, 30)]))
    x = per.set_index("variant").loc["x"]
    assert x.improvement == pytest.approx(2) and x.n_paired == 0 and not x.sac_zero


def test_setting_without_sac_warns_and_is_skipped():
    t = pd.concat([aucs([(SAC, 0, 10), ("x", 0, 20)]), aucs([("x", 0, 1)], task="StackCube")])
    with pytest.warns(UserWarning, match="no SAC"):
        per, _ = m.sei(t)
    assert set(per.task) == {"PickCube"}


def test_diverged_runs_are_excluded_with_warning():
    df = pd.concat(
        [
            curve(SAC, 0, [0, 100], [0.1, 0.1]),  # AUC 10
            curve("x", 0, [0, 100], [0.2, 0.2]),  # AUC 20 -> +1
            curve("x", 1, [0, 100], [0.9, 0.9], diverged=(1,)),
        ]
    )  # dropped
    with pytest.warns(UserWarning, match="1 diverged run.*x/PickCube/panda/seed 1"):
        t = m.auc_table(df)
    assert len(t) == 2
    per, summary = m.sei(t)
    s = summary.set_index("variant")
    assert s.loc["x", "n_seeds"] == 1 and per.set_index("variant").loc["x", "improvement"] == pytest.approx(1)
    df["diverged"] = df["diverged"].map({True: "True", False: "False"})  # CSV round trip gives strings
    with pytest.warns(UserWarning):
        assert len(m.auc_table(df)) == 2


def test_pairing_rule():
    p = m.parse
    assert m.without(p("demos-prefill-bc-none"), "prefill") == p("none-none-bc-none")
    assert m.without(p("demos-prefill-auxbc-bc-none"), "prefill") == p("demos-auxbc-bc-none")
    assert m.without(p("rollout-auxbc-mcq-ibrl"), "rollout") == p("demos-auxbc-mcq-ibrl")
    assert m.without(p("rollout-auxbc-mcq-ibrl"), "mcq") is None  # rollout needs pretraining
    assert m.without(p("demos-auxbc-mcq-ibrl"), "mcq") == p("demos-auxbc-none-ibrl")
    assert m.without(p("none-none-calql-cheq"), "cheq") == p("none-none-calql-none")
    assert m.without(p("none-none-calql-cheq"), "calql") == p("none-none-none-cheq")
    assert m.without(p("demos-prefill-bc-none"), "auxbc") is None
    with pytest.raises(ValueError):
        m.without(p(SAC), "dropout")


def impact_table(task="PickCube"):
    return aucs(
        [
            (SAC, 0, 10),
            ("none-none-bc-none", 0, 30),
            ("demos-prefill-none-none", 0, 40),
            ("demos-prefill-bc-none", 0, 60),
            ("demos-auxbc-bc-none", 0, 20),
            ("demos-prefill-auxbc-bc-none", 0, 50),
            ("demos-prefill-auxbc-bc-none", 1, 50),
            ("rollout-prefill-bc-none", 0, 70),
            ("none-none-none-ibrl", 0, 5),
        ],
        task=task,
    )


def test_component_impact_by_hand():
    # rollout: 70-60 = 10 (1 pair)
    # prefill: 40-10, 60-30, 50-20 (-> demos-auxbc-bc-none), 70-30 (rollout -> none-none-bc-none) -> 32.5 (4)
    # auxbc: 20-30, 50-60 -> -10 (2); bc: 30-10, 60-40 -> 20 (2); ibrl: 5-10 = -5 (1)
    out = m.component_impact(impact_table()).set_index("component")
    assert out.impact.to_dict() == pytest.approx({"rollout": 10, "prefill": 32.5, "auxbc": -10, "bc": 20, "ibrl": -5})
    assert out.n_pairs.to_dict() == {"rollout": 1, "prefill": 4, "auxbc": 2, "bc": 2, "ibrl": 1}
    assert out.normalised.to_dict() == pytest.approx(
        {"rollout": 10 / 32.5, "prefill": 1, "auxbc": -1, "bc": 20 / 32.5, "ibrl": -0.5}
    )
    assert out.loc["auxbc", "n_runs"] == 1 + 1 + 2 + 1  # seeds behind both pairs
    pairs = m.impact_pairs(impact_table())
    assert len(pairs[pairs.component == "prefill"]) == 4


def test_difficulty_ranking_and_trend():
    steps = [0, 10, 20, 30]
    df = pd.concat(
        [
            curve(SAC, 0, steps, [0, 0.5, 1, 1], task="A"),
            curve(SAC, 1, steps, [0, 1, 1, 1], task="A"),  # 1.0 at 20
            curve(SAC, 0, steps, [0, 0.5, 0.5, 0.5], task="B"),  # peak .5 at 10: fewest steps, easiest
            curve(SAC, 0, steps, [0, 0, 0, 0], task="C"),  # never succeeds: hardest
            curve(SAC, 0, steps, [0, 0.4, 0.8, 0.8], task="D"),  # tie with A at 20, lower peak -> harder than A
            curve(SAC, 0, steps, [0, 0.05, 0, 0], task="E"),  # noise peak below min_peak 0.1: unsolved, > C
            curve("x", 0, steps, [1, 1, 1, 1], task="A"),  # not SAC: ignored
        ]
    )
    d = m.difficulty(df)
    assert list(d.task) == ["B", "A", "D", "E", "C"] and list(d["rank"]) == [1, 2, 3, 4, 5]
    assert list(m.difficulty(df, min_peak=0).task) == ["B", "E", "A", "D", "C"]  # bare: E ties B at 10
    a = d.set_index("task").loc["A"]
    assert (a.steps_to_peak, a.peak_success, a.n_seeds) == (20, 1.0, 2)
    assert math.isinf(d.set_index("task").loc["C", "steps_to_peak"])
    assert math.isinf(d.set_index("task").loc["E", "steps_to_peak"])
    imp = pd.DataFrame({"task": ["B", "A"], "robot": "panda", "component": "bc", "normalised": [1.0, 0.5]})
    tr = m.impact_trend(imp, d).set_index("component").loc["bc"]
    assert tr.slope_per_rank == pytest.approx(-0.5) and tr.correlation == pytest.approx(-1) and tr.n_settings == 2


def test_learning_curves_and_combination():
    df = pd.concat(
        [curve(SAC, 0, [0, 10], [0.0, 0.2]), curve(SAC, 1, [0, 10], [0.0, 0.6]), curve("x", 0, [0, 10], [1.0, 1.0])]
    )
    lc = m.learning_curves(df, [SAC]).set_index("env_step")
    assert lc.loc[10, "mean"] == pytest.approx(0.4) and lc.loc[10, "std"] == pytest.approx(0.2)
    assert lc.loc[10, "n_seeds"] == 2 and set(lc.variant) == {SAC}
    assert m.combination(SAC) == "SAC" and m.combination("rollout-auxbc-mcq-ibrl") == "A+B+C"
    assert m.combination("demos-prefill-none-none") == "A" and m.combination("mystery") is None
