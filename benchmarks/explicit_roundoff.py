"""Whether an explicit flagship cell of the stability map is decided by round-off (run on demand).

    python benchmarks/explicit_roundoff.py [--eps 0 1e-12 -1e-12] [--cells biphasic:2 corotated:1]

Runs explicit flagship cells of the stability map (coarse, explicit integrator, dt ≤ 1 frame;
``--cells`` as material:speed, default the two that changed outcome at stop 20, biphasic 2× and
corotated 1×; the whole motion, 66 frames at 1×) with the flesh's Young's modulus changed by ``eps``
(relative; 1e-12 is a perturbation of the size of round-off) and prints the skin's largest stretch,
smallest J and inverted triangles of each. Run it with the interpreters of two trees to tell a
regression from chaos (``benchmarks/results/stability_explicit_roundoff.md``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from skinsim.bench.studies import FLAGSHIP_SPEEDS
from skinsim.cases.tutorial import flagship
from skinsim.runner import run_scene

CELLS = ("biphasic:2", "corotated:1")
FRAMES = dict(FLAGSHIP_SPEEDS)  # the stability map's whole motion at each speed


def cell(text: str) -> tuple[float, int, str]:
    """``material:speed`` → (speed, frames of the whole motion at that speed, material)."""
    material, _, speed = text.partition(":")
    if material not in ("biphasic", "biphasic_snh", "corotated", "snh") or speed not in ("1", "2", "4"):
        raise argparse.ArgumentTypeError(f"expected material:speed (speed 1, 2 or 4), got {text!r}")
    return float(speed), FRAMES[float(speed)], material


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 1e-12, -1e-12])
    parser.add_argument("--cells", type=cell, nargs="+", default=[cell(c) for c in CELLS])
    args = parser.parse_args(argv)
    for eps in args.eps:
        for speed, frames, material in args.cells:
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
