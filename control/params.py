"""Parameters of the NSB flocking controller, validated once when they are made.

Units are SI: metres, seconds; gains in 1/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from control.errors import ConfigError

#: Names accepted for :attr:`NSBParams.drop_rule`.
DROP_RULES = ("dofs", "dimension")


@dataclass(frozen=True)
class NSBParams:
    """What one robot's NSB controller and supervisor need (paper Sec. IV).

    Parameters
    ----------
    d:
        Lattice scale, the desired distance between neighbours, metres (paper: 0.25).
    r:
        Interaction range, metres; robot ``j`` is a neighbour of ``i`` when
        ``|p_i - p_j| < r`` (strict, as in the paper). Must exceed ``d`` (lattice ratio
        ``r / d > 1``), otherwise a lattice neighbour would be out of range.
    lambda_lattice:
        CLIK gain of the lattice tasks, 1/s (paper: 0.3).
    lambda_rendezvous:
        CLIK gain of the rendez-vous task, 1/s (paper: 0.5).
    lambda_obstacle:
        CLIK gain of the obstacle-avoidance task, 1/s. The paper gives no value; 1.0 makes the
        obstacle task twice as stiff as the rendez-vous one.
    lattice_neighbours_2d, lattice_neighbours_3d:
        How many of the closest neighbours get a lattice task, in the plane and in space. The
        paper's 3-D case takes three: lattice tasks are 1-D, so three of them use the three DOFs.
        In 2-D the same reasoning gives two. Each must lie in ``1 .. dimension``.
    drop_rule:
        How the supervisor removes the last task after an obstacle task was put first.
        ``"dofs"`` (default): the last task is removed when the tasks above it already use
        every DOF (their dimensions sum to at least the space's), i.e. when it could not act
        anyway. ``"dimension"``: the paper's sentence read literally, the last task is removed
        when the summed dimension of all tasks exceeds the space's; with the 2- or 3-D
        rendez-vous task last this always removes it, so a lone robot stops at the obstacle
        instead of sliding around it. Both give the paper's two tables.
    rank_tol:
        Rank tolerance of the pseudo-inverse: singular values of a stacked Jacobian at or below
        it count as zero. Jacobian rows are unit vectors (dimensionless), so an absolute
        tolerance is meaningful; for two rows at angle ``theta`` the smallest singular value is
        ``sqrt(1 - |cos theta|)``.
    coincident_tol:
        Distance, metres, at or below which a neighbour or obstacle counts as coincident with the
        robot; the task direction is then the fallback axis (see :mod:`control.tasks`).
    approach_tol:
        The obstacle-free velocity ``u`` approaches obstacle ``o`` when
        ``u . (p_o - p_i) > approach_tol`` (m^2/s). A tiny positive value keeps exactly
        tangential motion classified the same way by every evaluation of the law.
    """

    d: float = 0.25
    r: float = 0.30
    lambda_lattice: float = 0.3
    lambda_rendezvous: float = 0.5
    lambda_obstacle: float = 1.0
    lattice_neighbours_2d: int = 2
    lattice_neighbours_3d: int = 3
    drop_rule: str = "dofs"
    rank_tol: float = 1e-6
    coincident_tol: float = 1e-9
    approach_tol: float = 1e-12

    def __post_init__(self) -> None:
        self._check_positive("d")
        self._check_positive("r")
        if not self.r > self.d:
            raise ConfigError(
                f"field 'r' = {self.r} must be larger than 'd' = {self.d} (lattice ratio r/d > 1)"
            )
        for name in ("lambda_lattice", "lambda_rendezvous", "lambda_obstacle"):
            self._check_positive(name)
        for name, dim in (("lattice_neighbours_2d", 2), ("lattice_neighbours_3d", 3)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= dim:
                raise ConfigError(f"field '{name}' = {value!r} must be an integer in 1..{dim}")
        if self.drop_rule not in DROP_RULES:
            raise ConfigError(f"field 'drop_rule' = {self.drop_rule!r} must be one of {DROP_RULES}")
        self._check_number("rank_tol")
        if not 0.0 < self.rank_tol < 1.0:
            raise ConfigError(f"field 'rank_tol' = {self.rank_tol} must lie in (0, 1)")
        for name in ("coincident_tol", "approach_tol"):
            self._check_number(name)
            if getattr(self, name) < 0.0:
                raise ConfigError(f"field '{name}' = {getattr(self, name)} must be >= 0")

    def _check_number(self, name: str) -> None:
        value = getattr(self, name)
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not number or not math.isfinite(value):
            raise ConfigError(f"field '{name}' = {value!r} must be a finite number")

    def _check_positive(self, name: str) -> None:
        self._check_number(name)
        if not getattr(self, name) > 0.0:
            raise ConfigError(f"field '{name}' = {getattr(self, name)} must be > 0")

    def lattice_neighbours(self, dim: int) -> int:
        """Number of closest neighbours that get a lattice task in a ``dim``-D space."""
        if dim == 2:
            return self.lattice_neighbours_2d
        if dim == 3:
            return self.lattice_neighbours_3d
        raise ConfigError(f"dimension {dim} is not supported (2 or 3)")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<mapping>") -> NSBParams:
        """Build from a mapping (e.g. a TOML table), naming ``source`` in every error.

        Unknown keys are errors, so a misspelt option is never silently ignored.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"{source}: unknown field '{unknown[0]}' (known: {', '.join(sorted(known))})"
            )
        try:
            return cls(**dict(data))
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
