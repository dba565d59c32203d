"""Skin stability: the implicit tracking passes are stable where explicit tracking diverges, and the
biphasic membrane stops the over-stretch a linear membrane shows on a fast-flexing elbow."""

import numpy as np
import pytest

from skinsim.animation import Procedural, smooth_weights_along_axis
from skinsim.binding import bind_global, phong_normals
from skinsim.integrators import explicit, hybrid
from skinsim.materials import MembraneBiphasic, MembraneCorotatedLinear
from skinsim.mesh import cylinder_surface, sphere_surface
from skinsim.model import SkinModel
from skinsim.simulate import Scene, simulate
from skinsim.state import Control

# small meshes: one numba thread is fastest, and immune to a busy machine (conftest.py)
pytestmark = pytest.mark.usefixtures("one_numba_thread")


# ------------------------------------------------------------------------------ explicit vs hybrid

K_N = 1.0e6  # normal stiffness per unit mass, 1/s²
EXPLICIT_LIMIT = 2.0 / np.sqrt(K_N)  # symplectic Euler on m ẍ = −k_n m x: dt < 2 sqrt(m / k_n)


def static_sphere(offset=1e-9):
    """Skin (icosphere, 2 subdivisions) on a static coarser icosphere: its vertices are their closest
    points on the target lifted by ``offset`` (m) along the target normal, so each must be pulled back
    by the stiff normal force (a small offset keeps the explicit blow-up in its linear regime for a while).
    """
    R = 0.1
    skin, target = sphere_surface(R, 2), sphere_surface(R, 1)
    home = bind_global(skin.points, target.points, target.triangles)
    points = home.points(target.points, target.triangles) + offset * phong_normals(
        target.points, target.triangles, home
    )
    # A very soft sheet: its own explicit CFL step (~0.03 s) is far above the tracking limit, so the
    # tracking force alone decides stability. No normal damping: the limit is exactly 2 / sqrt(k_n).
    model = SkinModel(
        points=points,
        triangles=skin.triangles,
        materials=MembraneBiphasic(youngs_modulus=200.0, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=K_N,
        normal_damping=0.0,
    )
    P = target.points
    return model, Procedural(lambda t: P, rest_positions=P, velocity=lambda t: 0.0 * P)


def run_fixed_step(integrator, dt, steps):
    """``steps`` substeps of exactly ``dt``; the max normal offset |n·(x − p)| (m) after each."""
    model, target = static_sphere()
    module = {"explicit": explicit, "hybrid": hybrid}[integrator]
    state = model.initial_state(target.positions(0.0))
    material_dt, _ = model.stable_dt(state.x, state.v, state.rest)
    assert material_dt > 5 * dt, (material_dt, dt)  # the material alone would be stable at dt
    spare = state.copy()
    offsets = [model.measures(state, control_at(model, target, 0.0))["normal_offset_max"]]
    with np.errstate(all="ignore"):
        for k in range(1, steps + 1):
            control = control_at(model, target, k * dt)
            module.step(model, state, spare, control, dt)
            state, spare = spare, state
            if not np.isfinite(state.x).all():
                offsets.append(np.nan)
                break
            p, _, n, _, _ = model.tracking_targets(state.binding, control)
            offsets.append(float(np.abs(np.einsum("in,in->n", n, state.x - p)).max()))
    return np.array(offsets)


def control_at(model, target, t):
    P, V = target.positions(t), target.velocities(t)
    return Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)


def test_explicit_tracking_diverges_where_the_hybrid_step_is_stable():
    dt = 1.5 * EXPLICIT_LIMIT  # 3.0e-3 s, 1.5× the explicit limit 2 / sqrt(k_n) = 2.0e-3 s
    explicit_offsets = run_fixed_step("explicit", dt, 40)
    hybrid_offsets = run_fixed_step("hybrid", dt, 40)
    # Explicit (symplectic Euler) on the normal mode: v⁺ = v − dt ω² x, x⁺ = x + dt v⁺ has trace
    # 2 − (dt ω)² = −7 and det 1 at dt ω = 3: eigenvalues (−7 ± √45)/2, |λ| = 6.85 per step.
    lam = (7 + np.sqrt(45)) / 2
    growth = (explicit_offsets[6] / explicit_offsets[2]) ** 0.25
    assert growth == pytest.approx(lam, rel=0.02), f"explicit growth per step {growth:.3f}, theory {lam:.3f}"
    blown = ~np.isfinite(explicit_offsets) | (explicit_offsets > 0.1)  # NaN, or off by more than R
    assert blown.any(), (
        f"explicit at dt = {dt:.2e} s (1.5× its limit {EXPLICIT_LIMIT:.2e} s) must blow up: {explicit_offsets}"
    )
    # hybrid, same step: the implicit passes take the vertices onto the target and keep them there
    assert np.all(np.isfinite(hybrid_offsets)) and hybrid_offsets[1:].max() < hybrid_offsets[0], hybrid_offsets
    assert hybrid_offsets[-1] < 1e-3 * hybrid_offsets[0], hybrid_offsets


def test_hybrid_frame_loop_takes_the_step_explicit_tracking_cannot():
    dt = 1.5 * EXPLICIT_LIMIT
    model, target = static_sphere(offset=1e-3)
    scene = Scene(name="static_sphere", fps=1.0 / (8 * dt), frames=6, skin=model, skin_target=target, dt_max=dt)
    offsets = []
    for frame in simulate(scene):
        stats = frame.stats["skin"]
        # the material's own CFL step is far larger, so the loop takes dt: the tracking does not drive it
        assert stats["dt_min"] == pytest.approx(dt) and stats["dt_max"] == pytest.approx(dt)
        offsets.append(stats["normal_offset_max"])
    assert max(offsets) < 1e-3 * 1e-3, offsets  # from 1 mm off to well under a micron


def test_explicit_tracking_is_stable_below_its_limit():
    # the limit is sharp: at 0.8× it the explicit run stays bounded (undamped, so it rings)
    offsets = run_fixed_step("explicit", 0.8 * EXPLICIT_LIMIT, 200)
    assert np.all(np.isfinite(offsets)) and offsets.max() < 3 * offsets[0], offsets.max() / offsets[0]


# ------------------------------------------------------------------------------ the elbow

RADIUS, LENGTH, BLEND = 0.04, 0.4, 0.12  # m: forearm-like cylinder, width of the LBS blend at the joint
FLEX, FLEX_TIME = 1.0, 0.1  # rad, s: a fast flex, then hold
EPS_C, WIDTH = 0.15, 0.05  # biphasic threshold and transition width


def elbow(points):
    """The target: a cylinder along x whose half x > 0 rotates about the z axis through the joint (origin),
    skinned with smooth LBS weights over ``BLEND``; angle eases 0 → FLEX over FLEX_TIME, then holds."""
    w = smooth_weights_along_axis(points, [0.0], 0, blend_width=BLEND)[1]

    def angle(t):
        s = min(max(t / FLEX_TIME, 0.0), 1.0)
        return FLEX * (3 * s * s - 2 * s**3), (FLEX * 6 * s * (1 - s) / FLEX_TIME if t < FLEX_TIME else 0.0)

    def rot(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def drot(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])

    return Procedural(
        lambda t: (1 - w) * points + w * (rot(angle(t)[0]) @ points),
        rest_positions=points,
        velocity=lambda t: w * (angle(t)[1] * drot(angle(t)[0]) @ points),
    )


def run_elbow(material, frames=10):
    """Skin (24 × 32 quads) over a coarser flexing target (12 × 16). Strong tangential tracking (k_t =
    2000/s², critically damped) drags the skin along with the flexing surface; the rest retargets slowly
    (τ = 1 s), so the stretch the material sees is real."""
    target = cylinder_surface(RADIUS, LENGTH, n_around=12, n_along=16, axis="x")
    skin = cylinder_surface(RADIUS, LENGTH, n_around=24, n_along=32, axis="x")
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=material,
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=1e6,
        normal_damping=2e3,
        tangential_stiffness=2e3,
        tangential_damping=2 * np.sqrt(2e3),
        tau=1.0,
    )
    worst = dict(max_stretch=0.0, min_stretch=np.inf, inverted=0, normal_offset=0.0)
    for frame in simulate(Scene(name="elbow", frames=frames, skin=model, skin_target=elbow(target.points))):
        s = frame.stats["skin"]
        assert not s["nan"]
        worst["max_stretch"] = max(worst["max_stretch"], s["max_stretch"])
        worst["min_stretch"] = min(worst["min_stretch"], s["min_stretch"])
        worst["inverted"] = max(worst["inverted"], s["inverted_elements"])
        worst["normal_offset"] = max(worst["normal_offset"], s["normal_offset_max"])
    return worst


def test_biphasic_skin_stays_in_its_band_on_a_fast_elbow_where_a_linear_skin_overstretches():
    soft = dict(youngs_modulus=2e3, poisson_ratio=0.3, thickness=1e-3)  # the same soft phase for both
    biphasic = run_elbow(
        MembraneBiphasic(
            **soft, stiffening=100.0, stretch_threshold=EPS_C, volume_threshold=EPS_C, transition_width=WIDTH
        )
    )
    linear = run_elbow(MembraneCorotatedLinear(**soft))
    band = 1.0 + EPS_C + WIDTH + 0.02
    summary = (
        f"max stretch: biphasic {biphasic['max_stretch']:.3f} (band <= {band:.2f}), "
        f"co-rotated linear {linear['max_stretch']:.3f}"
    )
    assert biphasic["max_stretch"] <= band, summary
    assert linear["max_stretch"] > biphasic["max_stretch"] + 0.15, summary
    assert biphasic["min_stretch"] >= 1.0 - EPS_C - WIDTH - 0.02, biphasic  # it stops compression too
    assert biphasic["inverted"] == 0, biphasic  # no skin triangle flips
    assert biphasic["normal_offset"] < 0.02 * RADIUS, biphasic  # and the profile is kept
