"""The verdict rules pinned on a catalogue of synthetic sequences (docs/verdicts.md).

Each sequence is given on the h values the default suite uses (0.08 ... 0.01, four levels) and on
six levels; noisy variants carry 1 % relative noise over 20 seeds, and must give the same verdict
for every seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphverify.analysis import Companion, VerdictRules, classify, floor_estimate

H4 = 0.08 / 2.0 ** np.arange(4)
H6 = 0.08 / 2.0 ** np.arange(6)
SEEDS = range(20)


def verdicts(h, make, noise=0.0, **kw) -> set[str]:
    """The verdicts of ``make(h)`` times (1 + noise * N(0, 1)) over SEEDS (one without noise)."""
    out = set()
    for seed in SEEDS if noise else [0]:
        e = make(h) * (1.0 + noise * np.random.default_rng(seed).standard_normal(len(h)))
        out.add(classify(h, e, **kw).verdict)
    return out


# ---------------------------------------------------------------- pure powers
@pytest.mark.parametrize("h", [H4, H6], ids=["4 levels", "6 levels"])
@pytest.mark.parametrize("noise", [0.0, 0.01], ids=["exact data", "1% noise"])
@pytest.mark.parametrize("p,verdict", [(-1.0, "divergent"), (0.0, "flat"), (0.3, "consistent"),
                                       (0.5, "consistent"), (1.0, "consistent"),
                                       (2.0, "consistent")])
def test_pure_power(p, verdict, noise, h):
    assert verdicts(h, lambda h: 0.7 * h**p, noise) == {verdict}
    fit = classify(h, 0.7 * h**p)
    if verdict in ("consistent", "divergent"):
        assert fit.order == pytest.approx(p, abs=1e-9)
    else:
        assert math.isnan(fit.order) and fit.floor == pytest.approx(0.7)
        assert "no companion" in fit.evidence


@pytest.mark.parametrize("p", [0.3, 0.5, 1.0, 2.0])
def test_noisy_orders_stay_within_their_noise(p):
    for seed in SEEDS:
        e = H4**p * (1.0 + 0.01 * np.random.default_rng(seed).standard_normal(4))
        assert abs(classify(H4, e).order - p) < 0.1


# ---------------------------------------------------------------- power + floor
def test_the_audits_floor_is_not_consistent():
    """E = 0.5 h^2 + 1e-3 on 0.08 ... 0.01 was 'consistent, p = 0.39': it is a floor of 1e-3."""
    fit = classify(H4, 0.5 * H4**2 + 1e-3)
    assert fit.verdict == "flat" and math.isnan(fit.order)
    assert fit.floor == pytest.approx(1e-3, rel=1e-9)


def test_a_sequence_like_the_gaussian_interior_is_not_consistent():
    """Pairwise orders 1.31, 0.84, 0.47 (the truncated Gaussian's difference gradient in the
    interior, 87 % of it the cut's floor): not consistent."""
    e = np.cumprod([1.0, *(2.0 ** -np.array([1.31, 0.84, 0.47]))])
    assert classify(H4, e).verdict in ("flat", "not-asymptotic")


@pytest.mark.parametrize("h,share,verdict", [
    (H4, 1e-1, "flat"), (H6, 1e-1, "flat"),
    (H4, 1e-2, "not-asymptotic"), (H6, 1e-2, "flat"),
    (H4, 1e-3, "consistent"), (H6, 1e-3, "not-asymptotic"),
    (H4, 1e-4, "consistent"), (H6, 1e-4, "consistent")])
def test_power_plus_floor(h, share, verdict):
    """E = (h/h0)^2 + F, F a fraction of the coarsest error: a floor is claimed when the data
    show it (and told apart only with a companion), 'not-asymptotic' while it is in sight, and
    'consistent' while it is below the finest error's resolution."""
    assert verdicts(h, lambda h: (h / h[0]) ** 2 + share) == {verdict}


H_FINE = 0.1 * 2.0 ** (-np.arange(4) / 4)      # refined by 2^(1/4): a quarter halving a step


def test_a_floor_is_seen_on_finely_spaced_levels_too():
    """The audit's case: Takeda's corrected divergence on a 2-D two-scale channel (eps = 2 h^2,
    h = 0.1 ... 0.0595), pairwise 0.34, 0.30, 0.24 with an extrapolated floor of 85 % of the
    finest error, was 'consistent, p = 0.27': a fall of 0.10 over half a halving of h is the
    deceleration that 0.2 over one would be."""
    e = np.array([0.2285068, 0.21535122, 0.20450769, 0.19611349])
    fit = classify([0.1, 0.0841, 0.0707, 0.0595], e)
    assert fit.verdict == "flat" and "heading for a floor" in fit.evidence


@pytest.mark.parametrize("floor,verdict", [(0.0, "consistent"), (1e-4, "consistent"),
                                           (0.5, "not-asymptotic"), (1.0, "flat"),
                                           (2.0, "flat")])
def test_the_floor_rule_does_not_depend_on_the_refinement_ratio(floor, verdict):
    """E = h/h0 + F on levels refined by 2^(1/4): no floor (or one below the resolution) stays
    a consistent first order; one that is about half of the finest error is in sight, and one
    that is most of it is a floor, as on levels refined by 2 (the rule before read all three
    as 'consistent', p = 0.59, 0.44, 0.28)."""
    fit = classify(H_FINE, H_FINE / H_FINE[0] + floor)
    assert fit.verdict == verdict
    if verdict == "consistent":
        assert fit.order == pytest.approx(1.0, abs=0.01)


def test_growth_that_levels_off_onto_a_plateau_is_a_floor_not_a_divergence():
    """E = 1 - 0.8 (h/h0)^0.5 rises onto 1 (pairwise -1.12, -0.47, -0.26): it was 'divergent'
    because its last pairwise order was still below -0.2; the growth slows and the plateau is
    78 % of the finest error, as a fall onto a floor is read (rule 8). The audit's case: the
    Morris 1997 ghosts' divergence on a 2-D two-scale channel, pairwise -0.48, -0.37, -0.31 on
    levels refined by 2^(1/4), an O(1) error by docs/theory.md §4.17."""
    fit = classify(H4, 1.0 - 0.8 * (H4 / H4[0]) ** 0.5)
    assert fit.verdict == "flat" and "levels off" in fit.evidence
    assert fit.floor == pytest.approx(1.0, rel=1e-9)
    fit = classify([0.1, 0.0841, 0.0707, 0.0595], [1.6878663, 1.8346744, 1.9573677, 2.0664695])
    assert fit.verdict == "flat" and "levels off" in fit.evidence


@pytest.mark.parametrize("make", [lambda h: 0.7 / h + 3.0, lambda h: 0.7 / h - 3.0,
                                  lambda h: 0.05 * h**-0.3],
                         ids=["1/h + c", "1/h - c", "h^-0.3"])
def test_a_growth_that_does_not_slow_stays_divergent(make):
    """Growth towards a power of h (from above or below) and a slow pure power: divergent."""
    assert verdicts(H4, make) == {"divergent"}


def test_a_plateau_approached_from_below_is_a_floor():
    """E = F - C h^q, the smoothing error shrinking under a lattice floor of the other sign
    (the periodic control at a fixed h/eps): the growth levels off onto F."""
    fit = classify(H4, np.array([0.1, 0.2, 0.29, 0.3]))        # pairwise -1, -0.54, -0.05
    assert fit.verdict == "flat" and "levels off" in fit.evidence
    assert fit.floor == pytest.approx(0.30125, rel=1e-9)        # q = log2 9, F = 0.3 + 0.01/8
    fit = classify(H6, 0.25 - 20.0 * H6**2)
    assert fit.verdict == "flat" and fit.floor == pytest.approx(0.25, rel=1e-3)


def test_floor_estimate_recovers_the_model():
    h = np.array([0.1, 0.07, 0.03])
    assert floor_estimate(h, 2e-3 + 5.0 * h**1.7) == pytest.approx(2e-3, rel=1e-9)
    assert floor_estimate(h, 5.0 * h**1.7) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(floor_estimate(h, [1.0, 0.5, 0.7]))          # not monotone


# ---------------------------------------------------------------- companions
def _floor_case(companion_err, kind="ratio", **kw):
    e = 0.5 * H4**2 + 1e-3
    comp = Companion(kind, float(H4[-1]), companion_err, float(e[-1]))
    return classify(H4, e, companion=comp, **kw)


@pytest.mark.parametrize("factor,verdict", [(0.06, "saturated"), (0.5, "saturated"),
                                            (0.65, "flat"), (0.85, "inconsistent"),
                                            (1.0, "inconsistent"), (1.35, "inconsistent")])
def test_ratio_companion_tells_a_discretisation_floor_from_an_inconsistency(factor, verdict):
    """At twice h/eps a discretisation floor at least halves; an O(1) error does not fall (and
    may rise, sampled closer to the wall)."""
    e_fine = 0.5 * H4[-1] ** 2 + 1e-3
    fit = _floor_case(e_fine - 1e-3 + factor * 1e-3)
    assert fit.verdict == verdict and math.isnan(fit.order)
    assert "twice h/eps" in fit.evidence


@pytest.mark.parametrize("cont,verdict", [(1e-5, "saturated"), (9e-4, "inconsistent"),
                                          (6e-4, "flat")])
def test_continuous_companion(cont, verdict):
    assert _floor_case(cont, kind="continuous").verdict == verdict


def test_a_floor_of_the_continuous_level_is_inconsistent():
    fit = classify(H4, 0.5 * H4**2 + 1e-3, level="continuous")
    assert fit.verdict == "inconsistent" and "continuous level itself" in fit.evidence


def test_fixed_h_floor_is_the_continuous_error_at_that_h():
    eps = np.array([0.05, 0.033, 0.025, 0.02])
    err = np.array([0.31, 0.30, 0.30, 0.30])
    assert classify(eps, err, fixed_h=True).verdict == "flat"
    agree = Companion("continuous", 0.1, 0.295, 0.30)
    assert classify(eps, err, fixed_h=True, companion=agree).verdict == "saturated"
    other = Companion("continuous", 0.1, 0.1, 0.30)
    assert classify(eps, err, fixed_h=True, companion=other).verdict == "flat"


# ---------------------------------------------------------------- the other branches
def test_pre_asymptotic():
    assert verdicts(H4, lambda h: h + 1000 * h**3) == {"not-asymptotic"}
    fit = classify(H6, H6 + 1000 * H6**3)
    assert fit.verdict == "consistent" and fit.order == pytest.approx(1.0, abs=0.1)


def test_oscillating():
    fit = classify(H4, H4**2 * (1 + 0.3 * (-1.0) ** np.arange(4)))
    assert fit.verdict == "not-asymptotic" and "spread" in fit.evidence


def test_growth_that_stops_is_not_divergent():
    assert classify(H4[:3], [1.0, 2.0, 4.0]).verdict == "divergent"     # pairwise -1, -1
    fit = classify(H4, [1.0, 2.0, 4.0, 3.0])                           # ..., then +0.42
    assert fit.verdict == "not-asymptotic" and "growth stops" in fit.evidence


def test_exact_is_decided_by_the_round_off_level_not_a_threshold():
    e = np.full(4, 3e-12)
    assert classify(H4, e, roundoff=np.full(4, 5e-12)).verdict == "exact"
    assert classify(H4, e, roundoff=np.full(4, 1e-12)).verdict == "flat"   # 3e-12 is data
    tiny = 1e-14 * H4**2                     # a converging sequence far below 1e-11
    assert classify(H4, tiny).verdict == "consistent"


def test_round_off_levels_are_dropped_from_the_fit():
    e = np.array([1e-2, 2.5e-3, 6.25e-4, 1e-13])
    fit = classify(H4, e, roundoff=np.full(4, 1e-12))
    assert fit.verdict == "consistent" and fit.n_levels == 3
    assert fit.order == pytest.approx(2.0)


def test_reference_limited_rows_carry_no_order():
    err = H4**2
    fit = classify(H4, err, ref_err=np.full(4, err[-1] / 2))
    assert fit.verdict == "reference-limited" and math.isnan(fit.order) and fit.pairwise == ()
    assert classify(H4, err, ref_err=np.full(4, err[-1] / 20)).verdict == "consistent"
    assert classify(H4, err, ref_err=np.full(4, np.nan)).verdict == "reference-limited"


def test_no_data_and_nonfinite_levels():
    assert classify(H4[:3], [np.nan, np.inf, 0.1]).verdict == "no-data"
    assert classify([], []).verdict == "no-data"
    err = H4**2
    err[1] = np.nan
    fit = classify(H4, err)
    assert fit.n_levels == 3 and fit.verdict == "consistent"


def test_two_levels_show_no_trend():
    fit = classify([0.1, 0.05], [1e-2, 2.5e-3])
    assert fit.order == pytest.approx(2.0) and fit.verdict == "not-asymptotic"


def test_rules_validated():
    with pytest.raises(ValueError):
        VerdictRules(window=1)


# ---------------------------------------------------------------- units
@pytest.mark.parametrize("make", [lambda h: 0.7 * h**2, lambda h: 0.5 * h**2 + 1e-3,
                                  lambda h: 3.0 / h, lambda h: 0.25 - 20.0 * h**2])
def test_verdicts_do_not_depend_on_the_units(make):
    """The field times 1e-6 or 1e6: every error, round-off level, reference error and companion
    scales alike, so the verdict is the same and the order agrees to 1e-9."""
    e = make(H6)
    base = classify(H6, e, roundoff=1e-3 * e[-1] * np.ones(6), ref_err=1e-4 * e,
                    companion=Companion("ratio", float(H6[-1]), 0.3 * e[-1], float(e[-1])))
    for c in (1e-6, 1e6):
        got = classify(H6, c * e, roundoff=c * 1e-3 * e[-1] * np.ones(6), ref_err=c * 1e-4 * e,
                       companion=Companion("ratio", float(H6[-1]), c * 0.3 * e[-1],
                                           c * float(e[-1])))
        assert got.verdict == base.verdict
        assert got.order == pytest.approx(base.order, abs=1e-9, nan_ok=True)
        assert got.floor == pytest.approx(c * base.floor, rel=1e-9, nan_ok=True)


def test_a_scene_gives_the_same_verdicts_in_any_units(make_scene_dict):
    """The square's harmonic vector field (exact Laplacian 0, whose relative scale once fell
    back to 1) and a scalar field, times 1e-6, 1 and 1e6: identical verdicts and orders to 1e-9
    (every test of the rules compares errors with errors, round-off levels or reference errors,
    all of which scale with the field)."""
    import sphverify as sv

    def orders(c: str):
        d = make_scene_dict(2, field={"u": f"{c}*(exp(0.9*x + 0.4*y) + sin(2*x - y + 0.3))",
                                      "v": [f"{c}*cos(x)*exp(y)", f"{c}*sin(x)*exp(y)"]},
                            discretization={"kernels": ["wendland-c4"],
                                            "h": [0.2, 0.1, 0.05, 0.025], "h_over_eps": 3.0},
                            study={"operators": ["interpolation", "gradient/standard",
                                                 "laplacian/cleary"],
                                   "treatments": ["truncation", "ghost-antisymmetric"]})
        return sv.run(sv.scene_from_dict(d)).orders

    base = orders("1")
    assert set(base.verdict) >= {"consistent", "divergent", "saturated"}
    for c in ("1e-6", "1e6"):
        got = orders(c)
        assert got.verdict.tolist() == base.verdict.tolist()
        np.testing.assert_allclose(got.order, base.order, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.floor, base.floor * float(c), rtol=1e-9)


def test_a_scene_gives_the_same_verdicts_in_any_unit_of_length_and_anywhere(make_scene_dict):
    """The unit square in metres, in millimetres (coordinates, h and the field's argument
    times 1000) and moved to (100, -50): the same verdicts, orders within 1e-6 (measured on
    catalogue-1d in millimetres: 336 rows, orders within 7e-7; catalogue-annulus moved: within
    5e-9). A round-off level, a floor or a companion that depended on the coordinates' size
    or origin would move a verdict here."""
    import sphverify as sv

    def orders(scale: float, shift: tuple[float, float]):
        x, y = f"((x - {shift[0]})/{scale})", f"((y - {shift[1]})/{scale})"
        d = make_scene_dict(2, field={"u": f"exp(0.9*{x} + 0.4*{y}) + sin(2*{x} - {y} + 0.3)"},
                            domain={"bounds": [[shift[0], shift[0] + scale],
                                               [shift[1], shift[1] + scale]]},
                            discretization={"kernels": ["wendland-c4"],
                                            "h": [scale * h for h in (0.2, 0.1, 0.05, 0.025)],
                                            "h_over_eps": 3.0},
                            study={"operators": ["interpolation", "gradient/standard",
                                                 "laplacian/morris"],
                                   "treatments": ["truncation", "shepard",
                                                  "ghost-antisymmetric"]})
        return sv.run(sv.scene_from_dict(d)).orders

    base = orders(1.0, (0.0, 0.0))
    assert set(base.verdict) >= {"consistent", "inconsistent", "divergent"}
    for scale, shift in ((1000.0, (0.0, 0.0)), (1.0, (100.0, -50.0))):
        got = orders(scale, shift)
        assert got.verdict.tolist() == base.verdict.tolist()
        np.testing.assert_allclose(got.order, base.order, rtol=0, atol=1e-6)


def test_the_truncated_gaussians_interior_floor_is_inconsistent_not_consistent():
    """The audit's row: flat-wall-1d, the Gaussian cut at 3h, difference gradient, interior:
    pairwise 1.31, 0.84, 0.47 was '+0.66 consistent'. It is the continuous operator's floor
    6 C e^-9 |u'| (docs/theory.md §6.1): inconsistent, told apart at twice h/eps, and its size
    is the theory's 4.18e-4 max|u'| over the interior, within 10 % (the floor is extrapolated
    from three levels at which a fifth of the finest error is still smoothing error)."""
    from pathlib import Path

    import sphverify as sv
    from sphverify.fields import AnalyticField

    root = Path(__file__).resolve().parent.parent
    d = sv.load_scene(root / "reference/scenes/flat-wall-1d.toml").to_dict()
    d = {**d, "discretization": {**d["discretization"], "kernels": ["gaussian-truncated"]},
         "study": {"operators": ["gradient/difference"], "treatments": ["truncation"]}}
    o = sv.run(sv.scene_from_dict(d)).orders
    row = o[(o.region == "interior") & (o.norm == "linf")].iloc[0]
    assert row.verdict == "inconsistent" and "twice h/eps" in row.evidence
    x = np.linspace(3 * 0.01, 1 - 3 * 0.01, 2001)[:, None]
    du = np.abs(AnalyticField.from_text(d["field"]["u"], 1).gradient(x)[:, 0, 0]).max()
    assert row.floor == pytest.approx(4.178e-4 * du, rel=0.1)


def test_floor_estimate_needs_three_distinct_steps():
    """Three levels at one h (a fixed-h path's heat runs, once passed by h) have no floor to
    extrapolate to: nan, not a solver error."""
    from sphverify.analysis import floor_estimate

    assert np.isnan(floor_estimate([0.06, 0.06, 0.06], [3e-2, 2e-2, 1.5e-2]))
    assert floor_estimate([0.04, 0.02, 0.01], [1e-3 + 0.5 * 0.04**2, 1e-3 + 0.5 * 0.02**2,
                                              1e-3 + 0.5 * 0.01**2]) == pytest.approx(1e-3)
