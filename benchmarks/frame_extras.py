"""The parts of a frame outside the physics passes, before and after (issue 15, run on demand).

    python benchmarks/frame_extras.py --before-tree /path/to/the/tree/before [--resolution production]
                                      [--repeats 15] [--out benchmarks/results]

Three things a production frame spends time on outside the element, retarget and tracking passes:
the rig per flesh substep (``FleshModel.control``: the bones' transforms and the linear blend), the
frame's measures (principal stretches for the report, ``measures``) with the per-frame fields the run
directory stores (``skinsim.fields.layer_fields``), and the output (each layer's VTU frame file and
its record). Each is timed against the same code of ``--before-tree`` (a checkout of the tree
before: its ``skinsim/animation/rig.py``, ``skinsim/io/vtu.py`` and ``skinsim/fields.py`` loaded as
modules of their own beside this install, and its SVD-based measures written out here), interleaved
in this one process (A, B, A, B, …) on one simulated frame of the flagship at ``--resolution`` from
the landing (1.15 s); medians with the load average beside them. Before and after are checked
equal (positions, velocities and stretches to 1e-12; the frame files read back to the bit) before
anything is timed.

Writes ``frame_extras.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from skinsim.atomic import atomic_open


def load_before(tree: Path, relative: str, name: str):
    """A module of the tree before, loaded under ``name`` (its relative imports resolved in this install)."""
    text = (tree / relative).read_text(encoding="utf-8")
    package = ".".join(Path(relative).with_suffix("").parts[:-1])
    text = text.replace("from ..", f"from {package.rsplit('.', 1)[0]}.").replace("from .", f"from {package}.")
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    exec(compile(text, str(tree / relative), "exec"), module.__dict__)
    return module


def paired(before, after, repeats: int, inner: int = 1) -> dict:
    """Medians (s) of ``before()`` and ``after()`` interleaved, their ratio and the load."""
    a, b = [], []
    for _ in range(repeats):
        for f, out in ((before, a), (after, b)):
            t0 = time.perf_counter()
            for _ in range(inner):
                f()
            out.append((time.perf_counter() - t0) / inner)
    return {
        "before_s": statistics.median(a),
        "after_s": statistics.median(b),
        "speedup": statistics.median(a) / statistics.median(b),
        "load": os.getloadavg()[0],
    }


def svd_stretches(model, x, rest):
    """``stretches`` before: a batched LAPACK SVD of every element."""
    F = model.assembler.deformation_gradient(x, rest)
    return np.linalg.svd(np.moveaxis(F, -1, 0), compute_uv=False)


def svd_flesh_measures(model, state):
    """``FleshModel.measures`` before: two SVDs and a LAPACK determinant."""
    F = model.deformation_gradient(state.x, state.rest)
    S = np.linalg.svd(np.moveaxis(F, -1, 0), compute_uv=False)
    J = np.linalg.det(np.moveaxis(F, -1, 0))
    S0 = svd_stretches(model, state.x, model._rest0_active)
    return {
        "max_stretch": float(S.max()),
        "min_stretch": float(S.min()),
        "max_stretch_from_bind": float(S0.max()),
        "min_J": float(J.min()),
        "inverted_elements": int((J <= 0).sum()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before-tree", type=Path, required=True)
    parser.add_argument("--resolution", default="production")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--frame-pickle", type=Path, help="the simulated frame: read if it exists, else written")
    args = parser.parse_args(argv)

    import skinsim.fields as fields
    from skinsim.cases.tutorial import flagship
    from skinsim.io import FrameWriter
    from skinsim.rundir import _cells, _layers, file_record
    from skinsim.simulate import simulate

    old_rig = load_before(args.before_tree, "skinsim/animation/rig.py", "before_rig")
    old_vtu = load_before(args.before_tree, "skinsim/io/vtu.py", "before_vtu")

    t0 = time.perf_counter()
    scene = flagship.build(flagship.Params(resolution=args.resolution, start_time=1.15))
    if args.frame_pickle is not None and args.frame_pickle.exists():
        with open(args.frame_pickle, "rb") as fh:
            frame = pickle.load(fh)
    else:
        frame = next(simulate(scene, frames=1))
        if args.frame_pickle is not None:
            with open(args.frame_pickle, "wb") as fh:
                pickle.dump(frame, fh)
    print(f"built and simulated one frame in {time.perf_counter() - t0:.1f} s", flush=True)
    out: dict = {"resolution": args.resolution, "repeats": args.repeats, "cpus": os.cpu_count()}

    # -- the rig: FleshModel.control's two calls (positions, velocities) at a new time each
    rig = scene.flesh.animation
    while not hasattr(rig, "bones"):
        rig = rig.animation
    bones = [old_rig.Bone(b.name, b.times, b.rotations, b.translations, b.parent) for b in rig.bones]
    before = old_rig.Rig(bones, rig.weights, rig.rest_positions, bind_time=rig.bind_time)
    worst = 0.0
    for t in np.linspace(0.0, rig.duration, 97):
        for f in ("positions", "velocities"):
            worst = max(worst, float(np.abs(getattr(rig, f)(t) - getattr(before, f)(t)).max()))
    assert worst <= 1e-12, worst
    clock = iter(np.linspace(1.15, 1.2, 10**6))

    def control(r):
        def call():
            t = next(clock)
            r.positions(t)
            r.velocities(t)

        return call

    out["control"] = {**paired(control(before), control(rig), args.repeats, inner=50), "max_difference_m": worst}
    print("control", out["control"], flush=True)

    # -- the measures and the fields: the SVD-based functions before, this tree's after
    flesh, skin = scene.flesh, scene.skin
    fs, ks = frame.flesh, frame.skin

    def skin_measures_before():
        cls = type(skin)  # its stretches before, for this call (the rest of measures is unchanged)
        cls.stretches = svd_stretches
        try:
            return skin.measures(ks, frame.skin_control)
        finally:
            del cls.stretches

    new_f, old_f = flesh.measures(fs), svd_flesh_measures(flesh, fs)
    assert all(abs(new_f[k] - old_f[k]) <= 1e-12 for k in old_f), (new_f, old_f)
    new_k, old_k = skin.measures(ks, frame.skin_control), skin_measures_before()
    assert all(abs(new_k[k] - old_k[k]) <= 1e-12 for k in old_k), (new_k, old_k)
    out["flesh_measures"] = paired(lambda: svd_flesh_measures(flesh, fs), lambda: flesh.measures(fs), args.repeats)
    out["skin_measures"] = paired(skin_measures_before, lambda: skin.measures(ks, frame.skin_control), args.repeats)
    old_fields = load_before(args.before_tree, "skinsim/fields.py", "before_fields")

    def layer_fields(module):
        return lambda: {layer: module.layer_fields(scene, frame, layer) for layer in ("flesh", "skin")}

    a, b = layer_fields(old_fields)(), layer_fields(fields)()
    for layer in a:
        for key in a[layer][1]:
            assert np.abs(a[layer][1][key] - b[layer][1][key]).max() <= 1e-12, (layer, key)
    out["fields"] = paired(layer_fields(old_fields), layer_fields(fields), args.repeats)
    print("measures and fields", {k: out[k] for k in ("flesh_measures", "skin_measures", "fields")}, flush=True)

    # -- the output: both layers' VTU frame files (the fields computed once, outside) and their records
    fields_now = b
    with tempfile.TemporaryDirectory(prefix="frame_extras_") as tmp:
        writers = {}
        for tag, module in (("before", old_vtu), ("after", None)):
            cls = FrameWriter if module is None else module.FrameWriter
            for layer in _layers(scene):
                model = getattr(scene, layer)
                writers[tag, layer] = cls(Path(tmp) / tag, layer, model.points, _cells(scene, layer))

        def write(tag):
            def call():
                sizes = 0
                for layer in _layers(scene):
                    point, cell = fields_now[layer]
                    path = writers[tag, layer].write(frame.index, frame.t, getattr(frame, layer).x, point, cell)
                    sizes += file_record(path)["bytes"]
                return sizes

            return call

        sizes = {tag: write(tag)() for tag in ("before", "after")}
        from skinsim.io import read_frame

        for layer in _layers(scene):
            xa, pa, ca = read_frame(Path(tmp) / "before" / f"{layer}.{frame.index:04d}.vtu")
            xb, pb, cb = read_frame(Path(tmp) / "after" / f"{layer}.{frame.index:04d}.vtu")
            assert np.array_equal(xa, xb) and all(np.array_equal(pa[k], pb[k]) for k in pa)
            assert all(np.array_equal(ca[k], cb[k]) for k in ca)
        out["output"] = {**paired(write("before"), write("after"), args.repeats), "bytes": sizes}
    print("output", out["output"], flush=True)

    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_open(args.out / "frame_extras.json", "w") as fh:
        json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
