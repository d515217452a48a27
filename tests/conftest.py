"""Shared helpers for the operator, treatment, scene and study tests.

``scene_dict`` builds a small valid scene as a plain dict (tests change one key to probe a rule);
``operator_matrix`` / ``apply_operator`` build one operator under one treatment on a prepared level
as the harness does (blocks and value maps -> assemble -> affine) and give (M, c) / M u + c.
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest

from sphverify import boundary, cachedir, operators, study
from sphverify.fields import AnalyticField

_BASE_1D = {
    "name": "test-1d",
    "dim": 1,
    "domain": {"kind": "interval", "bounds": [0.0, 1.0]},
    "field": {"kind": "analytic", "u": "exp(0.9*x) + sin(2*x + 0.3)", "boundary": "dirichlet"},
    "discretization": {"kernels": ["wendland-c2"], "h": [0.1, 0.05], "h_over_eps": 2.3},
    "study": {"operators": ["gradient/standard"], "treatments": ["truncation"]},
}


def scene_dict(dim: int = 1, **sections) -> dict:
    """A valid scene dict; ``sections`` replace or update whole tables (domain=..., study=...).

    A dict value updates the table key by key (a None value removes that key); any other value
    replaces the top-level key.
    For dim 2 / 3 the domain is the unit rectangle / box and the field a generic smooth one.
    """
    d = copy.deepcopy(_BASE_1D)
    if dim == 2:
        d.update(name="test-2d", dim=2)
        d["domain"] = {"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]]}
        d["field"]["u"] = "exp(0.9*x)*cos(0.7*y) + sin(2*x + 0.3*y + 0.3)"
    elif dim == 3:
        d.update(name="test-3d", dim=3)
        d["domain"] = {"kind": "box", "bounds": [[0.0, 1.0]] * 3}
        d["field"]["u"] = "exp(0.5*x)*cos(0.7*y) + z"
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(d.get(key), dict):
            d[key].update(value)
            for k in [k for k, v in value.items() if v is None]:
                del d[key][k]
        else:
            d[key] = value
    return d


def close(setup: study.Setup, treatment: str, field: AnalyticField, neumann: bool = False):
    """(blocks, maps) of a treatment: the source blocks and the affine value maps onto them.

    """
    return boundary.closure(boundary.get_treatment(treatment), setup, field, neumann)


def operator_matrix(setup: study.Setup, treatment: str, operator: str, variant: str,
                    field: AnalyticField, neumann: bool = False):
    """(M, c): the operator on the fluid values is M @ u + c (vectors component-major)."""
    blocks, maps = close(setup, treatment, field, neumann)
    form = operators.get_operator(operator, variant)
    return study.affine(study.assemble(form, setup, blocks, maps, field), maps)


def apply_operator(setup: study.Setup, treatment: str, operator: str, variant: str,
                   field: AnalyticField, neumann: bool = False) -> np.ndarray:
    """Values (n, n_out) of ``operator/variant`` under ``treatment`` for ``field``'s values."""
    M, c = operator_matrix(setup, treatment, operator, variant, field, neumann)
    n = len(setup.x)
    u = field.value(setup.x).T.ravel()          # component-major
    return (M @ u + c).reshape(-1, n).T


def order_row(orders, treatment: str, operator: str, variant: str, region: str = "band",
              norm: str = "linf", kernel: str | None = None):
    """The single orders row of one case, region and norm."""
    sel = ((orders.treatment == treatment) & (orders.operator == operator)
           & (orders.variant == variant) & (orders.region == region) & (orders.norm == norm)
           & (orders.level == "discrete"))
    if kernel is not None:
        sel &= orders.kernel == kernel
    rows = orders[sel]
    assert len(rows) == 1, f"expected one row for {treatment} {operator}/{variant}, got {len(rows)}"
    return rows.iloc[0]


@pytest.fixture(autouse=True, scope="session")
def private_cache(tmp_path_factory):
    """The tests' own cache folder (FEM references, task results): never the user's."""
    previous = os.environ.get(cachedir.ENV)
    os.environ[cachedir.ENV] = str(tmp_path_factory.mktemp("cache"))
    yield
    if previous is None:
        os.environ.pop(cachedir.ENV, None)
    else:
        os.environ[cachedir.ENV] = previous


@pytest.fixture(scope="session")
def make_scene_dict():
    return scene_dict


@pytest.fixture(scope="session")
def evaluate():
    return apply_operator


@pytest.fixture(scope="session")
def matrix():
    return operator_matrix


@pytest.fixture(scope="session")
def pick():
    return order_row
