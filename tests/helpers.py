"""Builders shared by several test modules: ``from helpers import ...``.

``tests/`` is on ``sys.path`` for every test (``pythonpath`` in pyproject's pytest options); the
test directories are not packages. Fixtures shared the same way are in ``conftest.py``.
"""

import numpy as np
from skfem import MeshTet, MeshTri


# -------------------------------------------------------------------- geometry (forms, mapping)
def jittered_box(n=3, seed=0, amplitude=0.15):
    """A tet box [0,1]³ with jittered interior nodes."""
    m = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, n + 1)] * 3)
    rng = np.random.default_rng(seed)
    p = m.p.copy()
    interior = m.interior_nodes()
    p[:, interior] += amplitude / n * rng.uniform(-1, 1, (3, interior.size))
    return MeshTet(p, m.t)


def curved_sheet(n=4, seed=0):
    """A jittered triangle sheet bent into 3D: (3, N) points and (3, T) triangles."""
    m = MeshTri.init_tensor(*[np.linspace(0.0, 1.0, n + 1)] * 2)
    rng = np.random.default_rng(seed)
    uv = m.p + 0.1 / n * rng.uniform(-1, 1, m.p.shape) * np.isin(np.arange(m.p.shape[1]), m.interior_nodes())
    points = np.vstack([uv[0], uv[1], 0.3 * np.sin(2.0 * uv[0]) + 0.2 * uv[1] ** 2])
    return points, m.t


def edge_matrix(x, t):
    """(3, d, E): the edge vectors ``x_j − x_0`` of every element ``t`` (d + 1, E)."""
    return np.stack([x[:, t[j + 1]] - x[:, t[0]] for j in range(t.shape[0] - 1)], axis=1)


def random_distorted(Dm, rng, amount=0.4):
    """A rest state not coming from nodal positions: Dm times random well-conditioned matrices."""
    d, _, E = Dm.shape
    G = np.eye(d)[:, :, None] + amount * rng.uniform(-1, 1, (d, d, E))
    return np.einsum("ijE,jkE->ikE", Dm, G)


def random_rotation(rng, d=3):
    """A uniformly random proper rotation (d, d): QR of a Gaussian matrix, signs fixed."""
    Q, R = np.linalg.qr(rng.standard_normal((d, d)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    return Q


# -------------------------------------------------------------------- scenes (runner, art direction)
def limb_with_skin(fps, youngs_modulus, frames=3, meta=None, **skin):
    """The coarse jiggling limb's flesh with a skin on its boundary surface (flesh then skin).

    The skin is a 1 mm ``MembraneBiphasic`` (Young's modulus ``youngs_modulus`` Pa, Poisson 0.3)
    tracking the limb's boundary; ``skin`` are further ``SkinModel`` arguments. A ``Scene`` named
    ``"two_layer"`` of ``frames`` frames at ``fps``.
    """
    import skfem

    from skinsim import materials
    from skinsim.cases.tutorial import jiggle_limb
    from skinsim.mesh import boundary_surface
    from skinsim.model import SkinModel
    from skinsim.simulate import Scene

    params = jiggle_limb.Params(resolution="coarse", fps=fps)
    flesh = jiggle_limb.build(params).flesh
    surface = boundary_surface(skfem.MeshTet1(flesh.points, flesh.tets))
    membrane = materials.MembraneBiphasic(youngs_modulus=youngs_modulus, poisson_ratio=0.3, thickness=1e-3)
    model = SkinModel(
        points=surface.points,
        triangles=surface.triangles,
        materials=membrane,
        target_triangles=surface.triangles,
        target_rest=surface.points,
        **skin,
    )
    return Scene(
        name="two_layer",
        fps=params.fps,
        frames=frames,
        flesh=flesh,
        skin=model,
        skin_target_nodes=surface.node_map,
        params=params,
        meta={} if meta is None else meta,
    )


def count_element_evaluations(model) -> dict:
    """Count the elements every assembler pass evaluates (force, F, tangent: all work goes through them)."""
    asm, counter = model.assembler, {"elements": 0, "passes": 0}
    for name in ("force", "deformation_gradient", "_tangent"):
        original = getattr(asm, name)

        def counted(*args, _original=original, **kwargs):
            counter["elements"] += asm.nelems
            counter["passes"] += 1
            return _original(*args, **kwargs)

        setattr(asm, name, counted)
    return counter
