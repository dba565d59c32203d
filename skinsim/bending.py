"""Discrete-shell hinge bending of the skin (Grinspun et al. 2003), optional (docs/skin.md, "Bending").

Per interior edge ``e`` (a *hinge*: the edge ``x0 → x1`` and the vertices ``x2``, ``x3`` opposite it in
its two triangles) with signed dihedral angle ``θ_e`` (0 when the two triangles are coplanar)

    E = Σ_e  D · |ē|² / (2 Ā_e) · (θ_e − θ̄_e)²,

``D`` the flexural rigidity (N·m, ``D = E t³ / (12 (1 − ν²))``), ``|ē|`` the rest edge length, ``Ā_e``
the sum of the rest areas of the edge's two triangles and ``θ̄_e`` the rest angle, all from the **bind
pose** (the skin's rest points). This is Grinspun's ``k_b · 3|ē|²/Ā_e (θ − θ̄)²`` with ``k_b = D / 6``,
the factor chosen so that a regular (equilateral) mesh bent to a cylinder of radius R converges to the
plate energy ``½ D ∫ (1/R)² dA`` (tested, first order in h on an open strip).

Gradient: the closed form of ``∇θ`` (normals over heights); Hessian
``2 w (∇θ ∇θᵀ + (θ − θ̄) ∇²θ)`` with ``∇²θ`` by complex-step differentiation of that closed form
(exact to roundoff: twelve complex evaluations per hinge), projected PSD per hinge (12×12 eigenvalues
clamped at 0) for Newton.

Explicit step bound: the element-by-element (Irons) bound ``λ_max(M⁻¹K) ≤ max_e 2 w_e Σ_i |∇_i θ_e|² /
m_{i,e}`` with each triangle's lumped vertex mass shared equally by its three edges (``m_{i,e}`` the
share of hinge e), and ``dt ≤ 2 / sqrt(λ_max)`` for symplectic Euler. On an equilateral flat mesh of
height h (λ_e = 54 D / (ρt h⁴)) this is ``dt ≤ sqrt(2/27) h² sqrt(ρt / D) ≈ 0.272 h² sqrt(ρt / D)``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import edges

try:  # the approved accelerator; the numpy path gives the same numbers to round-off
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["HingeBending", "interior_hinges"]


def interior_hinges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hinges of a manifold triangle mesh: ``(hinges, faces)``.

    ``hinges`` (4, H) intp: rows ``x0, x1`` (the interior edge, in the cyclic order of the first
    triangle) and ``x2, x3`` (opposite vertex in the first and in the second triangle); ``faces``
    (2, H) the two triangle ids. Boundary edges have no hinge.
    """
    triangles = np.asarray(triangles, dtype=np.intp)
    edge_list, t2e = edges(triangles)
    E, T = edge_list.shape[1], triangles.shape[1]
    eid = t2e.ravel()  # (k, t) flattened k-major
    k = np.repeat(np.arange(3), T)
    t = np.tile(np.arange(T), 3)
    order = np.lexsort((t, eid))
    counts = np.bincount(eid, minlength=E)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    two = np.flatnonzero(counts == 2)
    first, second = order[start[two]], order[start[two] + 1]
    k1, t1, k2, t2 = k[first], t[first], k[second], t[second]
    x2 = triangles[k1, t1]
    x0 = triangles[(k1 + 1) % 3, t1]
    x1 = triangles[(k1 + 2) % 3, t1]
    x3 = triangles[k2, t2]
    return np.vstack([x0, x1, x2, x3]).astype(np.intp), np.vstack([t1, t2]).astype(np.intp)


def _angle_terms(X):
    """Dihedral angle θ (H,) and its gradient (4, 3, H) of hinges with corners X (4, 3, H).

    Works on complex input too (no ``abs``/``conj``): the complex step differentiates it.
    """
    x0, x1, x2, x3 = X
    e = x1 - x0
    L2 = np.einsum("ih,ih->h", e, e)
    L = np.sqrt(L2)
    N1 = np.cross(e, x2 - x0, axis=0)
    N2 = np.cross(x3 - x0, e, axis=0)
    q1 = L / np.einsum("ih,ih->h", N1, N1)
    q2 = L / np.einsum("ih,ih->h", N2, N2)
    t1 = np.einsum("ih,ih->h", x2 - x0, e) / L2
    t2 = np.einsum("ih,ih->h", x3 - x0, e) / L2
    u1, u2 = q1 * N1, q2 * N2  # N / |N|² · L = n / h
    g = np.empty((4,) + u1.shape, dtype=u1.dtype)
    g[0] = (1.0 - t1) * u1 + (1.0 - t2) * u2
    g[1] = t1 * u1 + t2 * u2
    g[2] = -u1
    g[3] = -u2
    if np.iscomplexobj(X):
        return None, g
    s = np.einsum("ih,ih->h", np.cross(N1, N2, axis=0), e) / L
    c = np.einsum("ih,ih->h", N1, N2)
    return np.arctan2(s, c), g


def _force_kernel_py(x, hinges, weight, rest_angle, inv_m, f):
    """The force and the step bound's ``max_e λ_e`` in one pass over the hinges (compiled below).

    The same arithmetic as :func:`_angle_terms` and :meth:`HingeBending.force_from_terms`, per hinge;
    ``inv_m`` (3, H): 1 / the hinge's mass shares of its edge, x2 and x3 (zeros: no bound).
    """
    lam_max = 0.0
    for h in range(hinges.shape[1]):
        i0, i1, i2, i3 = hinges[0, h], hinges[1, h], hinges[2, h], hinges[3, h]
        e0 = x[0, i1] - x[0, i0]
        e1 = x[1, i1] - x[1, i0]
        e2 = x[2, i1] - x[2, i0]
        a0 = x[0, i2] - x[0, i0]
        a1 = x[1, i2] - x[1, i0]
        a2 = x[2, i2] - x[2, i0]
        b0 = x[0, i3] - x[0, i0]
        b1 = x[1, i3] - x[1, i0]
        b2 = x[2, i3] - x[2, i0]
        L2 = e0 * e0 + e1 * e1 + e2 * e2
        L = np.sqrt(L2)
        n10 = e1 * a2 - e2 * a1  # N1 = e × a
        n11 = e2 * a0 - e0 * a2
        n12 = e0 * a1 - e1 * a0
        n20 = b1 * e2 - b2 * e1  # N2 = b × e
        n21 = b2 * e0 - b0 * e2
        n22 = b0 * e1 - b1 * e0
        q1 = L / (n10 * n10 + n11 * n11 + n12 * n12)
        q2 = L / (n20 * n20 + n21 * n21 + n22 * n22)
        t1 = (a0 * e0 + a1 * e1 + a2 * e2) / L2
        t2 = (b0 * e0 + b1 * e1 + b2 * e2) / L2
        c0 = n11 * n22 - n12 * n21
        c1 = n12 * n20 - n10 * n22
        c2 = n10 * n21 - n11 * n20
        sn = (c0 * e0 + c1 * e1 + c2 * e2) / L
        cs = n10 * n20 + n11 * n21 + n12 * n22
        d = np.arctan2(sn, cs) - rest_angle[h]
        s = -2.0 * weight[h] * d
        u10, u11, u12 = q1 * n10, q1 * n11, q1 * n12
        u20, u21, u22 = q2 * n20, q2 * n21, q2 * n22
        g00 = (1.0 - t1) * u10 + (1.0 - t2) * u20
        g01 = (1.0 - t1) * u11 + (1.0 - t2) * u21
        g02 = (1.0 - t1) * u12 + (1.0 - t2) * u22
        g10 = t1 * u10 + t2 * u20
        g11 = t1 * u11 + t2 * u21
        g12 = t1 * u12 + t2 * u22
        f[0, i0] += s * g00
        f[1, i0] += s * g01
        f[2, i0] += s * g02
        f[0, i1] += s * g10
        f[1, i1] += s * g11
        f[2, i1] += s * g12
        f[0, i2] -= s * u10
        f[1, i2] -= s * u11
        f[2, i2] -= s * u12
        f[0, i3] -= s * u20
        f[1, i3] -= s * u21
        f[2, i3] -= s * u22
        lam = 2.0 * weight[h] * (((g00 * g00 + g01 * g01 + g02 * g02) + (g10 * g10 + g11 * g11 + g12 * g12))
                                 * inv_m[0, h] + (u10 * u10 + u11 * u11 + u12 * u12) * inv_m[1, h]
                                 + (u20 * u20 + u21 * u21 + u22 * u22) * inv_m[2, h])
        if lam > lam_max:
            lam_max = lam
    return lam_max


_force_kernel = (numba.njit(cache=True, nogil=True, error_model="numpy")(_force_kernel_py)
                 if numba is not None else None)


class HingeBending:
    """Hinge bending energy over a triangle mesh's interior edges (module docstring).

    Parameters: rest ``points`` (3, N) (the rest angles and weights), ``triangles`` (3, T),
    ``rigidity`` D (N·m, scalar or per triangle (T,); a hinge takes the mean of its two triangles).
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray, rigidity):
        points = np.asarray(points, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.intp)
        self.n_points = points.shape[1]
        self.hinges, self.faces = interior_hinges(triangles)
        a, b, c = (points[:, triangles[i]] for i in range(3))
        self.areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a, axis=0), axis=0)
        D = np.broadcast_to(np.asarray(rigidity, dtype=np.float64), (triangles.shape[1],))
        X0 = self._corners(points)
        e = X0[1] - X0[0]
        area_e = self.areas[self.faces[0]] + self.areas[self.faces[1]]
        Dh = 0.5 * (D[self.faces[0]] + D[self.faces[1]])
        #: per-hinge weight w_e = D |ē|² / (2 Ā_e) (J), E = Σ w_e (θ − θ̄)²
        self.weight = Dh * np.einsum("ih,ih->h", e, e) / (2.0 * area_e)
        #: rest dihedral angles θ̄ (H,), rad, from the rest points
        self.rest_angle = _angle_terms(X0)[0] if self.n_hinges else np.zeros(0)
        h = self.hinges
        self._dofs = (3 * h[:, None, :] + np.arange(3)[None, :, None]).reshape(12, -1)  # (12, H)

    @property
    def n_hinges(self) -> int:
        return self.hinges.shape[1]

    def _corners(self, x):
        return np.take(x, self.hinges, axis=1).transpose(1, 0, 2)  # (4, 3, H)

    def angles(self, x: np.ndarray) -> np.ndarray:
        """Current dihedral angles θ (H,), rad."""
        return _angle_terms(self._corners(x))[0]

    def energy(self, x: np.ndarray) -> float:
        theta, _ = _angle_terms(self._corners(x))
        return float(np.sum(self.weight * (theta - self.rest_angle) ** 2))

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``(E, ∂E/∂x)``: J and (3, N), from one evaluation of the angles."""
        d, g = self.terms(x)
        return float(np.sum(self.weight * d * d)), -self.force_from_terms(d, g)

    def terms(self, x: np.ndarray):
        """``(θ − θ̄, ∇θ)``: (H,), (4, 3, H) at positions x."""
        theta, g = _angle_terms(self._corners(x))
        return theta - self.rest_angle, g

    def force_from_terms(self, d: np.ndarray, g: np.ndarray) -> np.ndarray:
        """−∂E/∂x (3, N) from :meth:`terms`."""
        local = (-2.0 * self.weight * d) * g  # (4, 3, H)
        f = np.empty((3, self.n_points))
        for i in range(3):
            f[i] = np.bincount(self.hinges.ravel(), weights=local[:, i].ravel(), minlength=self.n_points)
        return f

    def force(self, x: np.ndarray) -> np.ndarray:
        """Bending force −∂E/∂x (3, N), N (compiled when numba is available)."""
        if _force_kernel is None or self.n_hinges == 0:
            return self.force_from_terms(*self.terms(x))
        f = np.zeros((3, self.n_points))
        _force_kernel(np.ascontiguousarray(x, dtype=np.float64), self.hinges, self.weight, self.rest_angle,
                      np.zeros((3, self.n_hinges)), f)
        return f

    def _inverse_mass_shares(self, areal_density: np.ndarray) -> np.ndarray:
        """1 / the lumped mass shares of every hinge (3, H): at the edge's ends, at each opposite vertex.

        Recomputed per call (a few vector operations per hinge): nothing is kept between calls.
        """
        m1 = areal_density[self.faces[0]] * self.areas[self.faces[0]] / 9.0
        m2 = areal_density[self.faces[1]] * self.areas[self.faces[1]] / 9.0
        return np.ascontiguousarray(np.vstack([1.0 / (m1 + m2), 1.0 / m1, 1.0 / m2]))

    def force_and_dt(self, x: np.ndarray, areal_density: np.ndarray) -> tuple[np.ndarray, float]:
        """The force (3, N) and :meth:`stable_dt` at x from one pass over the hinges."""
        if _force_kernel is None or self.n_hinges == 0:
            d, g = self.terms(x)
            return self.force_from_terms(d, g), self.stable_dt(x, areal_density, g=g)
        f = np.zeros((3, self.n_points))
        lam = _force_kernel(np.ascontiguousarray(x, dtype=np.float64), self.hinges, self.weight, self.rest_angle,
                            self._inverse_mass_shares(areal_density), f)
        return f, (2.0 / np.sqrt(lam) if lam > 0 else np.inf)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return -self.force(x)

    def local_hessians(self, x: np.ndarray, project: bool = True) -> np.ndarray:
        """Per-hinge 12×12 Hessians (H, 12, 12) in the local order (corner a, component c) → 3a + c."""
        X = self._corners(x)
        theta, g = _angle_terms(X)
        d = theta - self.rest_angle
        H = X.shape[2]
        step = 1e-30
        hess_theta = np.empty((H, 12, 12))
        for j in range(12):
            Xc = X.astype(np.complex128)
            Xc[j // 3, j % 3] += 1j * step
            _, gc = _angle_terms(Xc)
            hess_theta[:, :, j] = (gc.imag / step).reshape(12, H).T
        hess_theta = 0.5 * (hess_theta + hess_theta.transpose(0, 2, 1))
        gl = g.reshape(12, H).T  # (H, 12)
        K = (2.0 * self.weight)[:, None, None] * (gl[:, :, None] * gl[:, None, :] + d[:, None, None] * hess_theta)
        if project:
            lam, Q = np.linalg.eigh(K)
            K = np.einsum("hij,hj,hkj->hik", Q, np.maximum(lam, 0.0), Q)
        return K

    def hessian(self, x: np.ndarray, project: bool = True) -> sp.csr_matrix:
        """∂²E/∂x² (3N × 3N CSR, dof ``3 n + c``), projected PSD per hinge by default."""
        K = self.local_hessians(x, project=project)
        dofs = self._dofs.T  # (H, 12)
        rows = np.broadcast_to(dofs[:, :, None], K.shape).ravel()
        cols = np.broadcast_to(dofs[:, None, :], K.shape).ravel()
        n = 3 * self.n_points
        return sp.csr_matrix((K.ravel(), (rows, cols)), shape=(n, n))

    def stable_dt(self, x: np.ndarray, areal_density: np.ndarray, g: np.ndarray | None = None) -> float:
        """Explicit bound ``2 / sqrt(max_e λ_e)`` (s) at positions x (the Irons bound, module docstring).

        ``areal_density`` (T,): each triangle's areal density (kg/m²); ``g`` the gradient from
        :meth:`terms` at x (computed if None).
        """
        if self.n_hinges == 0:
            return np.inf
        if g is None:
            g = self.terms(x)[1]
        m1 = areal_density[self.faces[0]] * self.areas[self.faces[0]] / 9.0
        m2 = areal_density[self.faces[1]] * self.areas[self.faces[1]] / 9.0
        g2 = np.einsum("aih,aih->ah", g, g)  # |∇_a θ|² (4, H)
        s = (g2[0] + g2[1]) / (m1 + m2) + g2[2] / m1 + g2[3] / m2
        lam = float(np.max(2.0 * self.weight * s))
        return 2.0 / np.sqrt(lam) if lam > 0 else np.inf
