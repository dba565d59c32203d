"""The material base: :class:`Material` (the diagonal-space algebra every model shares), its errors,
the parameter conversions and the smooth hinge, and the defaults of the biphasic parameters.

A model gives only its per-stretch ``f, f', f''`` and volumetric ``g, g', g''``; :class:`Material`
turns them into energy, first Piola–Kirchhoff stress, (projected) tangent and wave modulus in ``F``
space, from one invertible SVD (:mod:`skinsim.diagonalize`). The phases are in
:mod:`skinsim.materials.phases`, the models in :mod:`~skinsim.materials.volumetric` and
:mod:`~skinsim.materials.membrane`.
"""

from abc import ABC, abstractmethod
from dataclasses import fields
from math import isfinite
from typing import ClassVar

import numpy as np

from ..diagonalize import svd_invertible

# Below this gap between two stretches the divided difference f'(a) - f'(b) / (a - b) loses digits to
# cancellation; f'' at the midpoint is then the better value (error ~ f''' gap², not eps/gap).
_DIFFERENCE_TOL = 1e-6
# Smallest magnitude of σi + σj (and of σj for the membrane normal modes) used as a denominator; the
# pair moduli of the co-rotated family do blow up there (a truly singular point), this keeps them finite.
_DENOMINATOR_MIN = 1e-8


class MaterialError(ValueError):
    """An invalid material parameter; the message names the parameter and its allowed range."""


def lame(youngs_modulus, poisson_ratio):
    """Lamé parameters ``(mu, lam)`` in Pa from Young's modulus (Pa) and Poisson's ratio (3D).

    ``mu = E / (2 (1 + nu))``, ``lam = E nu / ((1 + nu) (1 - 2 nu))``.
    """
    E, nu = youngs_modulus, poisson_ratio
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


def lame_plane_stress(youngs_modulus, poisson_ratio):
    """Plane-stress Lamé parameters ``(mu, lam)`` in Pa (per unit thickness) for membranes.

    ``mu = E / (2 (1 + nu))``, ``lam = E nu / (1 - nu²)``: eliminating the out-of-plane strain under
    zero normal stress. Multiply by the thickness for moduli per unit rest area (N/m).
    """
    E, nu = youngs_modulus, poisson_ratio
    return E / (2.0 * (1.0 + nu)), E * nu / (1.0 - nu * nu)


def hinge(d, w, derivative=0):
    """Smooth C² hinge ``h(d)`` (or its first or second derivative) of transition width ``w > 0``.

    ::

        h(d)   = 0                   d <= 0
               = d³ / (3 w)          0 < d <= w
               = d² - w d + w²/3     d > w
        h'(d)  = 0 | d²/w | 2d - w
        h''(d) = 0 | 2d/w | 2

    Past the band ``h`` is the quadratic ``(d - w/2)² + w²/12``, so a stiff phase ``μb h`` adds a
    modulus ``2 μb``; as ``w → 0`` it becomes the sharp two-phase hinge ``max(d, 0)²``.

    Parameters
    ----------
    d : array_like
        Distance past the threshold (dimensionless strain).
    w : float
        Transition width (same units as ``d``), > 0.
    derivative : {0, 1, 2}
        Which derivative to return.
    """
    d = np.maximum(np.asarray(d, dtype=float), 0.0)
    band = d <= w
    if derivative == 0:
        return np.where(band, d**3 / (3.0 * w), d * d - w * d + w * w / 3.0)
    if derivative == 1:
        return np.where(band, d * d / w, 2.0 * d - w)
    if derivative == 2:
        return np.where(band, 2.0 * d / w, 2.0)
    raise ValueError(f"derivative must be 0, 1 or 2, got {derivative!r}")


def _safe_denominator(x):
    """``x`` pushed away from zero to ±_DENOMINATOR_MIN, keeping its sign (+ at exactly 0)."""
    return np.where(np.abs(x) < _DENOMINATOR_MIN, np.where(x < 0, -_DENOMINATOR_MIN, _DENOMINATOR_MIN), x)


def _divided_difference(df, d2f, a, b):
    """``(df(a) - df(b)) / (a - b)``, falling back to ``d2f`` at the midpoint when ``a ≈ b``."""
    gap = a - b
    close = np.abs(gap) <= _DIFFERENCE_TOL * (1.0 + np.abs(a) + np.abs(b))
    quotient = (df(a) - df(b)) / np.where(close, 1.0, gap)
    return np.where(close, d2f(0.5 * (a + b)), quotient)


# Validation of user parameters: name -> (test, allowed range as stated in the message, unit).
_RULES = {
    "youngs_modulus": (lambda v: v > 0, "> 0", "Pa"),
    "poisson_ratio": (lambda v: -1.0 < v < 0.5, "in the open interval (-1, 0.5)", ""),
    "density": (lambda v: v > 0, "> 0", "kg/m^3"),
    "thickness": (lambda v: v > 0, "> 0", "m"),
    "stiffening": (lambda v: v >= 0, ">= 0", "dimensionless ratio"),
    "volume_stiffening": (lambda v: v >= 0, ">= 0 (or None to use stiffening)", "dimensionless ratio"),
    "stretch_threshold": (lambda v: v >= 0, ">= 0", "strain"),
    "volume_threshold": (lambda v: v >= 0, ">= 0", "volume strain"),
    "transition_width": (lambda v: v > 0, "> 0", "strain"),
}


class Material(ABC):
    """Base class of the separable isotropic models ``Ψ(σ) = Σ f(σi) + g(J)``.

    Subclasses are frozen dataclasses of user parameters and implement ``_f, _df, _d2f`` (per
    stretch) and ``_g, _dg, _d2g`` (of ``J``); they may override ``_df_difference`` and ``_df_sum``
    with exact forms. Everything public is here.

    Attributes
    ----------
    dim : int
        3 for tets (``F`` is 3×3), 2 for membranes (``F`` is 3×2).
    mu, lam : float
        Lamé parameters of the soft phase: Pa (3D) or N/m (membranes, plane stress × thickness).
    density : float
        Mass density, kg/m³.
    """

    dim: ClassVar[int] = 3

    # ---------------------------------------------------------------- parameters
    def __post_init__(self):
        name = type(self).__name__
        for field in fields(self):
            value = getattr(self, field.name)
            if field.name not in _RULES or value is None:
                continue
            test, allowed, unit = _RULES[field.name]
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise MaterialError(
                    f"{name}: {field.name} must be a real number {allowed}, got {value!r}") from None
            if not (isfinite(number) and test(number)):
                unit = f" [{unit}]" if unit else ""
                raise MaterialError(f"{name}: {field.name}{unit} must be {allowed}, got {value!r}")
        self._check_parameters()

    def _check_parameters(self):  # noqa: B027 - an optional hook: most models check nothing more
        """Checks that involve several parameters (hook for subclasses)."""

    @property
    def mu(self):
        """Shear modulus (second Lamé parameter) of the soft phase, Pa."""
        return lame(self.youngs_modulus, self.poisson_ratio)[0]

    @property
    def lam(self):
        """First Lamé parameter of the soft phase, Pa."""
        return lame(self.youngs_modulus, self.poisson_ratio)[1]

    @classmethod
    def _young_from_lame(cls, mu, lam, kw):
        if not (isfinite(mu) and mu > 0):
            raise MaterialError(f"{cls.__name__}.from_lame: mu [Pa] must be > 0, got {mu!r}")
        if not (isfinite(lam) and lam > -2.0 * mu / 3.0):
            raise MaterialError(
                f"{cls.__name__}.from_lame: lam [Pa] must be > -2 mu / 3 (Poisson ratio > -1), "
                f"got {lam!r}")
        return mu * (3.0 * lam + 2.0 * mu) / (lam + mu), lam / (2.0 * (lam + mu))

    @classmethod
    def from_lame(cls, mu, lam, **kw):
        """Build from the soft-phase Lamé parameters instead of ``(E, nu)``.

        ``mu``, ``lam`` are in the units of ``mat.mu``, ``mat.lam`` (Pa; N/m for membranes, which then
        need ``thickness=`` among ``kw``); ``kw`` are the other constructor arguments. The result has
        ``mat.mu == mu`` and ``mat.lam == lam`` up to round-off (exactly ``lam == 0`` for ``lam=0``).
        """
        E, nu = cls._young_from_lame(float(mu), float(lam), kw)
        return cls(youngs_modulus=E, poisson_ratio=nu, **kw)

    # ---------------------------------------------------------------- model hooks
    @abstractmethod
    def _f(self, s):
        """Per-stretch energy ``f(σ)``."""

    @abstractmethod
    def _df(self, s):
        """``f'(σ)``."""

    @abstractmethod
    def _d2f(self, s):
        """``f''(σ)``."""

    @abstractmethod
    def _g(self, J):
        """Volumetric energy ``g(J)``."""

    @abstractmethod
    def _dg(self, J):
        """``g'(J)``."""

    @abstractmethod
    def _d2g(self, J):
        """``g''(J)``."""

    def _df_difference(self, a, b):
        """``(f'(a) - f'(b)) / (a - b)``, robust as ``a → b``."""
        return _divided_difference(self._df, self._d2f, a, b)

    def _df_sum(self, a, b):
        """``(f'(a) + f'(b)) / (a + b)`` with a safe signed denominator."""
        return (self._df(a) + self._df(b)) / _safe_denominator(a + b)

    # ---------------------------------------------------------------- diagonal space
    def _check_stretches(self, S):
        S = np.asarray(S, dtype=float)
        if S.ndim < 1 or S.shape[0] != self.dim:
            raise ValueError(f"stretches must have shape ({self.dim}, ...), got {S.shape}")
        return S

    def _cofactors(self, S):
        """``J`` and ``c_i = ∂J/∂σi`` (products of the other stretches; no division by σ)."""
        if self.dim == 3:
            c = np.stack([S[1] * S[2], S[0] * S[2], S[0] * S[1]])
            return S[0] * c[0], c
        return S[0] * S[1], np.stack([S[1], S[0]])

    def _pairs(self, S):
        """``(i, j, σk)`` for each pair: σk the third stretch (1 for membranes), ``∂²J/∂σi∂σj``."""
        if self.dim == 3:
            return [(0, 1, S[2]), (0, 2, S[1]), (1, 2, S[0])]
        return [(0, 1, 1.0)]

    def psi(self, S):
        """Energy density ``Ψ(σ)`` (J/m³; J/m² for membranes) from stretches ``S`` of shape (dim, ...)."""
        S = self._check_stretches(S)
        J, _ = self._cofactors(S)
        return self._f(S).sum(axis=0) + self._g(J)

    def dpsi(self, S):
        """Principal stresses ``ψi = ∂Ψ/∂σi = f'(σi) + g'(J) ∂J/∂σi``, shape (dim, ...), Pa (N/m)."""
        S = self._check_stretches(S)
        J, c = self._cofactors(S)
        return self._df(S) + self._dg(J) * c

    def d2psi(self, S):
        """Hessian ``∂²Ψ/∂σi∂σj = δij f''(σi) + g''(J) ci cj + (1 - δij) g'(J) σk``, (dim, dim, ...)."""
        S = self._check_stretches(S)
        J, c = self._cofactors(S)
        dg, d2g = self._dg(J), self._d2g(J)
        H = d2g * c[:, None] * c[None, :]
        for a in range(self.dim):
            H[a, a] += self._d2f(S[a])
        for i, j, sk in self._pairs(S):
            H[i, j] += dg * sk
            H[j, i] += dg * sk
        return H

    def _pair_moduli(self, S):
        """Eigenvalues of the pair blocks, ``(ψi − ψj)/(σi − σj)`` and ``(ψi + ψj)/(σi + σj)``."""
        J, _ = self._cofactors(S)
        dg = self._dg(J)
        symmetric, rotational = [], []
        for i, j, sk in self._pairs(S):
            symmetric.append(self._df_difference(S[i], S[j]) - dg * sk)
            rotational.append(self._df_sum(S[i], S[j]) + dg * sk)
        return np.stack(symmetric), np.stack(rotational)

    def _normal_moduli(self, S, dpsi):
        """Membrane out-of-plane eigenvalues ``ψj / σj`` (σj ≥ 0 for the thin SVD)."""
        return dpsi / _safe_denominator(S)

    # ---------------------------------------------------------------- F space
    def _decompose(self, F):
        F = np.asarray(F, dtype=float)
        if F.ndim < 2 or F.shape[:2] != (3, self.dim):
            raise ValueError(f"{type(self).__name__}: F must have shape (3, {self.dim}, ...), "
                             f"got {F.shape}")
        batch = F.shape[2:]
        U, S, V = svd_invertible(F.reshape(3, self.dim, -1))
        return batch, U, S, V

    def energy(self, F):
        """Energy density ``Ψ(F)`` per unit rest volume (J/m³; J/m² for membranes), shape (...)."""
        batch, _, S, _ = self._decompose(F)
        return self.psi(S).reshape(batch)

    def stress(self, F):
        """First Piola–Kirchhoff stress ``P = U diag(ψ) Vᵀ``, shape (3, dim, ...), Pa (N/m)."""
        batch, U, S, V = self._decompose(F)
        P = np.einsum("ian,an,Jan->iJn", U, self.dpsi(S), V)
        return P.reshape((3, self.dim) + batch)

    def tangent(self, F, project=True):
        """Tangent ``A[i, J, k, L] = ∂P_iJ / ∂F_kL``, shape (3, dim, 3, dim, ...), Pa (N/m).

        With ``project=True`` every diagonal-space block is clamped to be positive semidefinite, so
        the result is symmetric (``A_iJkL = A_kLiJ``) and PSD per point (for implicit solves and CG).
        ``project=False`` gives the exact Hessian of :meth:`energy` (finite-difference tests).
        """
        return self.stress_and_tangent(F, project)[1]

    def stress_and_tangent(self, F, project=True):
        """``(P, A)`` as :meth:`stress` and :meth:`tangent`, from one SVD."""
        batch, U, S, V = self._decompose(F)
        dim, n = self.dim, S.shape[-1]
        dpsi = self.dpsi(S)
        P = np.einsum("ian,an,Jan->iJn", U, dpsi, V)

        H = self.d2psi(S)
        symmetric, rotational = self._pair_moduli(S)
        if project:
            H = _project_psd(H)
            symmetric = np.maximum(symmetric, 0.0)
            rotational = np.maximum(rotational, 0.0)

        # Modes E_m (3 x dim matrices, flattened) of the diagonal frame rotated back to F space, and
        # W_m = sum_m' C_mm' E_m' with C the block-diagonal diagonal-space tangent; A = sum_m E_m ⊗ W_m.
        diagonal = np.einsum("ian,Jan->aiJn", U, V).reshape(dim, 3 * dim, n)
        modes, weighted = [diagonal], [np.einsum("abn,bpn->apn", H, diagonal)]
        root_half = np.sqrt(0.5)
        for p, (i, j, _) in enumerate(self._pairs(S)):
            ij = U[:, None, i] * V[None, :, j]
            ji = U[:, None, j] * V[None, :, i]
            sym = ((ij + ji) * root_half).reshape(1, 3 * dim, n)
            rot = ((ij - ji) * root_half).reshape(1, 3 * dim, n)
            modes += [sym, rot]
            weighted += [symmetric[p] * sym, rotational[p] * rot]
        if dim == 2:
            normal = np.cross(U[:, 0], U[:, 1], axis=0)
            out = (normal[:, None, None] * V[None]).transpose(2, 0, 1, 3).reshape(2, 6, n)
            moduli = self._normal_moduli(S, dpsi)
            if project:
                moduli = np.maximum(moduli, 0.0)
            modes.append(out)
            weighted.append(moduli[:, None] * out)
        A = np.einsum("mpn,mqn->pqn", np.concatenate(modes), np.concatenate(weighted))
        return (P.reshape((3, dim) + batch),
                A.reshape((3, dim, 3, dim) + batch))

    def stretch_excess(self, S):
        """How far each principal strain is past the stiff phase's threshold, ``|σi − 1| − εc``.

        A single-phase material has no stiff phase: ``−inf`` everywhere. ``S`` (dim, ...).
        """
        return np.full_like(np.asarray(S, dtype=np.float64), -np.inf)

    def wave_modulus(self, F):
        """Current tangent P-wave modulus (Pa; N/m for membranes) for the CFL step, shape (...).

        The largest of the diagonal-space moduli: ``∂²Ψ/∂σi²`` (the modulus of a plane wave along a
        principal direction), the pair moduli ``A_ijij`` (shear waves along principal directions,
        from the clamped pair eigenvalues) and, for membranes, the clamped transverse moduli
        ``ψj/σj``. Always ≥ 0; ``λ + 2μ`` at rest; an element in the stiff phase reports the stiff
        moduli, so the step size follows the current phase.
        """
        batch, _, S, _ = self._decompose(F)
        H = self.d2psi(S)
        modulus = np.max(np.stack([H[a, a] for a in range(self.dim)]), axis=0)
        symmetric, rotational = self._pair_moduli(S)
        shear = 0.5 * (np.maximum(symmetric, 0.0) + np.maximum(rotational, 0.0))
        modulus = np.maximum(modulus, shear.max(axis=0))
        if self.dim == 2:
            modulus = np.maximum(modulus, self._normal_moduli(S, self.dpsi(S)).max(axis=0))
        return np.maximum(modulus, 0.0).reshape(batch)


def _project_psd(H):
    """Clamp the negative eigenvalues of the symmetric blocks ``H`` (dim, dim, N) to zero.

    Only the blocks that fail Sylvester's criterion go through the batched ``eigh``; most elements
    are positive definite and are returned unchanged.
    """
    if H.shape[0] == 3:
        minor2 = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
        det = (H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
               - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
               + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0]))
        definite = (H[0, 0] > 0) & (minor2 > 0) & (det > 0)
    else:
        definite = (H[0, 0] > 0) & (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0] > 0)
    bad = np.flatnonzero(~definite)
    if bad.size == 0:
        return H
    w, Q = np.linalg.eigh(np.moveaxis(H[:, :, bad], -1, 0))
    clamped = np.einsum("nia,na,nja->ijn", Q, np.maximum(w, 0.0), Q)
    H = H.copy()
    H[:, :, bad] = clamped
    return H


#: Defaults of the biphasic parameters: written here once; cases and studies refer to these names.
STRETCH_THRESHOLD = 0.15   # εc, principal strain where the stiff phase starts
VOLUME_THRESHOLD = 0.15    # jc, volume (area, for membranes) strain where it starts
STIFFENING = 10.0          # μb / μ
TRANSITION_WIDTH = 0.05    # w, strain
