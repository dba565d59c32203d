"""The hybrid's semi-implicit membrane step: a few preconditioned CG iterations on the membrane tangent.

The explicit material step ``v* = v + dt M⁻¹ f(x)`` is stable only below the membrane's CFL step. The
linearized backward-Euler step of the elastic force alone (Baraff and Witkin 1998),
``(M + dt² K) Δv = dt (f(x) − dt K v)``, ``v* = v + Δv``, with ``K`` the projected (PSD) stiffness
``SkinModel.tangent`` at x (the membrane, and the hinge bending when on), is stable at any step for a
linear force, so the skin may take several CFL steps per substep (``SkinModel.membrane_step =
"semi-implicit"``, docs/design.md, "Fewer skin substeps than the CFL"). ``SkinModel.material_step`` calls
it; damping, the tracking passes, rebinding and retargeting run after it unchanged.

The system is solved by ``iterations`` Jacobi-preconditioned CG iterations from ``Δv = 0`` (not to
convergence): CG's iterates from zero grow monotonically in norm toward the exact solve's, so a
truncated solve never overshoots the exact step; what it leaves out is the stiffest modes' response,
which the implicit step damps anyway. Held vertices (an activity mask) keep ``Δv = 0``.
"""

from __future__ import annotations

import numpy as np

from .base import LayerBase, ModelError

MEMBRANE_STEPS = ("explicit", "semi-implicit")


def check_options(membrane_step: str, membrane_cfl: float, membrane_cg_iterations: int) -> None:
    """Raise :class:`ModelError` for a membrane step the model cannot take (the names as the model's)."""
    if membrane_step not in MEMBRANE_STEPS:
        raise ModelError(f"membrane_step: expected one of {MEMBRANE_STEPS}, got {membrane_step!r}")
    if not (np.isfinite(membrane_cfl) and membrane_cfl >= 1) or membrane_cg_iterations < 1:
        raise ModelError(
            f"membrane_cfl must be finite and >= 1 and membrane_cg_iterations >= 1, got {membrane_cfl} and "
            f"{membrane_cg_iterations}"
        )


def semi_implicit_velocity(
    model: LayerBase,
    x: np.ndarray,
    v: np.ndarray,
    rest: np.ndarray,
    f: np.ndarray,
    dt: float,
    iterations: int,
    theta: float = 1.0,
) -> np.ndarray:
    """``v + Δv`` with ``(M + θ dt² K) Δv = dt (f − θ dt K v)`` on the free vertices, by preconditioned CG.

    ``f`` (3, N) N is the explicit force at ``x`` (elastic, and gravity when on); ``model.tangent(x,
    rest)`` gives ``K`` in the assembler's dof order; ``iterations`` bounds the CG iterations (it stops
    earlier at a relative residual of 1e-8). ``theta``: the force taken at ``x + θ dt v⁺`` (1, the
    default: backward Euler; ½ halves its numerical damping of a linear mode, still stable at any step
    — tried by ``benchmarks/skin_step.py --substep-study``, not a model option). Returns (3, N) m/s.
    """
    asm = model.assembler
    K = model.tangent(x, rest, project=True)
    mass = asm.to_dofs(np.broadcast_to(model.mass, (3, model.mass.size)))
    free = asm.to_dofs(np.broadcast_to(model.free, (3, model.free.size))).astype(float)
    dt2 = theta * dt * dt  # θ = 1: exactly dt², the step's numbers as before

    def matvec(y):
        return mass * y + dt2 * (free * (K @ (free * y)))

    b = free * (dt * asm.to_dofs(f) - dt2 * (K @ asm.to_dofs(v)))
    diag = mass + dt2 * free * K.diagonal()
    dv = pcg(matvec, b, diag, iterations)
    return v + asm.from_dofs(dv)


def pcg(matvec, b: np.ndarray, diag: np.ndarray, iterations: int, rtol: float = 1e-8) -> np.ndarray:
    """At most ``iterations`` Jacobi-preconditioned CG iterations on ``A y = b`` from ``y = 0``.

    ``matvec(y) = A y`` for a symmetric positive definite A; ``diag`` its diagonal. Stops early once
    ``|r| ≤ rtol |b|``.
    """
    y = np.zeros_like(b)
    r = b.copy()
    stop = rtol * float(np.sqrt(r @ r))
    z = r / diag
    p = z.copy()
    rz = float(r @ z)
    for _ in range(iterations):
        if not rz > 0.0 or float(np.sqrt(r @ r)) <= stop:
            break
        Ap = matvec(p)
        alpha = rz / float(p @ Ap)
        y += alpha * p
        r -= alpha * Ap
        z = r / diag
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return y
