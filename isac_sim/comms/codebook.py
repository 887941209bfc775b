"""Steering vectors of a uniform planar array and its DFT beam codebook.

The array lies in its local y-z plane with boresight +x (:class:`~isac_sim.scenario.ArrayConfig`,
Sionna's ``PlanarArray`` layout and order: element ``m = j·rows + i`` at row ``i``, column ``j``,
local position ``λ·(0, d·(j − (cols−1)/2), −d·(i − (rows−1)/2))`` with ``d`` the spacing in
wavelengths). A plane wave leaving (or arriving) along the
local unit direction ``k = (k_x, k_y, k_z)`` has the element phases

    a_m(k) = exp(j·2π·(k_y·y_m + k_z·z_m)),    y_m, z_m in wavelengths,

the convention of Sionna's synthetic arrays (``exp(j 2π/λ r·k)``). A beam is a unit-norm weight
vector ``w (M,)``; the field it sends along ``k`` is ``a(k)ᵀ w``, so ``w = conj(a(k₀))/√M``
points at ``k₀`` with the array gain ``|a(k₀)ᵀ w|² = M``.

The DFT codebook samples the directional cosines ``(u_y, u_z) = (k_y, k_z)`` on the grid of the
array's DFT beams, spaced ``1/(N·d·O)`` for ``N`` elements along the axis and oversampling
``O`` (orthogonal beams for ``O = 1``), centred on boresight; beams outside the visible region
``u_y² + u_z² ≤ 1`` point nowhere and are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def element_coords(rows: int, cols: int, spacing_wavelengths: float) -> np.ndarray:
    """Return ``(M, 2)`` local ``(y, z)`` element positions [wavelengths] in Sionna's order
    (column by column: ``m = j·rows + i``, as ``PlanarArray``'s Dr.Jit meshgrid)."""
    d = spacing_wavelengths
    ii, jj = np.meshgrid(np.arange(rows), np.arange(cols), indexing="xy")
    y = d * (jj.ravel() - (cols - 1) / 2)
    z = -d * (ii.ravel() - (rows - 1) / 2)
    return np.stack([y, z], -1)


def steering(coords: np.ndarray, k_local: np.ndarray) -> np.ndarray:
    """Return the element phases ``a (..., M)`` for local unit directions ``k_local (..., 3)``.

    ``coords (M, 2)`` from :func:`element_coords`; only ``k_y``, ``k_z`` matter.
    """
    k = np.asarray(k_local, dtype=float)
    phase = 2 * np.pi * (k[..., 1:2] * coords[:, 0] + k[..., 2:3] * coords[:, 1])
    return np.exp(1j * phase)


@dataclass(frozen=True)
class Codebook:
    """A DFT codebook: ``weights (C, M)`` unit-norm beams, ``u (C, 2)`` their ``(u_y, u_z)``
    pointing directions (directional cosines in the array frame)."""

    weights: np.ndarray
    u: np.ndarray

    @property
    def size(self) -> int:
        return self.weights.shape[0]


def dft_axis(n: int, spacing_wavelengths: float, oversampling: int) -> np.ndarray:
    """Return the DFT beams' directional cosines along one array axis of ``n`` elements.

    ``n·O`` beams spaced ``1/(n·d·O)``, symmetric about boresight; those with ``|u| > 1`` (only
    for spacings above half a wavelength) are dropped. One element: the single beam ``u = 0``.
    """
    if n == 1:
        return np.zeros(1)
    m = n * oversampling
    u = (np.arange(m) - (m - 1) / 2) / (n * spacing_wavelengths * oversampling)
    return u[np.abs(u) <= 1.0 + 1e-12]


def dft_codebook(rows: int, cols: int, spacing_wavelengths: float,
                 oversampling: tuple[int, int] = (1, 1)) -> Codebook:
    """Return the visible beams of the 2-D DFT codebook of a ``rows × cols`` array.

    ``oversampling = (O_rows, O_cols)``. Beams are ordered row-major over ``(u_z, u_y)``.
    """
    uz = dft_axis(rows, spacing_wavelengths, oversampling[0])
    uy = dft_axis(cols, spacing_wavelengths, oversampling[1])
    UZ, UY = np.meshgrid(uz, uy, indexing="ij")
    u = np.stack([UY.ravel(), UZ.ravel()], -1)
    u = u[np.sum(u ** 2, -1) <= 1.0 + 1e-12]
    k = np.concatenate([np.sqrt(np.maximum(1.0 - np.sum(u ** 2, -1, keepdims=True), 0.0)), u], -1)
    coords = element_coords(rows, cols, spacing_wavelengths)
    w = np.conj(steering(coords, k)) / np.sqrt(rows * cols)
    return Codebook(weights=w, u=u)


def best_beam_towards(codebook: Codebook, coords: np.ndarray, k_local: np.ndarray) -> np.ndarray:
    """Return the index of the beam with the largest array gain ``|a(k)ᵀ w|²`` along each
    local direction ``k_local (..., 3)`` (shape ``(...)``)."""
    gain = np.abs(steering(coords, k_local) @ codebook.weights.T) ** 2
    return np.argmax(gain, axis=-1)
