"""The cost to reach a stated error (sphverify.costs), on synthetic error-time sequences."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from sphverify import costs

KEY = {"scene": "s", "kernel": "cubic", "operator": "gradient", "variant": "difference",
       "level": "discrete", "path": "h/eps=2"}


def _tables(cases: dict[str, tuple[list, list, str]]):
    """results and orders of cases treatment -> (times, band errors coarse to fine, verdict)."""
    rows, orders = [], []
    for treatment, (t, e, verdict) in cases.items():
        for i, (ti, ei) in enumerate(zip(t, e)):
            rows.append(KEY | {"treatment": treatment, "role": "main", "status": "ok",
                               "abscissa": 0.1 / 2**i, "time_s": ti, "rel_linf_band": ei})
        orders.append(KEY | {"treatment": treatment, "region": "band", "norm": "linf",
                             "verdict": verdict})
    return pd.DataFrame(rows), pd.DataFrame(orders)


def test_times_to_reach_each_target():
    results, orders = _tables({
        "power": ([1.0, 2.0, 4.0, 8.0], [0.1, 0.05, 0.025, 0.0125], "consistent"),
        "between": ([1.0, 2.0, 4.0], [0.1, 0.02, 0.005], "consistent"),
        "floor": ([1.0, 2.0, 4.0], [0.5, 0.3, 0.29], "inconsistent"),
        "early": ([0.5, 1.0, 2.0], [5e-3, 1e-3, 2e-4], "consistent"),
        "grows": ([1.0, 2.0, 4.0], [0.1, 0.2, 0.4], "divergent"),
    })
    table = costs.cost_to_error(results, orders).set_index("treatment")
    # E = 0.1 / t: 1e-2 at t = 10 and 1e-3 at t = 100, beyond the finest level: extrapolated
    assert table.loc["power", "t_0.01"] == pytest.approx(10.0, rel=1e-12)
    assert table.loc["power", "t_0.001"] == pytest.approx(100.0, rel=1e-12)
    assert table.loc["power", "how_0.01"] == "extrapolated"
    # between levels 2 and 3, halfway in log error: t = 2^1.5
    assert table.loc["between", "t_0.01"] == pytest.approx(2**1.5, rel=1e-12)
    assert table.loc["between", "how_0.01"] == "interpolated"
    assert table.loc["between", "how_0.001"] == "extrapolated"
    for case in ("floor", "grows"):
        assert table.loc[case, "how_0.01"] == "never" and math.isnan(table.loc[case, "t_0.01"])
    assert table.loc["early", "how_0.01"] == "coarsest"
    assert table.loc["early", "t_0.01"] == 0.5
    assert table.loc["early", "t_0.001"] == pytest.approx(1.0)   # reached exactly at level 2


def test_a_floor_below_the_target_is_reached_but_a_floor_above_it_never():
    results, orders = _tables({"sat": ([1.0, 2.0, 4.0], [0.1, 0.004, 0.003], "saturated")})
    row = costs.cost_to_error(results, orders).iloc[0]
    assert row["how_0.01"] == "interpolated" and 1.0 < row["t_0.01"] < 2.0
    assert row["how_0.001"] == "never"


def test_cells():
    assert costs.describe(0.4213, "interpolated") == "0.421 s"
    assert costs.describe(3.14159, "extrapolated") == "~3.14 s"
    assert costs.describe(0.01, "coarsest") == "<= 0.01 s"
    assert costs.describe(math.nan, "never") == "never"
