"""Whether an explicit flagship cell of the stability map is decided by round-off (run on demand).

    python benchmarks/explicit_roundoff.py [--eps 0 1e-12 -1e-12]

Runs the stability map's explicit flagship cells that changed outcome (coarse, explicit integrator,
dt ≤ 1 frame: biphasic 2×, corotated 1×) with the flesh's Young's modulus changed by ``eps``
(relative; 1e-12 is a perturbation of the size of round-off) and prints the skin's largest stretch,
smallest J and inverted triangles of each. Run it with the interpreters of two trees to tell a
regression from chaos (``benchmarks/results/stability_explicit_roundoff.md``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from skinsim.cases.tutorial import flagship
from skinsim.runner import run_scene

CELLS = ((2.0, 33, "biphasic"), (1.0, 66, "corotated"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 1e-12, -1e-12])
    args = parser.parse_args(argv)
    for eps in args.eps:
        for speed, frames, material in CELLS:
            params = flagship.Params(
                resolution="coarse", speed=speed, frames=frames, material=material, youngs_modulus=6.0e4 * (1 + eps)
            )
            scene = flagship.build(params)
            scene.dt_max = 1.0 / 24.0
            with tempfile.TemporaryDirectory() as tmp:
                run_scene(scene, Path(tmp) / "r", frames=frames, integrator="explicit", render=False, progress=None)
                r = json.loads((Path(tmp) / "r" / "report.json").read_text())
            print(
                f"eps {eps:g} {speed:g}x {material}: skin stretch {r['max_stretch']['skin']:.3f} "
                f"skin min J {r['min_J']['skin']:.3f} inverted {r['inverted_elements']} substeps {r['substeps']}",
                flush=True,
            )


if __name__ == "__main__":
    main()
