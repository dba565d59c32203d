"""Cost of a hybrid skin substep with the optional hinge bending on and off (run on demand).

    python benchmarks/skin_bending.py [--sizes 50 158] [--repeats 20] [--rigidity 1.8e-6]

The skin is a forearm cylinder (r = 4 cm, 30 cm; ``--sizes`` n rings around × n along, 2 n² triangles:
5,000 and 49,928 by default), the skin_slide biphasic membrane (E = 20 kPa, t = 1 mm, ν = 0.3, so
D = E t³ / (12 (1 − ν²)) ≈ 1.8e-6 N·m), a target twice as coarse, static; the skin is perturbed by
0.1 mm noise and settled 3 substeps. Per size and D (0 and ``--rigidity``): the mean time of a whole
substep (``stable_dt`` + ``integrators.hybrid.step``), of the bending force alone, of the projected
bending Hessian (what the implicit integrator adds per Newton iteration), and the membrane and bending
step bounds. Prints one line per case.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 158])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--rigidity", type=float, default=1.8e-6)
    args = parser.parse_args(argv)

    import numba

    from skinsim.integrators import hybrid
    from skinsim.materials import MembraneBiphasic
    from skinsim.mesh import cylinder_surface
    from skinsim.model import SkinModel
    from skinsim.state import Control

    print(f"numba threads: {numba.get_num_threads()}")
    membrane = MembraneBiphasic(youngs_modulus=2e4, poisson_ratio=0.3, thickness=1e-3, density=1000.0,
                                stiffening=20.0, stretch_threshold=0.15, volume_threshold=0.15,
                                transition_width=0.05)
    for n in args.sizes:
        target = cylinder_surface(0.04, 0.3, n_around=n // 2, n_along=n // 2, axis="x")
        skin = cylinder_surface(0.04, 0.3, n_around=n, n_along=n, axis="x")
        for D in (0.0, args.rigidity):
            model = SkinModel(points=skin.points, triangles=skin.triangles, materials=membrane,
                              target_triangles=target.triangles, target_rest=target.points,
                              normal_stiffness=1e6, normal_damping=2e3, bending_stiffness=D)
            P = target.points
            control = Control(t=0.0, x_anim=model.points, v_anim=0 * model.points, target_points=P,
                              target_velocities=0 * P)
            state = model.initial_state(P)
            state.x = state.x + 1e-4 * np.random.default_rng(0).standard_normal(state.x.shape)
            spare = state.copy()

            def substep():
                nonlocal state, spare
                dt, info = model.stable_dt(state.x, state.v, state.rest)
                hybrid.step(model, state, spare, control, dt, elastic_force=info["elastic_force"])
                state, spare = spare, state
                return info

            for _ in range(3):
                substep()
            t0 = time.perf_counter()
            for _ in range(args.repeats):
                info = substep()
            per = (time.perf_counter() - t0) / args.repeats
            force = hessian = 0.0
            if model.bending is not None:
                t0 = time.perf_counter()
                for _ in range(args.repeats):
                    model.bending.force(state.x)
                force = (time.perf_counter() - t0) / args.repeats
                t0 = time.perf_counter()
                model.bending.hessian(state.x)
                hessian = time.perf_counter() - t0
            print(f"triangles {model.n_elements}, hinges {model.bending.n_hinges if model.bending else 0}, "
                  f"D = {D:g} N·m: substep {per * 1e3:.2f} ms, bending force {force * 1e3:.2f} ms, "
                  f"projected bending Hessian {hessian * 1e3:.0f} ms; membrane CFL dt {info['dt_cfl']:.3g} s, "
                  f"bending dt {info.get('dt_bending', float('inf')):.3g} s")


if __name__ == "__main__":
    main()
