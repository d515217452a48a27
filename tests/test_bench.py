"""The benchmark's structure and the agreement of our operators with the scipy baseline."""

from __future__ import annotations

import math

import pytest

from sphverify import bench


@pytest.fixture(scope="module")
def result():
    return bench.run([2000])


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_structure_and_rates(result):
    assert {"machine", "settings", "warmup_s", "sizes", "point_evaluation"} <= set(result)
    assert {"cpu_count", "numba_threads", "numpy"} <= set(result["machine"])
    assert result["warmup_s"] >= 0
    (size,) = result["sizes"]
    assert size["n"] == 45 * 45 and size["repeats"] == 3 and size["n_pairs"] > size["n"]
    for stage in ("search", "block"):
        s = size[stage]
        assert all(_positive(s[k]) for k in ("ours_pairs_per_s", "baseline_pairs_per_s", "ratio"))
    assert list(size["operators"]) == bench.OPERATORS
    for o in size["operators"].values():
        assert all(_positive(o[k]) for k in ("assemble_pairs_per_s", "apply_pairs_per_s",
                                             "baseline_pairs_per_s", "ratio"))
        assert 0 <= o["max_rel_diff"] < 1e-10


def test_markdown_has_a_row_per_operator(result):
    text = bench.markdown(result)
    for op in bench.OPERATORS:
        assert sum(line.startswith(f"| {op} |") for line in text.splitlines()) == 1
    assert "| 2025 |" in text and "ours is faster" in text
    if result["point_evaluation"] is None:
        assert "not available" in text
