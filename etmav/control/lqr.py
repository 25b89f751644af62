"""The LQR mode: gain, Riccati solution and the closed-form prediction of the regulated plant.

The OCP of the paper's target mode (IV-A, eq. 18-19) is the infinite-horizon LQR problem. Its
solution from x̂ is x*(τ) = exp((A − BK)τ) x̂, u*(τ) = −K x*(τ); along it V(x) = xᵀPx decreases,
so every prediction starting in the sublevel set {xᵀPx < c} stays in it and its input is bounded by
max over that ellipsoid of |Kx| = sqrt(c · K P⁻¹ Kᵀ) (per input channel).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from etmav.core.errors import AssumptionError

# The eigen-decomposition of A − BK serves the prediction when it is well conditioned; otherwise
# the matrix exponential is evaluated for each time (exact, slower).
_MAX_EIGVEC_CONDITION = 1e8


def _as_matrix(name: str, value: object, shape: tuple[int | None, int | None]) -> np.ndarray:
    m = np.atleast_2d(np.asarray(value, dtype=float))
    if m.ndim != 2 or any(s is not None and m.shape[i] != s for i, s in enumerate(shape)):
        want = "x".join("n" if s is None else str(s) for s in shape)
        raise ValueError(f"{name} must be a {want} matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite, got {m.tolist()}")
    return m


@dataclass(frozen=True, eq=False)
class LqrGain:
    """Solution of the LQR problem for (A, B, Q, R): u = −K x, with Riccati solution P, poles E."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray
    _eig: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(repr=False, default=None)

    @property
    def modal_form(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(V, λ, V⁻¹) with A − BK = V diag(λ) V⁻¹, or None where V is too ill-conditioned to use
        (then :meth:`predict` takes the matrix exponential)."""
        return self._eig

    @property
    def closed_loop(self) -> np.ndarray:
        """A − BK."""
        return np.asarray(self.A - self.B @ self.K, dtype=float)

    def input_bound(self, level: float) -> np.ndarray:
        """max |u_i| = max |K_i x| over the ellipsoid {xᵀPx ≤ level}, per input channel."""
        if not level > 0:
            raise ValueError(f"level must be > 0, got {level!r}")
        Pinv_Kt = np.linalg.solve(self.P, self.K.T)
        return np.asarray(np.sqrt(level * np.einsum("ij,ji->i", self.K, Pinv_Kt)), dtype=float)

    def check_input_constraint(self, level: float, max_input: float) -> None:
        """Raise AssumptionError unless every prediction from {xᵀPx < level} keeps
        |u| <= max_input."""
        bound = float(np.max(self.input_bound(level)))
        if bound > max_input:
            raise AssumptionError(
                f"LQR mode: inputs up to {bound:.6g} over the ellipsoid xᵀPx < {level:g}, "
                f"above the input limit {max_input:g}; shrink the level or weight the input more"
            )

    def predict(self, x_hat: np.ndarray, tau: float | np.ndarray) -> np.ndarray:
        """x*(τ) = exp((A − BK)τ) x̂: shape (n,) for scalar τ, (len(τ), n) for an array."""
        x_hat = np.asarray(x_hat, dtype=float)
        taus = np.asarray(tau, dtype=float)
        scalar = taus.ndim == 0
        taus = np.atleast_1d(taus)
        if self._eig is not None:
            vecs, lams, coeffs_basis = self._eig
            coeffs = coeffs_basis @ x_hat.astype(complex)
            out = (np.exp(np.outer(taus, lams)) * coeffs) @ vecs.T
            states = out.real
        else:
            acl = self.closed_loop
            import scipy.linalg  # noqa: PLC0415 - see _solve_care

            states = np.stack([scipy.linalg.expm(acl * s) @ x_hat for s in taus])
        return np.asarray(states[0] if scalar else states, dtype=float)

    def input(self, x_hat: np.ndarray, tau: float | np.ndarray) -> np.ndarray:
        """u*(τ) = −K x*(τ): shape (m,) for scalar τ, (len(τ), m) for an array."""
        return np.asarray(-(self.predict(x_hat, tau) @ self.K.T), dtype=float)


def lqr(A: object, B: object, Q: object, R: object) -> LqrGain:
    """K, P of the continuous-time LQR, with the prediction prepared: P from SciPy's Riccati
    solver (``solve_continuous_are``; python-control's ``lqr`` gives the same and is the tests'
    independent check: importing it costs 1.7 s against SciPy's 0.3 s on this project's 2-core
    VM, in every daemon and planner process)."""

    A_ = _as_matrix("A", A, (None, None))
    n = A_.shape[0]
    if A_.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A_.shape}")
    B_ = _as_matrix("B", B, (n, None))
    m = B_.shape[1]
    Q_ = _as_matrix("Q", Q, (n, n))
    R_ = _as_matrix("R", R, (m, m))
    if not np.allclose(Q_, Q_.T):
        raise ValueError(f"Q must be symmetric, got {Q_.tolist()}")
    if np.min(np.linalg.eigvalsh((Q_ + Q_.T) / 2)) < -1e-12:
        raise ValueError(f"Q must be positive semidefinite, got {Q_.tolist()}")
    if np.min(np.linalg.eigvalsh((R_ + R_.T) / 2)) <= 0:
        raise ValueError(f"R must be positive definite, got {R_.tolist()}")
    try:
        P = np.asarray(_solve_care(A_, B_, Q_, R_), dtype=float)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"LQR has no stabilising solution for these A, B, Q, R: {exc}") from exc
    K = np.asarray(np.linalg.solve(R_, B_.T @ P), dtype=float)
    E = np.linalg.eigvals(A_ - B_ @ K)
    if not np.all(np.real(E) < 0):
        raise ValueError(
            f"LQR gain does not stabilise: closed-loop poles {np.round(E, 6).tolist()} "
            "(Q must make every mode of A observable in the cost)"
        )
    if np.min(np.linalg.eigvalsh((P + P.T) / 2)) <= 0:
        raise ValueError("LQR Riccati solution P is not positive definite: weight every state in Q")
    acl = A_ - B_ @ K
    lams, vecs = np.linalg.eig(acl)
    eig = None
    if np.linalg.cond(vecs) < _MAX_EIGVEC_CONDITION:
        eig = (vecs, lams, np.linalg.inv(vecs))
    return LqrGain(A_, B_, Q_, R_, K, P, E, eig)


def _solve_care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The continuous-time algebraic Riccati equation's stabilising solution (SciPy). SciPy's
    linear algebra is imported here, on the first gain asked for, not with the module: it is
    half a second of every start, and a config error must be told before that (measured: 1.2 s
    to refuse a bad config with it imported first)."""
    import scipy.linalg  # noqa: PLC0415 - deferred on purpose

    return np.asarray(scipy.linalg.solve_continuous_are(A, B, Q, R))
