"""Terrains: specs, reproducibility, exact planar pieces, lunar limits, friction field, truth export, MuJoCo
agreement."""

from __future__ import annotations

import json
import math
import time

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_fleet.terrains import heightgrid
from sim_fleet.terrains.base import FrictionPatch, Terrain
from sim_fleet.terrains.friction import FrictionField, FrictionFieldParams, make_friction_field
from sim_fleet.terrains.lunar import LANDMARKS, LunarParams, make_lunar
from sim_fleet.terrains.mjspec import (
    GROUND_PRIORITY,
    PATCH_LIFT_M,
    PATCH_PRIORITY,
    PATCH_TILE_TOL_M,
    add_terrain_to_spec,
    ground_tile_name,
)
from sim_fleet.terrains.registry import TERRAINS, make_terrain, register_terrain

SLOPE_TOL_DEG = 0.05


@pytest.fixture(scope="module")
def lunar_fields() -> dict[int, Terrain]:
    return {seed: make_terrain(f"lunar:{seed}") for seed in range(4)}


def _plane_terrain(a: float, b: float, c: float) -> Terrain:
    n_y, n_x, s = 31, 41, 0.1
    x0, y0 = -1.3, 0.7
    xs = x0 + np.arange(n_x) * s
    ys = y0 + np.arange(n_y) * s
    xx, yy = np.meshgrid(xs, ys)
    return Terrain(name="plane", heights_m=a * xx + b * yy + c, origin_xy_m=(x0, y0), spacing_m=s)


def _ray_heights(model: mujoco.MjModel, data: mujoco.MjData, pts: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Height and geom id of the first surface below each point (a ray cast down from z = 10)."""
    geom = np.zeros(1, np.int32)
    z = np.empty(len(pts))
    ids = np.empty(len(pts), dtype=int)
    for k, (x, y) in enumerate(pts):
        dist = mujoco.mj_ray(model, data, np.array([x, y, 10.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1,
                             geom)
        z[k] = 10.0 - dist
        ids[k] = geom[0]
    return z, ids


def _compiled(terrain: Terrain) -> tuple[mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec()
    add_terrain_to_spec(terrain, spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


# ----- specs and the registry ---------------------------------------------------------------------

def test_unknown_spec_names_the_choices() -> None:
    with pytest.raises(ValueError, match=r"flat.*lunar:<seed>.*ramp:<deg>"):
        make_terrain("moon")


@pytest.mark.parametrize("spec", ["ramp", "ramp:steep", "ramp:80", "lunar:x", "flat:3", "ramp:nan"])
def test_bad_spec_arguments_raise(spec: str) -> None:
    with pytest.raises(ValueError):
        make_terrain(spec)


def test_registry_adds_a_terrain() -> None:
    def factory(arg: str | None, seed: int, cap: float, spec: str) -> Terrain:
        return Terrain(name=spec, heights_m=np.full((3, 3), float(arg or 0)), origin_xy_m=(0, 0),
                       spacing_m=1.0)

    register_terrain("table", factory, usage="table:<height>")
    try:
        assert make_terrain("table:0.7").height_at(1.0, 1.0) == pytest.approx(0.7)
        with pytest.raises(ValueError, match="table:<height>"):
            make_terrain("chair")
    finally:
        TERRAINS.pop("table")


def test_flat_field_and_routes() -> None:
    t = make_terrain("flat")
    assert t.name == "flat"
    assert np.all(t.heights_m == 0.0)
    xmin, ymin, xmax, ymax = t.bounds
    assert xmin <= -15 and ymin <= -15 and xmax >= 15 and ymax >= 15
    direct = t.route("direct")
    assert direct == [(-7.0, 0.0), (7.0, 0.0)] and math.dist(*direct) >= 12.0
    assert t.start_pose(direct) == (-7.0, 0.0, 0.0)
    assert t.route("loop")[0] == t.route("loop")[-1]


def test_custom_route_and_start_pose() -> None:
    t = make_terrain("flat")
    route = t.route("1,2; 1,5;4,5")
    assert route == [(1.0, 2.0), (1.0, 5.0), (4.0, 5.0)]
    assert t.start_pose(route) == pytest.approx((1.0, 2.0, math.pi / 2))
    with pytest.raises(ValueError, match="direct"):
        t.route("nowhere")
    with pytest.raises(ValueError, match="waypoint"):
        t.route("1,2;3")


def test_terrain_is_immutable() -> None:
    t = make_terrain("ramp:10")
    with pytest.raises(ValueError):
        t.heights_m[0, 0] = 1.0


# ----- ramp ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("deg", [5.0, 7.5, 10.0, 15.0, 20.0])
def test_ramp_heights_exact(deg: float) -> None:
    t = make_terrain(f"ramp:{deg:g}")
    assert t.name == f"ramp:{deg:g}"
    top = 3.0 * math.tan(math.radians(deg))
    for y in (-3.0, -2.0, 0.0, 1.3, 2.0, 3.0):
        xs = np.array([-8.0, -6.5, -6.0, -4.5, -3.0, -1.5, 0.0, 0.77, 1.5, 3.0, 3.7, 4.5, 6.0, 8.0])
        want = np.array([0, 0, 0, 0, top / 2, top, top, top, top, top / 2, top * 0.8 / 3, 0, 0, 0])
        np.testing.assert_allclose(t.height_at(xs, np.full_like(xs, y)), want, rtol=0, atol=1e-12)
    slope = math.radians(deg)
    np.testing.assert_allclose(t.normal_at(-3.0, 0.5), [-math.sin(slope), 0.0, math.cos(slope)], atol=1e-12)
    np.testing.assert_allclose(t.normal_at(3.0, 0.5), [math.sin(slope), 0.0, math.cos(slope)], atol=1e-12)
    np.testing.assert_allclose(t.normal_at(0.0, 0.5), [0.0, 0.0, 1.0], atol=1e-12)
    assert t.max_slope_deg() == pytest.approx(deg, abs=1e-9)
    assert t.route("direct") == [(-6.0, 0.0), (6.0, 0.0)]
    assert t.start_pose(t.route("reverse"))[2] == pytest.approx(math.pi)


# ----- bilinear lookup -----------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(a=st.floats(-2, 2), b=st.floats(-2, 2), c=st.floats(-5, 5),
       x=st.floats(-1.3, 2.7), y=st.floats(0.7, 3.7))
def test_height_at_is_exact_on_a_plane(a: float, b: float, c: float, x: float, y: float) -> None:
    t = _plane_terrain(a, b, c)
    assert float(t.height_at(x, y)) == pytest.approx(a * x + b * y + c, abs=1e-9)
    assert float(t.height_at_mesh(x, y)) == pytest.approx(a * x + b * y + c, abs=1e-9)
    n = np.array([-a, -b, 1.0]) / math.sqrt(a * a + b * b + 1)
    np.testing.assert_allclose(t.normal_at(x, y), n, atol=1e-9)


def test_height_at_vectorised_and_clamped() -> None:
    t = _plane_terrain(0.5, -0.25, 1.0)
    xs = np.array([[-5.0, 0.0], [1.0, 9.0]])
    ys = np.array([[0.0, 1.0], [10.0, 2.0]])
    got = t.height_at(xs, ys)
    assert got.shape == (2, 2)
    cx = np.clip(xs, -1.3, 2.7)
    cy = np.clip(ys, 0.7, 3.7)
    np.testing.assert_allclose(got, 0.5 * cx - 0.25 * cy + 1.0, atol=1e-12)
    assert t.normal_at(xs, ys).shape == (2, 2, 3)


def test_height_at_interpolates_samples() -> None:
    rng = np.random.default_rng(3)
    h = rng.normal(size=(5, 6))
    t = Terrain(name="r", heights_m=h, origin_xy_m=(1.0, -2.0), spacing_m=0.5)
    ii, jj = np.meshgrid(np.arange(5), np.arange(6), indexing="ij")
    np.testing.assert_allclose(t.height_at(1.0 + 0.5 * jj, -2.0 + 0.5 * ii), h, atol=1e-12)
    # the centre of cell (row 1, col 2) is the mean of its four samples
    assert float(t.height_at(1.0 + 0.5 * 2.5, -2.0 + 0.5 * 1.5)) == pytest.approx(h[1:3, 2:4].mean())


# ----- lunar -----------------------------------------------------------------------------------------

def test_lunar_reproducible_and_seed_in_spec_wins(lunar_fields: dict[int, Terrain]) -> None:
    again = make_terrain("lunar:3", seed=99)
    assert again.name == "lunar:3"
    np.testing.assert_array_equal(again.heights_m, lunar_fields[3].heights_m)
    by_arg = make_terrain("lunar", seed=3)
    assert by_arg.name == "lunar:3"
    np.testing.assert_array_equal(by_arg.heights_m, lunar_fields[3].heights_m)


def test_lunar_seeds_differ(lunar_fields: dict[int, Terrain]) -> None:
    for a in range(4):
        for b in range(a + 1, 4):
            assert np.abs(lunar_fields[a].heights_m - lunar_fields[b].heights_m).max() > 0.1


def test_lunar_leaves_the_global_rng_alone() -> None:
    np.random.seed(1234)
    expected = np.random.random(4)
    np.random.seed(1234)
    make_lunar(5)
    np.testing.assert_array_equal(np.random.random(4), expected)


def test_lunar_generation_is_fast() -> None:
    t0 = time.perf_counter()
    t = make_terrain("lunar:11")
    elapsed = time.perf_counter() - t0
    assert t.heights_m.shape == (441, 441)
    assert elapsed < 1.0, f"lunar generation took {elapsed:.2f} s"


def test_lunar_frame_landmarks_routes(lunar_fields: dict[int, Terrain]) -> None:
    t = lunar_fields[0]
    xmin, ymin, xmax, ymax = t.bounds
    assert xmin <= -10 and ymin <= -10 and xmax >= 10 and ymax >= 10
    assert t.landmarks == LANDMARKS
    assert t.route("direct") == [(-8.0, -8.0), (8.0, 8.0)]
    assert t.route("via-a") == [(-8.0, -8.0), (-4.0, 6.0), (8.0, 8.0)]
    assert t.route("via-b") == [(-8.0, -8.0), (6.0, -4.0), (8.0, 8.0)]
    assert t.start_pose(t.route("direct")) == pytest.approx((-8.0, -8.0, math.pi / 4))


@pytest.mark.parametrize("seed", range(4))
def test_lunar_range_and_slopes(lunar_fields: dict[int, Terrain], seed: int) -> None:
    t = lunar_fields[seed]
    feats = t.features
    assert np.abs(t.heights_m).max() <= 1.5 + 1e-12
    assert np.ptp(t.heights_m) > 1.0                      # undulating, not flat
    craters, rocks = feats["craters"], feats["rocks"]
    assert 8 <= len(craters) <= 12 and len(rocks) >= 100
    cap = feats["crater_wall_max_deg"]
    for c in craters:
        assert 2 * c.radius_m <= 2.5 + 1e-12 and c.depth_m + c.rim_height_m <= 1.0
        wall = t.max_slope_deg(lambda x, y, c=c: np.hypot(x - c.x_m, y - c.y_m) <= c.outer_radius_m + 0.1)
        assert wall <= cap + SLOPE_TOL_DEG
    for r in rocks:
        assert 0.05 <= r.radius_m <= 0.30 and 0.0 < r.height_m <= 0.05
    # away from craters and rocks, the undulation alone: walkable
    def open_ground(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        free = np.ones(np.shape(x), dtype=bool)
        for c in craters:
            free &= np.hypot(x - c.x_m, y - c.y_m) > c.outer_radius_m + 0.1
        for r in rocks:
            free &= np.hypot(x - r.x_m, y - r.y_m) > r.radius_m + 0.1
        return free
    assert t.max_slope_deg(open_ground) <= feats["undulation_max_deg"] + SLOPE_TOL_DEG
    # at least one crater reaches the cap (the cap does bind), no crater is flattened away
    walls = [t.max_slope_deg(lambda x, y, c=c: np.hypot(x - c.x_m, y - c.y_m) <= c.outer_radius_m)
             for c in craters]
    assert max(walls) >= cap - 1.0 and min(walls) > 5.0


def test_lunar_crater_cap_is_a_parameter() -> None:
    t = make_terrain("lunar:2", crater_wall_max_deg=20.0)
    assert t.features["crater_wall_max_deg"] == 20.0
    for c in t.features["craters"]:
        wall = t.max_slope_deg(lambda x, y, c=c: np.hypot(x - c.x_m, y - c.y_m) <= c.outer_radius_m + 0.1)
        assert wall <= 20.0 + SLOPE_TOL_DEG


@pytest.mark.parametrize("seed", range(4))
def test_landmarks_clear_and_level(lunar_fields: dict[int, Terrain], seed: int) -> None:
    t = lunar_fields[seed]
    for lx, ly in t.landmarks.values():
        for c in t.features["craters"]:
            assert math.hypot(c.x_m - lx, c.y_m - ly) - c.outer_radius_m >= 1.5
        for r in t.features["rocks"]:
            assert math.hypot(r.x_m - lx, r.y_m - ly) - r.radius_m >= 1.5
        near = t.max_slope_deg(lambda x, y, lx=lx, ly=ly: np.hypot(x - lx, y - ly) <= 0.5)
        assert near <= 5.0, f"landmark ({lx}, {ly}) stands on a {near:.1f} deg slope"


def test_rocks_are_reproducible_with_or_without() -> None:
    """Rocks are drawn last: a field without rocks has the same undulation and craters."""
    a = make_lunar(4)
    b = make_lunar(4, params=LunarParams(n_rocks=0))
    assert a.features["craters"] == b.features["craters"]


# ----- ground truth -----------------------------------------------------------------------------------

@pytest.mark.parametrize("spec,res", [("lunar:1", 0.05), ("lunar:1", 0.25), ("ramp:12.5", 0.1)])
def test_export_truth(tmp_path, spec: str, res: float) -> None:
    t = make_terrain(spec)
    t.export_truth(tmp_path, res_m=res)
    data = np.load(tmp_path / "terrain_truth.npy")
    meta = json.loads((tmp_path / "terrain_truth.json").read_text())
    assert data.dtype == np.float32
    assert meta["terrain"] == spec and meta["res"] == res and meta["shape"] == list(data.shape)
    xmin, ymin, xmax, ymax = t.bounds
    ix0, iy0 = math.ceil(xmin / res - 0.5), math.ceil(ymin / res - 0.5)
    ix1, iy1 = math.floor(xmax / res - 0.5), math.floor(ymax / res - 0.5)
    assert data.shape == (iy1 - iy0 + 1, ix1 - ix0 + 1)
    assert meta["origin"] == pytest.approx([ix0 * res, iy0 * res])
    rng = np.random.default_rng(0)
    for r, c in zip(rng.integers(0, data.shape[0], 50), rng.integers(0, data.shape[1], 50), strict=True):
        x = meta["origin"][0] + (c + 0.5) * res
        y = meta["origin"][1] + (r + 0.5) * res
        assert data[r, c] == np.float32(t.height_at(x, y))


def test_truth_raster_bbox_follows_the_rest_convention() -> None:
    t = make_terrain("ramp:10")
    data, meta = t.truth_raster(0.25, bbox=(-1.1, -0.3, 2.0, 0.6))
    # centres in [-1.1, 2.0]: -0.875 .. 1.875 (ix -4 .. 7); in [-0.3, 0.6]: -0.125 .. 0.375 (iy -1 .. 1)
    assert meta["origin"] == [-1.0, -0.25] and meta["shape"] == [3, 12] and data.shape == (3, 12)
    assert data[0, 0] == np.float32(t.height_at(-0.875, -0.125))
    assert data[-1, -1] == np.float32(t.height_at(1.875, 0.375))


# ----- MuJoCo ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("spec", ["lunar:2", "ramp:15", "flat"])
def test_mujoco_hfield_matches_height_at(spec: str) -> None:
    """Ray casts onto the compiled height field equal MuJoCo's triangulation of the samples (to float32
    precision) and the bilinear ground truth within the cell's twist |h00 + h11 - h10 - h01| / 4, the
    largest gap between the bilinear patch and its two triangles (zero on planar pieces)."""
    t = make_terrain(spec)
    model, data = _compiled(t)
    rng = np.random.default_rng(1)
    xmin, ymin, xmax, ymax = t.bounds
    pts = rng.uniform([xmin + 1e-3, ymin + 1e-3], [xmax - 1e-3, ymax - 1e-3], size=(1500, 2))
    z, ids = _ray_heights(model, data, pts)
    assert np.all(model.geom_type[ids] == mujoco.mjtGeom.mjGEOM_HFIELD)
    # the tile a ray lands on carries the field's friction there (no seam lies within 1e-9 of a point)
    np.testing.assert_allclose(model.geom_friction[ids, 0], t.friction_at(pts[:, 0], pts[:, 1]), rtol=1e-12)
    fp32 = 1e-6 * max(1.0, float(np.ptp(t.heights_m)))
    np.testing.assert_allclose(z, t.height_at_mesh(pts[:, 0], pts[:, 1]), rtol=0, atol=fp32 + 1e-6)
    h = t.heights_m
    j = np.clip(np.floor((pts[:, 0] - xmin) / t.spacing_m).astype(int), 0, h.shape[1] - 2)
    i = np.clip(np.floor((pts[:, 1] - ymin) / t.spacing_m).astype(int), 0, h.shape[0] - 2)
    twist = np.abs(h[i, j] + h[i + 1, j + 1] - h[i, j + 1] - h[i + 1, j]) / 4
    gap = np.abs(z - t.height_at(pts[:, 0], pts[:, 1]))
    assert np.all(gap <= twist + fp32 + 1e-6)
    assert gap.max() < 0.01                     # and under 1 cm anywhere we looked (rocks included)


def test_sphere_rests_on_the_hfield() -> None:
    t = make_terrain("ramp:15")
    spec = mujoco.MjSpec()
    spec.option.gravity = [0.0, 0.0, -1.62]
    add_terrain_to_spec(t, spec)
    body = spec.worldbody.add_body(name="ball", pos=[0.3, 0.2, 1.2])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], mass=1.0)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=1500)
    assert data.qpos[2] == pytest.approx(float(t.height_at(0.3, 0.2)) + 0.05, abs=2e-3)


def test_patch_geoms_have_patch_friction_and_priority() -> None:
    patches = [FrictionPatch(-5.0, -1.0, -3.5, 1.0, mu=0.1), FrictionPatch(-7.0, -1.0, -5.5, 1.0, mu=0.2)]
    t = make_terrain("ramp:15", patches=patches, friction_field=None)
    assert t.patches == tuple(patches) and t.friction_field is None
    model, data = _compiled(t)
    names = [model.geom(g).name for g in range(model.ngeom)]
    assert names[0] == "terrain" and model.geom_friction[0][0] == pytest.approx(0.8)
    for i, p in enumerate(patches):
        geoms = [g for g, n in enumerate(names) if n.startswith(f"terrain_patch{i}_")]
        assert geoms
        for g in geoms:
            assert model.geom_friction[g][0] == pytest.approx(p.mu)
            assert model.geom_priority[g] == PATCH_PRIORITY > model.geom_priority[0]
    # across the slope break at x = -4.5 the first patch is two boxes, the flat one is one box
    assert sum(n.startswith("terrain_patch0_") for n in names) == 2
    assert sum(n.startswith("terrain_patch1_") for n in names) == 1
    rng = np.random.default_rng(2)
    pts = rng.uniform([-4.99, -0.99], [-3.51, 0.99], size=(300, 2))
    z, ids = _ray_heights(model, data, pts)
    assert all(names[g].startswith("terrain_patch0_") for g in ids)
    np.testing.assert_allclose(z - t.height_at(pts[:, 0], pts[:, 1]), PATCH_LIFT_M, atol=1e-6)


def test_patch_follows_lunar_ground() -> None:
    t = make_terrain("lunar:2", patches=[FrictionPatch(-3.0, -3.0, -1.0, -1.0, mu=0.1)])
    model, data = _compiled(t)
    rng = np.random.default_rng(3)
    pts = rng.uniform([-2.99, -2.99], [-1.01, -1.01], size=(400, 2))
    z, ids = _ray_heights(model, data, pts)
    assert np.all(ids > 0)
    lift = z - np.maximum(t.height_at(pts[:, 0], pts[:, 1]), t.height_at_mesh(pts[:, 0], pts[:, 1]))
    assert lift.min() >= PATCH_LIFT_M - 1e-4
    assert lift.max() <= PATCH_LIFT_M + PATCH_TILE_TOL_M + 1e-4


def test_foot_on_a_patch_touches_only_the_patch() -> None:
    """A resting sphere on a patch has one contact partner, the patch, with the patch's friction."""
    t = make_terrain("ramp:10", patches=[FrictionPatch(-1.0, -1.0, 1.0, 1.0, mu=0.1)])
    spec = mujoco.MjSpec()
    spec.option.gravity = [0.0, 0.0, -1.62]
    add_terrain_to_spec(t, spec)
    body = spec.worldbody.add_body(name="foot", pos=[0.0, 0.0, float(t.height_at(0.0, 0.0)) + 0.1])
    body.add_freejoint()
    body.add_geom(name="foot", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0, 0], mass=0.5,
                  friction=[0.8, 0.005, 0.0001])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=1000)
    foot = model.geom("foot").id
    partners = {int(c.geom1 if c.geom2 == foot else c.geom2) for c in data.contact[: data.ncon]}
    assert partners and all(model.geom(g).name.startswith("terrain_patch0_") for g in partners)
    assert all(c.friction[0] == pytest.approx(0.1) for c in data.contact[: data.ncon])


def test_patch_validation_and_lookup() -> None:
    with pytest.raises(ValueError):
        FrictionPatch(1.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        FrictionPatch(0.0, 0.0, 1.0, 1.0, mu=0.0)
    with pytest.raises(ValueError, match="off the terrain"):
        make_terrain("ramp:10", patches=[FrictionPatch(7.0, 0.0, 9.0, 1.0)])
    p = FrictionPatch(0.0, 0.0, 1.0, 1.0, mu=0.15)
    t = make_terrain("flat", patches=[p], friction_field=None)
    assert t.patch_at(0.5, 0.5) == p and t.patch_at(2.0, 0.5) is None
    np.testing.assert_allclose(t.friction_at([0.5, 2.0], [0.5, 0.5], ground_mu=0.7), [0.15, 0.7])


def test_cell_max_gradient_bounds_triangle_slopes() -> None:
    rng = np.random.default_rng(4)
    h = rng.normal(size=(7, 9))
    g = heightgrid.cell_max_gradient(h, 0.5)
    gx, gy = heightgrid.cell_corner_gradients(h, 0.5)
    np.testing.assert_allclose(g, np.sqrt(gx**2 + gy**2).max(axis=0))
    # MuJoCo's triangles (00, 10, 11) and (00, 01, 11): their gradients are corner gradients
    lower = np.hypot((h[:-1, 1:] - h[:-1, :-1]) / 0.5, (h[1:, 1:] - h[:-1, 1:]) / 0.5)
    upper = np.hypot((h[1:, 1:] - h[1:, :-1]) / 0.5, (h[1:, :-1] - h[:-1, :-1]) / 0.5)
    assert np.all(np.maximum(lower, upper) <= g + 1e-12)


def test_cli_renders_png(tmp_path) -> None:
    from sim_fleet.terrains.__main__ import main

    out = tmp_path / "lunar.png"
    assert main(["lunar:1", "--png", str(out), "--patch=-2,-2,0,0,0.1", "--truth", str(tmp_path)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "terrain_truth.npy").exists() and (tmp_path / "terrain_friction.npy").exists()
    assert main(["ramp:5", "--no-friction-field", "--truth", str(tmp_path / "off")]) == 0
    assert json.loads((tmp_path / "off" / "terrain_friction.json").read_text())["field"] is None


# ----- friction field ----------------------------------------------------------------------------------

def test_friction_field_is_seeded_tiled_and_leaves_the_heights_alone() -> None:
    on, off = make_terrain("lunar:3"), make_terrain("lunar:3", friction_field=None)
    assert off.friction_field is None and on.friction_field is not None
    np.testing.assert_array_equal(on.heights_m, off.heights_m)  # a stream of its own
    field = on.friction_field
    assert field.tile_m == pytest.approx(2.0) and field.mu.shape == (11, 11)  # 22 m at 2 m
    assert field.mu.min() >= 0.4 and field.mu.max() <= 0.9 and np.ptp(field.mu) > 0.3
    np.testing.assert_array_equal(make_terrain("lunar:3").friction_field.mu, field.mu)
    assert not np.array_equal(make_terrain("lunar:4").friction_field.mu, field.mu)
    again = make_terrain("lunar:3", friction_field=FrictionFieldParams(seed=5)).friction_field
    assert not np.array_equal(again.mu, field.mu)
    # the ramp's 16 x 7 m grid: 8 x 4 tiles, the top row 1 m tall; scouts of any seed share the field
    ramp = make_terrain("ramp:10", seed=3)
    assert ramp.friction_field.mu.shape == (4, 8)
    np.testing.assert_array_equal(ramp.friction_field.mu, make_terrain("ramp:10", seed=8).friction_field.mu)


def test_friction_at_is_constant_per_tile_with_patches_on_top() -> None:
    patch = FrictionPatch(-0.5, -0.5, 0.5, 0.5, mu=0.1)
    t = make_terrain("ramp:10", patches=[patch])
    field = t.friction_field
    x0, y0 = t.origin_xy_m
    rng = np.random.default_rng(5)
    for ty, tx in ((0, 0), (1, 3), (3, 7)):
        xa, ya = x0 + tx * field.tile_m, y0 + ty * field.tile_m
        xs = rng.uniform(xa + 1e-6, min(xa + field.tile_m, t.bounds[2]) - 1e-6, 50)
        ys = rng.uniform(ya + 1e-6, min(ya + field.tile_m, t.bounds[3]) - 1e-6, 50)
        off_patch = ~patch.contains(xs, ys)
        np.testing.assert_array_equal(t.friction_at(xs, ys)[off_patch], field.mu[ty, tx])
    assert float(t.friction_at(0.0, 0.0)) == 0.1
    # a seam sample belongs to the tile above / right of it; off the grid the nearest tile answers
    assert float(t.friction_at(x0 + field.tile_m, y0 + 0.3)) == field.mu[0, 1]
    assert float(t.friction_at(x0 - 5.0, y0 - 5.0)) == field.mu[0, 0]
    np.testing.assert_array_equal(make_terrain("flat", friction_field=None).friction_at([0, 3], [1, 2], 0.7),
                                  [0.7, 0.7])


def test_friction_field_validation() -> None:
    with pytest.raises(ValueError, match="mu_min"):
        FrictionFieldParams(mu_min=0.9, mu_max=0.4)
    with pytest.raises(ValueError, match="tile_m"):
        FrictionFieldParams(tile_m=0.0)
    with pytest.raises(ValueError, match="seed"):
        FrictionFieldParams(seed=-1)
    with pytest.raises(ValueError, match="shape"):
        FrictionField(np.ones((2, 2)), (0.0, 0.0), 0.1, 10, (41, 41))
    field = make_friction_field((31, 41), (0.0, 0.0), 0.1, 0)
    with pytest.raises(ValueError, match="not the terrain's"):
        Terrain(name="p", heights_m=np.zeros((31, 41)), origin_xy_m=(1.0, 0.0), spacing_m=0.1,
                friction_field=field)


def test_ground_is_one_hfield_per_tile_with_its_mu_and_no_step_at_the_seams() -> None:
    """Adjacent tiles share their edge samples: rays either side of every seam, a nanometre or a micron
    away, see the same height, MuJoCo's triangulation of the whole grid, which on the ramp is the exact
    bilinear truth. (A ray exactly on a seam along x is a degenerate case of ``mj_ray``, which sometimes
    misses both tiles' edge triangles there; contacts do not go through it: see the rolling ball.)"""
    for spec in ("ramp:20", "lunar:2"):
        t = make_terrain(spec)
        field = t.friction_field
        model, data = _compiled(t)
        nty, ntx = field.mu.shape
        assert model.ngeom == nty * ntx
        for ty in range(nty):
            for tx in range(ntx):
                g = model.geom(ground_tile_name("terrain", ty, tx))
                assert g.friction[0] == field.mu[ty, tx] and g.priority[0] == GROUND_PRIORITY
        xmin, ymin, xmax, ymax = t.bounds
        rng = np.random.default_rng(6)
        seams_x = t.origin_xy_m[0] + field.tile_m * np.arange(1, ntx)
        seams_y = t.origin_xy_m[1] + field.tile_m * np.arange(1, nty)
        along = rng.uniform(ymin + 1e-3, ymax - 1e-3, (seams_x.size, 40))
        for eps in (-1e-6, -1e-9, 1e-9, 1e-6):
            pts = np.concatenate([np.column_stack([np.repeat(seams_x + eps, 40), along.ravel()]),
                                  np.column_stack([rng.uniform(xmin + 1e-3, xmax - 1e-3, seams_y.size * 40),
                                                   np.repeat(seams_y + eps, 40)])])
            z, _ = _ray_heights(model, data, pts)
            np.testing.assert_allclose(z, t.height_at_mesh(pts[:, 0], pts[:, 1]), rtol=0, atol=2e-6)
            if spec.startswith("ramp"):
                np.testing.assert_allclose(z, t.height_at(pts[:, 0], pts[:, 1]), rtol=0, atol=2e-6)


def test_a_ball_rolls_across_seams_without_a_bump() -> None:
    """A ball rolling diagonally over flat ground crosses tile seams along x and y at constant height,
    and each of its contacts has the friction of the tile under the contact point (tile priority over
    the ball's own 0.8)."""
    t = make_terrain("flat")
    spec = mujoco.MjSpec()
    spec.option.gravity = [0.0, 0.0, -1.62]
    add_terrain_to_spec(t, spec)
    body = spec.worldbody.add_body(name="ball", pos=[-7.6, 0.3, 0.05])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], mass=1.0, friction=[0.8, 0.005, 1e-4])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=250)  # settle
    data.qvel[0:2] = (1.0, 0.6)  # rolling along (1, 0.6) m/s: angular velocity z x v / r
    data.qvel[3:5] = (-0.6 / 0.05, 1.0 / 0.05)
    zs, mus = [], []
    seen: set[tuple[int, ...]] = set()
    for _ in range(2500):  # 5 s, ~5 x 3 m from (-7.6, 0.3): seams at x = -7, -5, -3, -1 and y = 1, 3
        mujoco.mj_step(model, data)
        zs.append(float(data.qpos[2]))
        for c in data.contact[: data.ncon]:
            mus.append((float(c.friction[0]), float(t.friction_at(c.pos[0], c.pos[1]))))
            seen.add(tuple(t.friction_field.tile_index(c.pos[0], c.pos[1])))
    assert data.qpos[0] > -3.0 and data.qpos[1] > 3.0 and len(seen) >= 6
    assert np.ptp(zs) < 1e-4
    got, want = np.array(mus).T
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_robot_feet_take_the_field_friction() -> None:
    """The real robot's feet (friction 0.8) standing on field tiles (some below, some above 0.8): every
    foot-ground contact's μ is ``friction_at`` of its contact point."""
    from sim_fleet.world import build_world

    t = make_terrain("lunar:7")
    model, info = build_world("laikago", t)
    data = mujoco.MjData(model)
    x0, y0 = t.landmarks["P_o"]
    data.qpos[0:3] = (x0, y0, float(t.height_at(x0, y0)) + 0.6)
    feet = set(info.foot_geoms.tolist())
    pairs: list[tuple[float, float]] = []
    for _ in range(20):  # falls, bounces and lands in a heap: feet, knees, maybe the trunk
        mujoco.mj_step(model, data, nstep=150)
        pairs = [(float(c.friction[0]), float(t.friction_at(c.pos[0], c.pos[1])))
                 for c in data.contact[: data.ncon] if {int(c.geom[0]), int(c.geom[1])} & feet]
        if len(pairs) >= 2:
            break
    assert pairs
    got, want = np.array(pairs).T
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_export_truth_writes_the_friction_raster(tmp_path) -> None:
    patch = FrictionPatch(-1.0, -1.0, 1.0, 1.0, mu=0.1)
    t = make_terrain("ramp:10", patches=[patch])
    t.export_truth(tmp_path, res_m=0.1)
    heights_meta = json.loads((tmp_path / "terrain_truth.json").read_text())
    mu = np.load(tmp_path / "terrain_friction.npy")
    meta = json.loads((tmp_path / "terrain_friction.json").read_text())
    assert mu.dtype == np.float32 and list(mu.shape) == meta["shape"] == heights_meta["shape"]
    assert meta["origin"] == heights_meta["origin"] and meta["res"] == 0.1
    assert meta["field"]["tile_m"] == pytest.approx(2.0) and meta["field"]["mu_min"] == 0.4
    rr, cc = np.meshgrid(np.arange(mu.shape[0]), np.arange(mu.shape[1]), indexing="ij")
    x = meta["origin"][0] + (cc + 0.5) * 0.1
    y = meta["origin"][1] + (rr + 0.5) * 0.1
    np.testing.assert_array_equal(mu, t.friction_at(x, y).astype(np.float32))
    assert mu.min() == np.float32(0.1)
    tiles_mu = t.friction_field.mu.astype(np.float32).ravel().tolist()
    assert set(np.unique(mu).tolist()) <= {np.float32(0.1).item(), *tiles_mu}
    make_terrain("flat", friction_field=None).export_truth(tmp_path / "off", res_m=1.0)
    off = json.loads((tmp_path / "off" / "terrain_friction.json").read_text())
    assert off["field"] is None and off["ground_mu"] == 0.8
    assert np.all(np.load(tmp_path / "off" / "terrain_friction.npy") == np.float32(0.8))
