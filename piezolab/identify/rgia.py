"""Recursive generalised identification algorithm, RGIA (XT eq. 11–14, 17, 18).

For a model linear in its parameters, ``z(k) = hᵀ(k) θ + v(k)``, one RGIA step is

.. math::

    e(k) &= z(k) - h^T(k)\\,\\hat\\theta(k-1)                                   && (17)\\\\
    \\gamma(k) &= \\gamma(k-1) + \\rho(k)\\,[e^2(k) - \\gamma(k-1)]                && (14)\\\\
    K(k) &= \\frac{P(k-1)\\,h(k)}{h^T(k) P(k-1) h(k) + \\mu(k)\\gamma(k)}             && (12)\\\\
    \\hat\\theta(k) &= \\hat\\theta(k-1) + K(k)\\,e(k)                              && (11)\\\\
    P(k) &= \\frac{1}{\\mu(k)} [I - K h^T] P(k-1) [I - K h^T]^T + K \\gamma(k) K^T   && (13)

with the convergence factor and forgetting factor of eq. 18,

.. math:: \\rho(k) = (k+1)^{-\\xi/\\xi_0}, \\qquad \\mu(k) = \\frac{\\rho(k-1)}{\\rho(k)}\\,[1 - \\rho(k)].

Reading of the order of operations: e(k) only needs θ(k−1), so γ(k) (eq. 14) is known
before K(k) (eq. 12), which uses it. Eq. 13 is the Joseph form of the covariance update
for a measurement-noise variance μγ, divided by the forgetting factor μ:
(1/μ)·{[I − Khᵀ]P[I − Khᵀ]ᵀ + K(μγ)Kᵀ}; it stays symmetric positive definite in
floating point, which the short form (1/μ)[I − Khᵀ]P does not guarantee.
ξ/ξ0 = 1 gives ρ = 1/(k+1) and μ ≡ 1 (no forgetting; γ the running mean of e²);
ξ/ξ0 < 1 forgets: μ(k) < 1, increasingly close to 1 as k grows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def convergence_factor(k: int | np.ndarray, xi_ratio: float) -> np.ndarray | float:
    """ρ(k) = (k+1)^(−ξ/ξ0) (XT eq. 18)."""
    return (np.asarray(k, dtype=np.float64) + 1.0) ** (-xi_ratio)


def forgetting_factor(k: int | np.ndarray, xi_ratio: float) -> np.ndarray | float:
    """μ(k) = ρ(k−1)/ρ(k)·(1 − ρ(k)) (XT eq. 18); k ≥ 1."""
    rho_k = convergence_factor(k, xi_ratio)
    return convergence_factor(np.asarray(k) - 1, xi_ratio) / rho_k * (1.0 - rho_k)


@dataclass
class RGIAState:
    """θ(k), P(k), γ(k) after step k (k = 0: the initial values)."""

    theta: np.ndarray
    P: np.ndarray
    gamma: float
    k: int = 0

    @classmethod
    def initial(cls, n_params: int, *, p0: float = 1e6, gamma0: float = 0.01,
                theta0: float = 0.01) -> "RGIAState":
        """XT 5.1's start: P(0) = p0·I, γ(0) = gamma0, θ(0) = theta0·(1, …, 1)."""
        return cls(np.full(n_params, float(theta0)), p0 * np.eye(n_params), float(gamma0), 0)

    def copy(self) -> "RGIAState":
        return RGIAState(self.theta.copy(), self.P.copy(), self.gamma, self.k)


def rgia_step(state: RGIAState, h: np.ndarray, z: float, xi_ratio: float) -> float:
    """Advance ``state`` from step k−1 to k with regressor h(k) and target z(k), in place.

    Returns the a-priori error e(k) = z(k) − hᵀ(k) θ(k−1).
    """
    k = state.k + 1
    P = state.P
    e = float(z - h @ state.theta)
    rho = float(convergence_factor(k, xi_ratio))
    mu = float(forgetting_factor(k, xi_ratio))
    gamma = state.gamma + rho * (e * e - state.gamma)
    Ph = P @ h
    K = Ph / (h @ Ph + mu * gamma)
    A = np.eye(len(h)) - np.outer(K, h)
    state.P = (A @ P @ A.T) / mu + gamma * np.outer(K, K)
    state.theta = state.theta + K * e
    state.gamma = gamma
    state.k = k
    return e
