"""Steady-state Riccati design (Eqs. 31–32) and output gains (Eqs. 42–43)."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def care(A: np.ndarray, B: np.ndarray, Qx: np.ndarray, R: np.ndarray) -> np.ndarray:
    """P_ss of AᵀP + PA − PBR⁻¹BᵀP + Qx = 0 (Eq. 31 with Qx = CᵀQC), symmetrised."""
    P = sla.solve_continuous_are(A, B, Qx, R)
    return 0.5 * (P + P.T)


def care_residual(A, B, Qx, R, P) -> float:
    """‖AᵀP + PA − PBR⁻¹BᵀP + Qx‖_F relative to the size of its terms."""
    BtP = B.T @ P
    terms = [A.T @ P, P @ A, BtP.T @ np.linalg.solve(R, BtP), Qx]
    res = terms[0] + terms[1] - terms[2] + terms[3]
    return float(np.linalg.norm(res) / max(sum(np.linalg.norm(t) for t in terms), 1e-300))


def state_gain(B: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """K = R⁻¹BᵀP, so that u = −K x (Eq. 33 without the time-varying terms)."""
    return np.linalg.solve(R, B.T @ P)


def output_gain(K: np.ndarray, C: np.ndarray) -> np.ndarray:
    """g with u = g·(e, ė): g = −K C⁻¹ (Eq. 42–43). C must be square (as many gauges as modes);
    otherwise the least-squares inverse is used and the result is only an approximation."""
    if C.shape[0] == C.shape[1]:
        return -np.linalg.solve(C.T, K.T).T
    return -K @ np.linalg.pinv(C)
