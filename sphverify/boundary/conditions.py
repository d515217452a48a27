"""Wall conditions: which boundary data each wall gives, per field (scene key ``[field]
boundary``, ``vector_boundary``, ``robin_coefficients``).

Scalar fields: ``dirichlet`` (the value g), ``neumann`` (du/dn), ``robin`` (a u + b du/dn = g,
with ``robin_coefficients = [a, b]``). Vector fields, component by component in the wall's frame:
``no-slip`` (every component given: the Dirichlet condition of each), ``free-slip`` (the normal
component given, the tangential ones free: zero normal derivative), ``neumann``. A kind may be
given per wall by name (``"x-"``, ``"outer"``, ``"e2"``, ...; see ``geometry``), with
``default`` for the walls not named.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Conditions", "SCALAR_KINDS", "VECTOR_KINDS"]

SCALAR_KINDS = ("dirichlet", "neumann", "robin")
VECTOR_KINDS = ("no-slip", "free-slip", "neumann")
_VECTOR_OF = {"dirichlet": "no-slip", "neumann": "neumann", "robin": "neumann"}


@dataclass(frozen=True)
class Conditions:
    """Per wall name, the kind of data of the scalar field and of the vector field."""

    scalar: str = "dirichlet"
    vector: str | None = None
    walls: dict = field(default_factory=dict)          # name -> scalar kind
    vector_walls: dict = field(default_factory=dict)   # name -> vector kind
    robin: tuple[float, float] = (1.0, 1.0)

    @classmethod
    def of(cls, spec) -> "Conditions":
        """A Conditions from itself, a bool (True: Neumann data on every wall, the older
        ``neumann`` flag) or a scene's validated ``[field]`` table."""
        if isinstance(spec, Conditions):
            return spec
        if isinstance(spec, (bool, np.bool_)):
            return cls("neumann" if spec else "dirichlet")
        b, vb = spec.get("boundary", "dirichlet"), spec.get("vector_boundary")
        scalar, walls = (b, {}) if isinstance(b, str) else (b.get("default", "dirichlet"), b)
        if vb is None or isinstance(vb, str):
            vector, vwalls = vb, {}
        else:
            vector, vwalls = vb.get("default"), vb
        return cls(scalar, vector, {k: v for k, v in walls.items() if k != "default"},
                   {k: v for k, v in vwalls.items() if k != "default"},
                   tuple(spec.get("robin_coefficients", (1.0, 1.0))))

    def kind(self, wall: str, vector: bool) -> str:
        """The kind of data on the wall named ``wall`` for a scalar or a vector field."""
        scalar = self.walls.get(wall, self.scalar)
        if not vector:
            return scalar
        return self.vector_walls.get(wall, self.vector or _VECTOR_OF[scalar])

    def kinds(self, walls: np.ndarray, vector: bool) -> np.ndarray:
        """``kind`` for an array of wall names."""
        names, which = np.unique(np.asarray(walls, dtype=str), return_inverse=True)
        return np.array([self.kind(w, vector) for w in names], dtype=object)[which.ravel()]

    @property
    def neumann(self) -> bool:
        """True when some wall gives the scalar field Neumann data (the reference's flux is
        then needed)."""
        return self.scalar == "neumann" or "neumann" in self.walls.values()
