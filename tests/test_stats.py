"""The comparison protocol (nodempc.stats, docs/statistics.md): known answers and the failures it exists to prevent."""

import numpy as np
import pytest
from scipy import stats as scipy_stats

from nodempc import stats


def _seeds_apart(offsets, episodes=20, noise=0.5, seed=0):
    """(S, N) steps: the oracle's episodes plus a per-seed offset (training variance) and a little episode noise."""
    rng = np.random.default_rng(seed)
    ref = rng.normal(70, 5, episodes)
    return ref, ref + np.asarray(offsets, dtype=float)[:, None] + rng.normal(0, noise, (len(offsets), episodes))


def test_seed_to_seed_variance_enters_the_interval_of_an_architecture_claim():
    # Averaging the seeds first and taking a t interval over episodes left the training variance out: a narrow interval
    # clear of 0 for seeds that disagree about the sign.
    ref, values = _seeds_apart([-3.0, 4.0, 1.0, -2.0, 5.0])
    c = stats.vs_reference(values, ref, margin=1.4, resamples=500)
    lo, hi = c["ci95"]
    assert lo > 0  # over episodes alone: "slower", wrongly
    s_lo, s_hi = c["seed_level"]["ci95"]
    assert s_lo < 0 < s_hi and c["seed_level"]["n"] == 5 and (s_hi - s_lo) > 5 * (hi - lo)
    assert c["verdict"] == "no detectable difference"
    b_lo, b_hi = c["bootstrap"]["ci95"]
    assert b_lo < 0 < b_hi
    per_seed = (values - ref).mean(1)  # the known answer: a one-sample t test over the seeds' mean differences
    assert c["seed_level"]["p"] == pytest.approx(scipy_stats.ttest_1samp(per_seed, 0.0).pvalue)


def test_an_interval_that_contains_zero_is_not_equivalence():
    ref, wide = _seeds_apart([-8.0, 8.0, -6.0, 7.0, 0.1])  # contains 0, far wider than the margin
    assert stats.vs_reference(wide, ref, margin=1.4, resamples=200)["verdict"] == "no detectable difference"
    ref, tight = _seeds_apart([0.1, -0.1, 0.05, 0.0, -0.05], noise=0.1)
    c = stats.vs_reference(tight, ref, margin=1.4, resamples=200)
    assert c["verdict"] == "equivalent" and c["seed_level"]["p_equivalence"] < 0.05
    assert stats.vs_reference(tight, ref, margin=0.01, resamples=200)["verdict"] == "no detectable difference"


def test_one_model_seed_never_carries_a_verdict_about_its_architecture():
    ref, values = _seeds_apart([5.0])
    c = stats.vs_reference(values, ref, margin=1.4, resamples=100)
    assert c["seed_level"]["ci95"] is None and c["verdict"] == "no detectable difference"
    assert c["ci95"][0] > 0  # its episodes do differ: a statement about this model, not the architecture


def test_welch_between_architectures_matches_scipy():
    rng = np.random.default_rng(1)
    a, b = rng.normal(70, 3, (5, 20)), rng.normal(75, 1, (4, 20))
    c = stats.between(a, b, margin=1.0, resamples=200)
    want = scipy_stats.ttest_ind(a.mean(1), b.mean(1), equal_var=False)
    assert c["seed_level"]["p"] == pytest.approx(want.pvalue) and (c["seed_level"]["n"], c["seed_level"]["n_other"]) == (5, 4)
    assert c["seed_level"]["mean_diff"] == pytest.approx(a.mean() - b.mean())
    assert stats.between(a, b, margin=1.0, resamples=200, higher_is_better=True)["verdict"] in ("worse", "no detectable difference")


def test_holm_known_answers_and_the_family_decides_together():
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([0.2, None, 0.01]) == [pytest.approx(0.2), None, pytest.approx(0.02)]
    ref, values = _seeds_apart([2.0, 2.6, 1.4, 2.2, 1.8])  # alone: p ~ 1e-3
    alone = stats.vs_reference(values, ref, margin=0.5, resamples=100)
    assert alone["verdict"] == "worse"
    family = [dict(alone, seed_level=dict(alone["seed_level"], p=p)) for p in (alone["seed_level"]["p"], 0.02, 0.03)]
    decided = stats.decide([*family, *[dict(alone, seed_level=dict(alone["seed_level"], p=0.9)) for _ in range(40)]])
    assert decided[1]["verdict"] != "worse" and decided[1]["seed_level"]["p_holm"] == pytest.approx(min(1.0, 42 * 0.02))
    assert decided[0]["family"] == 43


def test_compare_builds_one_family_per_call_with_the_focus_against_every_other_model():
    ref, values = _seeds_apart([1.0, 2.0, 0.0])
    out = stats.compare({"oracle": ref[None], "gru": values, "mlp": values + 10, "node": values}, "oracle", "node",
                        margin_fraction=0.02, resamples=100, seeded={"gru", "mlp", "node"})
    assert set(out) == {"gru", "mlp", "node"} and set(out["node"]["vs"]) == {"gru", "mlp"}
    assert out["node"]["vs"]["mlp"]["verdict"] == "better" and out["mlp"]["vs_reference"]["verdict"] == "worse"
    assert {c["family"] for c in [*(o["vs_reference"] for o in out.values()), *out["node"]["vs"].values()]} == {5}
    assert out["gru"]["vs_reference"]["margin"] == pytest.approx(0.02 * ref.mean())
    with pytest.raises(ValueError, match="must have one"):
        stats.compare({"oracle": values, "gru": values}, "oracle", margin_fraction=0.02)


def test_a_controller_without_model_seeds_is_tested_over_its_episodes():
    ref, values = _seeds_apart([3.0], noise=0.5)
    c = stats.vs_reference(values, ref, margin=0.5, resamples=100, replicate="episodes")
    assert c["replicate"] == "episodes" and c["verdict"] == "worse" and c["episode_level"]["p"] < 1e-6


def test_the_hierarchical_bootstrap_is_reproducible_and_resamples_seeds():
    ref, values = _seeds_apart([-3.0, 4.0, 1.0, -2.0, 5.0])
    one, two = (stats.vs_reference(values, ref, margin=1.0, resamples=300, seed=7)["bootstrap"]["ci95"] for _ in range(2))
    assert one == two
    flat = stats.vs_reference(values.mean(0, keepdims=True), ref, margin=1.0, resamples=300, seed=7)["bootstrap"]["ci95"]
    assert (one[1] - one[0]) > 3 * (flat[1] - flat[0])  # the seeds' spread, which averaging the seeds first hides


def test_wilson_interval_of_seed_averaged_successes():
    assert stats.wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)
    lo, hi = stats.wilson_interval(19.4, 20)  # 20 episodes, a few seeds missing a few
    assert 0.75 < lo < stats.wilson_interval(20, 20)[0] and hi < 1.0
