"""Brute-force grid posteriors on small problems: the exact references for the tests.

Everything here evaluates the same vectorised NLL as the solver (``problem.nll``) on regular grids in
the right-perturbation tangent space around a pose, in chunks, with no optimisation at all:

- :func:`grid_map`: the lowest NLL on a 6-D grid around a pose (the MAP reference);
- :func:`grid_yaw_posterior`: for each of the 72 yaw bins ``X Rz(5k deg)``, the NLL integrated over a
  5-D grid of the other tangent directions (trapezoid rule, log-sum-exp), normalised: the marginal
  yaw posterior the solver's Laplace approximation is compared with.

Costs grow as points^dims: keep ``points`` at 5-7 (a few seconds for three views).
"""

from __future__ import annotations

import itertools

import numpy as np

from fusion.lie import exp_se3_batch, rot_z_batch

__all__ = ["tangent_grid", "grid_nll", "grid_map", "grid_yaw_posterior"]

_OTHER = np.array([0, 1, 3, 4, 5])


def tangent_grid(half_widths: np.ndarray, points: int) -> np.ndarray:
    """(points^d, d) regular grid over [-half_widths, half_widths] (``points`` odd keeps the centre)."""
    axes = [np.linspace(-h, h, points) for h in np.asarray(half_widths, dtype=np.float64)]
    return np.array(list(itertools.product(*axes)))


def grid_nll(problem: object, poses: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """``problem.nll`` over many poses (N, 4, 4), in chunks to bound memory."""
    out = np.empty(poses.shape[0])
    for s in range(0, poses.shape[0], chunk):
        out[s : s + chunk] = problem.nll(poses[s : s + chunk])  # type: ignore[attr-defined]
    return out


def grid_map(
    problem: object, center: np.ndarray, half_widths: np.ndarray, points: int = 7
) -> tuple[np.ndarray, float]:
    """The grid pose with the lowest NLL around ``center`` (4, 4), and that NLL.

    Args:
        problem: anything with a vectorised ``nll(poses (N, 4, 4)) -> (N,)``.
        center: (4, 4) the grid centre. half_widths: (6,) tangent half-widths (rad, m).
    """
    xi = tangent_grid(half_widths, points)
    poses = np.asarray(center)[None] @ exp_se3_batch(xi)
    nll = grid_nll(problem, poses)
    k = int(np.argmin(nll))
    return poses[k], float(nll[k])


def grid_yaw_posterior(
    problem: object,
    world_from_object: np.ndarray,
    other_half_widths: np.ndarray,
    points: int = 5,
    bins: int = 72,
) -> np.ndarray:
    """(bins,) marginal posterior of ``X Rz(2 pi k / bins)`` by brute-force integration.

    For each bin the other five tangent directions ([omega_x, omega_y, v_x, v_y, v_z]) are summed over
    a ``points``^5 grid of half-widths ``other_half_widths`` around ``X Rz(psi_k)``.
    """
    xi5 = tangent_grid(other_half_widths, points)
    xi = np.zeros((xi5.shape[0], 6))
    xi[:, _OTHER] = xi5
    local = exp_se3_batch(xi)
    base = np.asarray(world_from_object)[None] @ rot_z_batch(2.0 * np.pi * np.arange(bins) / bins)
    logp = np.empty(bins)
    for k in range(bins):
        nll = grid_nll(problem, base[k][None] @ local)
        logp[k] = np.logaddexp.reduce(-nll)
    p = np.exp(logp - logp.max())
    return p / p.sum()
