from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sphverify.analysis import (
    COLUMNS,
    OrderFit,
    VerdictRules,
    classify,
    fit_power_law,
    orders_table,
    pairwise_orders,
    richardson,
)


def verdict_of(h, err, ref_err=None, scale=1.0, rules=None) -> OrderFit:
    h, err = np.asarray(h, float), np.asarray(err, float)
    ref = np.zeros_like(err) if ref_err is None else np.asarray(ref_err, float)
    return classify(h, err, err / scale, ref, rules)


# ---------------------------------------------------------------- exact power laws
@settings(max_examples=200, deadline=None)
@given(
    p=st.floats(-2, 5),
    c=st.floats(1e-6, 1e3),
    ratios=st.lists(st.floats(1.2, 4.0), min_size=2, max_size=5),
)
def test_power_law_recovered_exactly(p, c, ratios):
    h = 0.5 / np.cumprod([1.0, *ratios])
    err = c * h**p
    np.testing.assert_allclose(pairwise_orders(h, err), p, rtol=0, atol=1e-10)
    for window in (3, len(h)):
        order, se = fit_power_law(h, err, window)
        assert order == pytest.approx(p, abs=1e-10)
        assert se < 1e-8


def test_pairwise_uses_actual_ratio():
    h = np.array([0.1, 0.07, 0.03])
    np.testing.assert_allclose(pairwise_orders(h, h**2), [2.0, 2.0], rtol=1e-13)


def test_fit_standard_error_formula():
    h = np.array([1.0, 0.5, 0.25, 0.125])
    err = h**2 * np.array([1.0, 1.1, 0.95, 1.02])
    x, y = np.log(h), np.log(err)
    slope, intercept = np.polyfit(x, y, 1)
    s2 = np.sum((y - intercept - slope * x) ** 2) / (len(x) - 2)
    p, se = fit_power_law(h, err, window=None)
    assert p == pytest.approx(slope, rel=1e-12)
    assert se == pytest.approx(math.sqrt(s2 / np.sum((x - x.mean()) ** 2)), rel=1e-12)
    assert math.isnan(fit_power_law(h[:2], err[:2])[1])
    assert fit_power_law(h, err)[0] == pytest.approx(np.polyfit(x[-3:], y[-3:], 1)[0])


# ---------------------------------------------------------------- Richardson / GCI
@pytest.mark.parametrize("order", [[0, 1, 2], [2, 1, 0], [1, 2, 0]])
def test_richardson_nasa_grc_golden(order):
    # NASA GRC verify.f90 example: constant ratio 2.
    h = np.array([1.0, 2.0, 4.0])[order]
    f = np.array([0.97050, 0.96854, 0.96178])[order]
    p, f_ext, gci12, gci23, ratio = richardson(h, f)
    assert p == pytest.approx(1.786170, rel=1e-4)
    assert f_ext == pytest.approx(0.9713003, rel=1e-4)
    assert gci12 == pytest.approx(0.103083e-2, rel=1e-4)
    assert gci23 == pytest.approx(0.356249e-2, rel=1e-4)
    assert ratio == pytest.approx(1.00202, rel=1e-4)
    assert ratio == pytest.approx(0.97050 / 0.96854, rel=1e-4)


def test_richardson_celik_nonconstant_ratio():
    # Celik et al. (2008) Table 1, first column: r21 = 1.5, r32 = 1.333.
    h = [1.0, 1.5, 1.5 * math.sqrt(8000 / 4500)]
    p, f_ext, gci12, _, _ = richardson(h, [6.063, 5.972, 5.863])
    assert p == pytest.approx(1.53, abs=5e-3)
    assert f_ext == pytest.approx(6.1685, abs=5e-4)
    assert gci12 == pytest.approx(0.0217, abs=1e-4)


def test_richardson_nonconstant_ratio_recovers_power_law():
    h = np.array([0.01, 0.017, 0.05])
    f = 2.0 + 3.0 * h**1.7
    p, f_ext, gci12, gci23, ratio = richardson(h, f)
    assert p == pytest.approx(1.7, rel=1e-9)
    assert f_ext == pytest.approx(2.0, rel=1e-9)
    assert ratio == pytest.approx(f[0] / f[1], rel=1e-9)
    assert gci23 > gci12 > 0


def test_richardson_undefined_is_nan():
    assert all(math.isnan(v) for v in richardson([1, 2, 4], [1.0, 1.0, 1.5]))
    with pytest.raises(ValueError):
        richardson([1, 2], [1.0, 2.0])


# ---------------------------------------------------------------- verdict branches
H = 0.2 / 2.0 ** np.arange(5)


def test_exact():
    fit = verdict_of(H, np.full(5, 1e-15))
    assert fit.verdict == "exact" and math.isnan(fit.order)


def test_consistent_order_two():
    fit = verdict_of(H, 3.0 * H**2)
    assert fit.verdict == "consistent"
    assert fit.order == pytest.approx(2.0, abs=1e-12) and math.isnan(fit.floor)
    assert fit.n_levels == 5 and len(fit.pairwise) == 4


def test_divergent():
    fit = verdict_of(H, 0.01 / H)
    assert fit.verdict == "divergent" and fit.order == pytest.approx(-1.0)


def test_mild_growth_divergent_or_not_asymptotic():
    assert verdict_of(H, H**-0.4).verdict == "divergent"
    err = np.array([1.0, 2.0**0.9, 2.0**0.9 * 2.0**-0.1])  # pairwise -0.9, 0.1; fit -0.4
    fit = verdict_of(H[:3], err)
    assert fit.order == pytest.approx(-0.4) and fit.verdict == "not-asymptotic"


def test_inconsistent():
    rng = np.random.default_rng(0)
    fit = verdict_of(H, 0.3 * (1 + 1e-6 * rng.standard_normal(5)))
    assert fit.verdict == "inconsistent" and abs(fit.order) < 1e-3


def test_saturated():
    h = 0.1 / 2.0 ** np.arange(7)  # down to 1.56e-3
    err = 1e-4 + h**2
    fit = verdict_of(h, err)
    assert fit.pairwise[0] > 1.9 and fit.pairwise[-1] < 0.3
    assert fit.verdict == "saturated"
    assert math.isnan(fit.order) and math.isnan(fit.order_stderr)
    assert fit.floor == err[-1]


def test_flat_floor_is_saturated_only_when_small():
    # an error that falls, then stays at 3.7x the field (a divergence of a solenoidal field
    # against truncation) is inconsistent, not saturated: the floor is not small
    h = 0.1 / 2.0 ** np.arange(4)
    big = np.array([9.0, 3.8, 3.7, 3.66])
    assert verdict_of(h, big).verdict == "inconsistent"
    # flat from the first level at 2 % of the field: it never converged, so inconsistent
    assert verdict_of(h, np.full(4, 0.02)).verdict == "inconsistent"
    # flat from the first level far below the field (1e-4): a floor, reported as such
    fit = verdict_of(h, np.full(4, 1e-4))
    assert fit.verdict == "saturated" and fit.floor == pytest.approx(1e-4)


def test_not_asymptotic():
    err = np.array([1.0, 2.0**-0.5, 2.0**-3.0])  # pairwise 0.5, 2.5; fit 1.5
    fit = verdict_of([1.0, 0.5, 0.25], err)
    np.testing.assert_allclose(fit.pairwise, [0.5, 2.5])
    assert fit.order == pytest.approx(1.5) and fit.verdict == "not-asymptotic"


def test_reference_limited_still_reports_order():
    err = H**2
    fit = verdict_of(H, err, ref_err=np.full(5, err[-1] / 2))
    assert fit.verdict == "reference-limited" and fit.order == pytest.approx(2.0)
    assert verdict_of(H, err, ref_err=np.full(5, err[-1] / 20)).verdict == "consistent"
    assert verdict_of(H, err, ref_err=np.full(5, np.nan)).verdict == "reference-limited"


def test_no_data():
    fit = verdict_of(H[:3], [np.nan, np.inf, 0.1])
    assert fit.verdict == "no-data" and fit.n_levels == 1
    assert verdict_of([], []).verdict == "no-data"


def test_nonfinite_levels_dropped():
    err = H**2
    err[1] = np.nan
    fit = verdict_of(H, err)
    assert fit.n_levels == 4 and fit.verdict == "consistent"


def test_rules_validated():
    with pytest.raises(ValueError):
        VerdictRules(window=1)


# ---------------------------------------------------------------- orders_table
def synthetic_results() -> pd.DataFrame:
    rows = []
    hs = [0.08, 0.04, 0.02, 0.01]
    for scene, periodic in (("box", False), ("torus", True)):
        for h in hs:
            row = dict(scene=scene, dim=2, kernel="wendland", operator="grad",
                       variant="std", treatment="none", level=0, h=h, eps=h, n_particles=1,
                       ref_err=0.0, status="ok", path="h", abscissa=h)
            for region, order in (("band", 1.0), ("interior", 2.0), ("all", 1.0)):
                for norm in ("linf", "l2"):
                    e = np.nan if (periodic and region == "band") else 5.0 * h**order
                    row[f"err_{norm}_{region}"] = e
                    row[f"rel_{norm}_{region}"] = e / 5.0
            rows.append(row)
    bad = dict(rows[0], h=0.005, eps=0.005, abscissa=0.005, status="error")
    for c in bad:
        if c.startswith(("err_", "rel_")):
            bad[c] = 1.0  # would wreck the box fit if it were used
    rows.append(bad)
    return pd.DataFrame(rows).sample(frac=1.0, random_state=1)


def test_orders_table():
    table = orders_table(synthetic_results())
    assert list(table.columns) == list(COLUMNS)
    assert len(table) == 6 + 4
    box = table[table.scene == "box"]
    assert list(box.region) == ["band", "band", "interior", "interior", "all", "all"]
    assert list(box.norm) == ["linf", "l2"] * 3
    assert set(table[table.scene == "torus"].region) == {"interior", "all"}
    assert (table.n_levels == 4).all() and (table.verdict == "consistent").all()
    assert table.predicted.isna().all() and table.floor.isna().all()
    interior = box[box.region == "interior"].iloc[0]
    assert interior.order == pytest.approx(2.0) and interior.pairwise == "2.00 2.00 2.00"
    assert interior.finest_err == pytest.approx(5.0 * 0.01**2)
    assert interior.finest_rel == pytest.approx(0.01**2)


def test_orders_table_failed_group_reported():
    df = synthetic_results()
    df.loc[df.scene == "torus", "status"] = "error"
    torus = orders_table(df).query("scene == 'torus'")
    assert len(torus) == 6 and (torus.verdict == "no-data").all()


def test_two_levels_show_no_trend():
    fit = verdict_of([0.1, 0.05], [1e-2, 2.5e-3])
    assert fit.order == pytest.approx(2.0) and fit.verdict == "not-asymptotic"


def test_fixed_h_path_flat_error_is_the_smoothing_floor():
    eps = np.array([0.05, 0.033, 0.025, 0.02])
    err = np.array([0.31, 0.30, 0.30, 0.30])            # tends to the continuous error at this h
    assert verdict_of(eps, err).verdict == "inconsistent"
    fit = classify(eps, err, err, np.zeros(4), fixed_h=True)
    assert fit.verdict == "saturated" and fit.floor == pytest.approx(0.30)
