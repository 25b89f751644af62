"""Operating modes, their open sets U_q, the directed acyclic mode graph and the jump map G.

Assumption 1 of the paper is checked when a :class:`ModeGraph` is built:

1. the graph (without the self-loops of the target modes) is acyclic;
2. from every node there is a directed walk to a target mode in Q0 (the paper asks for a walk to
   *each* target; one suffices for the jump map below, which always follows a shortest walk);
3. U_q is bounded for every target mode q (for an ellipsoid {xᵀPx < c}: P positive definite);
4. the sets cover the state space.

Target modes are end nodes: their only edge is their self-loop (the set S of eq. (4)).
Violations raise :class:`etmav.core.errors.AssumptionError` with what is wrong and where.

The jump map (documented rule, ``rule="deterministic"``): among the modes whose set contains x,
prefer a target mode (lowest label first); otherwise take the mode nearest to Q0 in the graph
(fewest edges; ties: lowest label) and follow its edge on a shortest walk to Q0 (ties: lowest
label). ``rule="random"`` draws q' uniformly among the modes containing x and p' uniformly among
its successors in S, from a seeded generator, as the reference code does.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from etmav.control.ocp import OcpSolver
from etmav.core.errors import AssumptionError


class Region(Protocol):
    """An open subset of Rⁿ."""

    def contains(self, x: np.ndarray) -> bool: ...

    def is_bounded(self) -> bool: ...


def _as_pd_matrix(P: object, name: str = "P") -> np.ndarray:
    m = np.asarray(P, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)) or not np.allclose(m, m.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name} must be a finite symmetric matrix, got {m.tolist()}")
    return np.asarray((m + m.T) / 2, dtype=float)


@dataclass(frozen=True, eq=False)
class Sublevel:
    """{x : xᵀPx < level}."""

    P: np.ndarray
    level: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "P", _as_pd_matrix(self.P))
        if not (np.isfinite(self.level) and self.level > 0):
            raise ValueError(f"level must be a finite number > 0, got {self.level!r}")

    def value(self, x: np.ndarray) -> float:
        x = np.asarray(x, dtype=float)
        return float(x @ self.P @ x)

    def contains(self, x: np.ndarray) -> bool:
        return self.value(x) < self.level

    def is_bounded(self) -> bool:
        return bool(np.min(np.linalg.eigvalsh(self.P)) > 0)


@dataclass(frozen=True, eq=False)
class Superlevel:
    """{x : xᵀPx > level}."""

    P: np.ndarray
    level: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "P", _as_pd_matrix(self.P))
        if not (np.isfinite(self.level) and self.level >= 0):
            raise ValueError(f"level must be a finite number >= 0, got {self.level!r}")

    def value(self, x: np.ndarray) -> float:
        x = np.asarray(x, dtype=float)
        return float(x @ self.P @ x)

    def contains(self, x: np.ndarray) -> bool:
        return self.value(x) > self.level

    def is_bounded(self) -> bool:
        return False


@dataclass(frozen=True)
class Everywhere:
    """Rⁿ itself."""

    def contains(self, x: np.ndarray) -> bool:
        return True

    def is_bounded(self) -> bool:
        return False


@dataclass(frozen=True, eq=False)
class Mode:
    """Operating mode ``label`` with its open set U_q."""

    label: int
    region: Region
    name: str = ""


def _covers(regions: list[Region], dim: int) -> tuple[bool, str]:
    """Whether the union of the regions is Rⁿ, decided exactly for the quadratic sets used here.

    The complement of the union of the superlevel sets is ∩ {xᵀP_j x <= b_j}; it is covered when
    one sublevel set {xᵀP_i x < a_i} contains one of those ellipsoids (P_j positive definite):
    b_j · λmax(P_j⁻¹ P_i) < a_i. The origin must be covered too. This is exact when all sets share
    one P and sufficient otherwise; when it cannot be shown, the answer is no, with the reason.
    """
    if any(isinstance(r, Everywhere) for r in regions):
        return True, ""
    subs = [r for r in regions if isinstance(r, Sublevel)]
    sups = [r for r in regions if isinstance(r, Superlevel)]
    if not subs:
        return False, "no set contains the origin"
    if not sups:
        return False, "only bounded sublevel sets: their union cannot be the whole space"
    for sup in sups:
        if np.min(np.linalg.eigvalsh(sup.P)) <= 0:
            continue
        for sub in subs:
            ratio = float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(sup.P, sub.P)))))
            if sup.level * ratio < sub.level:
                return True, ""
    return False, (
        "no sublevel set {xᵀPx < a} contains the complement {xᵀP'x <= b} of a superlevel set "
        "(for one shared P this needs a > b: choose eps < eps_bar)"
    )


@dataclass(frozen=True)
class Choice:
    """What the jump map picked: the new mode q' and the destination p' of its edge (q', p')."""

    q: int
    p: int


class ModeGraph:
    """Modes, directed edges with one OCP solver each, and the target modes Q0.

    ``edges`` maps (q, p) to the solver of that edge's OCP; the self-loop (q, q) of every target
    mode q is required and is the target mode's own OCP (the set S of eq. (4)).
    """

    def __init__(
        self,
        modes: Iterable[Mode],
        edges: Mapping[tuple[int, int], OcpSolver],
        targets: Iterable[int],
        *,
        dim: int,
    ) -> None:
        self.modes: dict[int, Mode] = {}
        for mode in modes:
            if mode.label in self.modes:
                raise AssumptionError(f"mode label {mode.label} appears twice")
            self.modes[mode.label] = mode
        self.targets: frozenset[int] = frozenset(targets)
        self.edges: dict[tuple[int, int], OcpSolver] = dict(edges)
        self.dim = int(dim)
        self._validate()
        self._distance = self._distances_to_targets()

    # -- Assumption 1 ---------------------------------------------------------------------------
    def _validate(self) -> None:
        """Assumption 1, rule by rule; the first one broken is an AssumptionError."""
        self._check_modes()
        self._check_edges()
        cycle = self._find_cycle()
        if cycle:
            raise AssumptionError(f"the mode graph has a cycle: {' -> '.join(map(str, cycle))}")
        for q in self.modes:
            if q not in self.targets and not self._reaches_target(q):
                raise AssumptionError(f"no directed walk from mode {q} to a target mode in Q0")
        for q in self.targets:
            if not self.modes[q].region.is_bounded():
                raise AssumptionError(
                    f"U_{q} of target mode {q} must be bounded (an ellipsoid needs P positive "
                    "definite)"
                )
        ok, why = _covers([m.region for m in self.modes.values()], self.dim)
        if not ok:
            raise AssumptionError(f"the sets U_q do not cover the state space: {why}")

    def _check_modes(self) -> None:
        if not self.modes:
            raise AssumptionError("the mode graph has no modes")
        for q, mode in self.modes.items():
            P = getattr(mode.region, "P", None)
            if P is not None and P.shape != (self.dim, self.dim):
                raise AssumptionError(
                    f"U_{q} is given by a {P.shape[0]}x{P.shape[1]} matrix; the state has "
                    f"dimension {self.dim}"
                )
        if not self.targets:
            raise AssumptionError("Q0 (the target modes) is empty")
        for q in self.targets:
            if q not in self.modes:
                raise AssumptionError(
                    f"target mode {q} is not a mode (modes: {sorted(self.modes)})"
                )

    def _check_edges(self) -> None:
        for q, p in self.edges:
            for node in (q, p):
                if node not in self.modes:
                    raise AssumptionError(
                        f"edge ({q}, {p}) names mode {node}, which does not exist"
                    )
            if q == p and q not in self.targets:
                raise AssumptionError(
                    f"self-loop ({q}, {q}) at mode {q}, which is not a target: the graph must "
                    "be acyclic"
                )
            if q in self.targets and p != q:
                raise AssumptionError(
                    f"edge ({q}, {p}) leaves target mode {q}: target modes only have their "
                    "self-loop"
                )
        for q in self.targets:
            if (q, q) not in self.edges:
                raise AssumptionError(
                    f"target mode {q} needs a solver for its self-loop ({q}, {q})"
                )

    def successors(self, q: int) -> list[int]:
        return sorted(p for (a, p) in self.edges if a == q)

    def _find_cycle(self) -> list[int]:
        state: dict[int, int] = {}
        stack: list[int] = []

        def visit(q: int) -> list[int]:
            state[q] = 1
            stack.append(q)
            for p in self.successors(q):
                if p == q:
                    continue  # the target self-loops are part of S, not of the graph
                if state.get(p) == 1:
                    return stack[stack.index(p) :] + [p]
                if p not in state:
                    found = visit(p)
                    if found:
                        return found
            stack.pop()
            state[q] = 2
            return []

        for q in sorted(self.modes):
            if q not in state:
                found = visit(q)
                if found:
                    return found
        return []

    def _reaches_target(self, q: int) -> bool:
        seen, todo = set(), [q]
        while todo:
            a = todo.pop()
            if a in self.targets:
                return True
            if a in seen:
                continue
            seen.add(a)
            todo.extend(p for p in self.successors(a) if p != a)
        return False

    def _distances_to_targets(self) -> dict[int, int]:
        dist = {q: 0 for q in self.targets}
        changed = True
        while changed:
            changed = False
            for q, p in self.edges:
                if q != p and p in dist and dist.get(q, 1 << 30) > dist[p] + 1:
                    dist[q] = dist[p] + 1
                    changed = True
        return dist

    # -- the jump map ---------------------------------------------------------------------------
    def modes_containing(self, x: np.ndarray) -> list[int]:
        return [q for q in sorted(self.modes) if self.modes[q].region.contains(x)]

    def choose(self, x: np.ndarray, rng: np.random.Generator | None = None) -> Choice:
        """G's choice of (q', p') for state x; ``rng`` given: the seeded random rule."""
        candidates = self.modes_containing(x)
        if not candidates:
            raise AssumptionError(f"no mode's set contains x = {np.asarray(x).tolist()}")
        if rng is not None:
            q = int(candidates[int(rng.integers(len(candidates)))])
            succ = self.successors(q)
            return Choice(q, int(succ[int(rng.integers(len(succ)))]))
        targets = [q for q in candidates if q in self.targets]
        if targets:
            return Choice(targets[0], targets[0])
        q = min(candidates, key=lambda a: (self._distance[a], a))
        return Choice(q, self.choose_successor(q))

    def choose_successor(self, q: int) -> int:
        """The successor of q on a shortest walk to Q0 (ties: lowest label)."""
        return min((p for p in self.successors(q) if p != q), key=lambda b: (self._distance[b], b))

    def solver(self, q: int, p: int) -> OcpSolver:
        try:
            return self.edges[(q, p)]
        except KeyError:
            raise AssumptionError(f"({q}, {p}) is not an edge of the mode graph") from None


@dataclass(frozen=True, eq=False)
class DualModeSets:
    """The paper's sets (16): U1 = {xᵀPx > eps}, U2 = {xᵀPx < eps_bar}, 0 < eps < eps_bar."""

    P: np.ndarray
    eps: float
    eps_bar: float
    u1: Superlevel = field(init=False)
    u2: Sublevel = field(init=False)

    def __post_init__(self) -> None:
        if not (0 < self.eps < self.eps_bar):
            raise AssumptionError(
                f"need 0 < eps < eps_bar so that U1 ∪ U2 covers the space; got eps={self.eps!r}, "
                f"eps_bar={self.eps_bar!r}"
            )
        object.__setattr__(self, "u1", Superlevel(self.P, self.eps))
        object.__setattr__(self, "u2", Sublevel(self.P, self.eps_bar))
