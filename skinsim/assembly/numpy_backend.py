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

from .kernel_api import StepBounds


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


def flat_slots(asm):
    """(E, 3nn·3nn) csr slot of every element-matrix entry, local order (a, c, b, k); built once."""
    if asm._emap is None:
        nn, E = asm._t.shape
        s0 = np.transpose(asm._block_slot, (2, 0, 1)).astype(np.int64)  # (E, a, b)
        rs = asm._row_stride[asm._t].T.astype(np.int64)  # (E, a)
        c = np.arange(3)
        emap = (
            s0[:, :, None, :, None]
            + rs[:, :, None, None, None] * c[None, None, :, None, None]
            + c[None, None, None, None, :]
        )
        asm._emap = np.ascontiguousarray(emap.reshape(E, -1).astype(asm.indices.dtype))
    return asm._emap


def tangent(asm, F, project, want_force):
    """``(f or None, csr data)``: the element stiffness blocks ``V0 Gᵀ A G`` summed into the CSR slots."""
    P = np.empty_like(F) if want_force else None
    data = np.zeros(asm.nnz)
    emap = flat_slots(asm)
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


def strain_rate(F, Fdot):
    """Frobenius norm of the Green-strain rate sym(Fᵀ Ḟ) per element (E,), 1/s: zero for rigid motion.

    ``F``, ``Fdot`` (3, d, E) — or (3, d, E, q) at the quadrature points of a P2 tet, giving (E, q).
    The compiled :func:`skinsim._kernels.element_pass` computes the same sums in the same order
    (sequential, from zero), so both give the same bits.
    """
    E_dot = np.einsum("ki...,kj...->ij...", F, Fdot)
    E_dot = 0.5 * (E_dot + np.swapaxes(E_dot, 0, 1))
    return np.sqrt(np.einsum("ij...,ij...->...", E_dot, E_dot))


def step_bounds(moduli, rate, density, size, cfl, max_strain_step):
    """The step bounds of every element, reduced: a :class:`~.kernel_api.StepBounds`.

    ``moduli`` (E,) current P-wave moduli, ``rate`` (E,) Green-strain-rate norms, ``density`` (E,)
    and ``size`` (E,) the elements' densities and CFL lengths, all in one element order (the index
    of the limiting element is in that order). ``c = sqrt(max(M, 0) / ρ)``, ``dt_cfl = cfl h / c``
    (∞ where ``c`` is not > 0), ``dt_rate = ε_max / |ε̇|`` (∞ where the rate is not > 0); docs/design.md 2.6.
    """
    speed = np.sqrt(np.maximum(moduli, 0.0) / density)
    with np.errstate(divide="ignore"):
        dt_cfl = np.where(speed > 0, cfl * size / np.maximum(speed, 1e-300), np.inf)
        dt_rate = np.where(rate > 0, max_strain_step / np.maximum(rate, 1e-300), np.inf)
    i_cfl = int(np.argmin(dt_cfl))
    return StepBounds(float(dt_cfl[i_cfl]), float(dt_rate.min()), i_cfl, float(speed.max()))


def force_and_step_bounds(asm, x, v, rest, density, size, cfl, max_strain_step):
    """``(f, StepBounds)`` the slow way, for any assembler about ``rest``: its force pass with the wave
    moduli, then ``F`` and ``Ḟ`` (``deformation_gradient`` of x and of v: F is linear in the nodal
    values) for the strain rate, in mesh element order (the fused assembler's numpy backend, the
    scikit-fem assembler)."""
    f, fields = asm.force(x, rest, wave_moduli=True)
    assert fields.wave_moduli is not None  # asked for above
    rate = strain_rate(asm.deformation_gradient(x), asm.deformation_gradient(v))
    return f, step_bounds(fields.wave_moduli, rate, density, size, cfl, max_strain_step)


def rest_measures(asm, Dm):
    """``G``, ``V0`` and the minimum heights of rest matrices ``Dm`` (d, d, E) (mesh order) into the
    assembler (internal order); returns the number of singular ``Dm`` (then nothing is written)."""
    Dmb = np.moveaxis(Dm[:, :, asm._perm], -1, 0)
    det = np.linalg.det(Dmb)
    scale = np.prod(np.linalg.norm(Dmb, axis=1), axis=1)
    bad = int(np.count_nonzero(~(np.abs(det) > 1e-14 * scale)))
    if not bad:
        inv = np.linalg.inv(Dmb)
        asm._G[...] = np.einsum("eKJ,Ka->Jae", inv, asm._dphi)
        asm._V0[...] = np.abs(det) / math.factorial(asm.dim)
        asm._hmin[...] = 1.0 / np.sqrt(np.max(np.sum(asm._G**2, axis=0), axis=0))
    return bad


def singular_rests(Dm):
    """The elements whose rest ``Dm`` (d, d, E) is singular: ``|det| <= 1e-14`` of its column norms' product."""
    Dmb = np.moveaxis(Dm, -1, 0)
    det = np.linalg.det(Dmb)
    scale = np.prod(np.linalg.norm(Dmb, axis=1), axis=1)
    return np.flatnonzero(~(np.abs(det) > 1e-14 * scale))
