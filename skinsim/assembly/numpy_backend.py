"""The numpy backend of the fused assembler: the vectorized :mod:`skinsim.materials` (one batched SVD
per material group) and an ``np.bincount`` scatter through the assembler's slot map.

Functions of a :class:`~skinsim.assembly.fused.FusedAssembler` (its rest gradients ``_G``, measures
``_V0``, connectivity ``_t``, material groups) and of ``F`` (3, d, E) in its internal element order;
used when numba is not installed or for a material the compiled kernels do not know.
"""

from __future__ import annotations

import math

import numpy as np

from skinsim.diagonalize import svd_invertible


def force(asm, F):
    """(P (3, d, E), stretches (d, E), energy) from the vectorized materials, one SVD."""
    U, S, V = svd_invertible(F)
    P = np.empty_like(F)
    psi = np.empty(asm.nelems)
    for m, idx in zip(asm.materials, asm._groups, strict=True):
        if idx.size:
            Sg = S[:, idx]
            P[..., idx] = np.einsum("ian,an,Jan->iJn", U[..., idx], m.dpsi(Sg), V[..., idx])
            psi[idx] = m.psi(Sg)
    return P, S, float(np.dot(asm._V0, psi))


def scatter_force(asm, P):
    """The nodal force (3, N) of first Piola-Kirchhoff stresses P (3, d, E): ``−Σ V0 P ∇φ`` per node."""
    fe = -asm._V0 * np.einsum("iJe,Jae->iae", P, asm._G)
    t = asm._t.ravel()
    return np.stack([np.bincount(t, weights=fe[i].ravel(), minlength=asm.nnodes) for i in range(3)])


def tangent(asm, F, project, want_force):
    """``(f or None, csr data)``: the element stiffness blocks ``V0 Gᵀ A G`` summed into the CSR slots."""
    P = np.empty_like(F) if want_force else None
    data = np.zeros(asm.nnz)
    emap = asm._flat_slots()
    for m, idx in zip(asm.materials, asm._groups, strict=True):
        if not idx.size:
            continue
        Pg, A = m.stress_and_tangent(F[..., idx], project)
        if want_force:
            P[..., idx] = Pg
        G = asm._G[..., idx]
        GA = np.einsum("Jae,iJkLe->eaikL", G, A, optimize=True)
        Ke = np.einsum("eaikL,Lbe,e->eaibk", GA, G, asm._V0[idx], optimize=True)
        data += np.bincount(emap[idx].ravel(), weights=Ke.ravel(), minlength=asm.nnz)
    f = scatter_force(asm, P) if want_force else None
    return f, data


def wave_moduli(asm, F):
    """The current P-wave modulus of every element (E,), internal order."""
    out = np.empty(asm.nelems)
    for m, idx in zip(asm.materials, asm._groups, strict=True):
        if idx.size:
            out[idx] = m.wave_modulus(F[..., idx])
    return out


def element_energies(materials, index, Ds, Dm):
    """``V0(Dm) Ψ(Ds Dm⁻¹)`` (m,), J, of elements with edge matrices Ds (3, d, m), rest matrices Dm
    (d, d, m) and materials ``materials[index]`` (the vectorized materials; shared by both assemblers)."""
    d = Dm.shape[0]
    Dmb = np.moveaxis(Dm, -1, 0)
    F = np.moveaxis(np.moveaxis(Ds, -1, 0) @ np.linalg.inv(Dmb), 0, -1)
    V0 = np.abs(np.linalg.det(Dmb)) / math.factorial(d)
    psi = np.empty(Dm.shape[-1])
    for k, material in enumerate(materials):
        sel = index == k
        if sel.any():
            psi[sel] = material.energy(F[:, :, sel])
    return V0 * psi
