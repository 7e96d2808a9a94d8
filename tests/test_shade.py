"""Tests of the light simulation stage (shadowqr.simulate.shade, paper eqs. 1-4)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shadowqr.simulate.shade import SHADOW_TOLERANCE_MM, Shader, simulate
from shadowqr.simulate.bounce import wall_view
from shadowqr.datatypes import Images, ShadeConfig

DX = 0.3  # mm per sample
S = 5  # samples per module


def light(elev_deg: float, az_deg: float = 0.0) -> np.ndarray:
    """Unit light in frame coordinates; azimuth 0 = +u (columns), 90 = +v (rows)."""
    e, a = math.radians(elev_deg), math.radians(az_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def blocks(module_heights, s: int = S) -> np.ndarray:
    return np.kron(np.asarray(module_heights, dtype=float), np.ones((s, s)))


def module_planes(rng, kr, kc, s, dx, p_base=0.5, g_max=0.3, local_max=0.1):
    """Heights that are planar per module, with known continuity.

    'Base' modules all lie on one global plane (their shared borders are continuous); every
    other module is that plane + an offset of 1, 2 or -1 mm (never equal for neighbours) +
    its own tilt, so its borders are walls. Returns (heights, params) with params
    (base, off, lx, ly, G) for the reference surface.
    """
    base = rng.random((kr, kc)) < p_base
    G = rng.uniform(-g_max, g_max, 2)
    I, J = np.mgrid[0:kr, 0:kc]
    off = np.where(base, 0.0, np.array([1.0, 2.0, -1.0])[(I + 2 * J) % 3])
    lx = np.where(base, 0.0, rng.uniform(-local_max, local_max, (kr, kc)))
    ly = np.where(base, 0.0, rng.uniform(-local_max, local_max, (kr, kc)))
    params = (base, off, lx, ly, G)
    r, c = np.mgrid[0:kr * s, 0:kc * s]
    h = plane_surface(params, s, dx, c + 0.5, r + 0.5, r // s, c // s)
    return h, params


def plane_surface(params, s, dx, X, Y, I, J):
    """Height of module (I, J)'s plane at sample coordinates (X, Y)."""
    base, off, lx, ly, G = params
    xc = (J * s + 0.5 * s) * dx
    yc = (I * s + 0.5 * s) * dx
    x, y = X * dx, Y * dx
    return G[0] * x + G[1] * y + off[I, J] + lx[I, J] * (x - xc) + ly[I, J] * (y - yc)


# -- flat and tilted planes ------------------------------------------------------------------


@pytest.mark.parametrize("az", [0.0, 90.0, 180.0, 270.0, 30.0, 45.0, 123.0])
def test_flat_plane_is_white(az):
    h = np.full((40, 45), 2.5)
    sh = Shader(DX, S)
    l = light(20.0, az)
    assert np.all(sh.normals(h) == np.array([0.0, 0.0, 1.0]))
    assert np.all(sh.ambient_occlusion(h) == 1.0)
    assert np.all(sh.visibility(h, l))
    assert np.all(sh.directional(h, l) == l[2])
    assert l[2] == pytest.approx(math.sin(math.radians(20.0)), abs=1e-15)
    im = sh.images(h, h, l)
    assert isinstance(im, Images)
    for g in (im.U, im.Qa, im.Qad):
        assert g.shape == h.shape and g.dtype == np.float64
        assert np.all(g == 1.0)


def test_light_overhead_lights_everything():
    rng = np.random.default_rng(1)
    h = blocks(rng.uniform(0, 2, (6, 6)))
    sh = Shader(DX, S)
    assert np.all(sh.visibility(h, [0.0, 0.0, 1.0]))
    assert np.all(sh.directional(h, [0.0, 0.0, 2.0]) == 1.0)  # normalised


@pytest.mark.parametrize("az", [0.0, 180.0, 90.0, 30.0, 200.0])
@pytest.mark.parametrize("method", ["auto", "march"])
def test_plane_facing_away_steeper_than_light_is_dark(az, method):
    elev = 20.0
    l = light(elev, az)
    d = np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
    a = math.tan(math.radians(elev + 5.0))  # rises toward the light faster than the ray
    r, c = np.mgrid[0:40, 0:40]
    h = a * DX * (c * d[0] + r * d[1])
    sh = Shader(DX, S)
    assert np.all(sh.directional(h, l) == 0.0)
    vis = sh.visibility(h, l, method=method)
    # self-shadowed everywhere, except where the ray leaves the grid before the next line
    assert vis.mean() < 0.1
    if az == 0.0:
        assert not vis[:, :-1].any() and vis[:, -1].all()
    if az == 180.0:
        assert not vis[:, 1:].any() and vis[:, 0].all()
    if az == 90.0:
        assert not vis[:-1, :].any() and vis[-1, :].all()


@pytest.mark.parametrize("az", [0.0, 270.0, 30.0, 135.0])
@pytest.mark.parametrize("method", ["auto", "march"])
def test_tilted_planes_toward_the_light_are_lit(az, method):
    """No staircase self-shadowing on a smooth slope, even one rising at 0.9 x the ray."""
    elev = 20.0
    l = light(elev, az)
    d = np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
    T = math.tan(math.radians(elev))
    r, c = np.mgrid[0:40, 0:40]
    sh = Shader(DX, S)
    for a in (-0.8, 0.3 * T, 0.6 * T, 0.9 * T):
        h = a * DX * (c * d[0] + r * d[1])
        assert np.all(sh.visibility(h, l, method=method)), a
        expected = (-a * math.cos(math.radians(elev)) + math.sin(math.radians(elev))) \
            / math.sqrt(1 + a * a)
        np.testing.assert_allclose(sh.directional(h, l), expected, rtol=0, atol=1e-12)


def test_tilted_plane_ambient_occlusion_is_one_away_from_edges():
    r, c = np.mgrid[0:60, 0:60]
    sh = Shader(DX, S)
    R = int(sh.ao_radius_samples) + 1
    for gx, gy in [(0.2, 0.0), (0.3, -0.15), (-0.5, 0.4)]:
        h = DX * (gx * c + gy * r) + 7.0
        ao = sh.ambient_occlusion(h)
        assert np.all(ao <= 1.0) and np.all(ao >= 0.0)
        np.testing.assert_allclose(ao[R:-R, R:-R], 1.0, rtol=0, atol=2e-6)


# -- trenches, pits and steps ----------------------------------------------------------------


def test_trench_along_light_is_lit_across_is_shadowed():
    k = 8
    sh = Shader(DX, S)
    l = light(20.0, 0.0)  # from +u: rays run along the rows
    depth = 1.0  # > s * dx * tan(20) = 0.546
    along = np.zeros((k, k))
    along[3, :] = -depth  # a trench along u (one module row)
    h = blocks(along)
    floor = h < -0.5
    od = sh.directional(h, l)
    assert np.all(sh.visibility(h, l)[floor])
    assert np.all(od[floor] == l[2])
    across = along.T.copy()  # a trench along v, crossing the rays
    h2 = blocks(across)
    floor2 = h2 < -0.5
    assert not np.any(sh.visibility(h2, l)[floor2])
    assert np.all(sh.directional(h2, l)[floor2] == 0.0)
    # the top around the trench stays lit (the light falls away from the trench's far wall)
    assert np.all(sh.visibility(h2, l)[~floor2])


def _pit(depth_floor, k=8):
    """2 x 2-module pit (rows/cols 10..19) in a flat top at 0; lit edge at X = 20 for +u."""
    h = np.zeros((k * S, k * S))
    h[10:20, 10:20] = depth_floor
    return h


@pytest.mark.parametrize("method", ["auto", "march"])
def test_pit_floor_just_below_the_ray_through_the_lit_edge_is_shadowed(method):
    elev = 20.0
    T = math.tan(math.radians(elev))
    sh = Shader(DX, S)
    far = 20 - 10.5  # samples from the farthest floor centre (col 10) to the lit edge
    cols = np.arange(10, 20)
    dist = (20 - (cols + 0.5)) * DX  # mm from each floor column to the edge

    # floor exactly on the ray through the edge for the farthest sample: grazing = lit
    h0 = _pit(-far * DX * T)
    v0 = sh.visibility(h0, light(elev), method=method)[10:20, 10:20]
    assert np.all(v0[:, 0]) and not np.any(v0[:, 1:])

    # Delta = 0.01 mm deeper: every floor sample is shadowed
    delta = 0.01
    d = far * DX * T + delta
    h = _pit(-d)
    v = sh.visibility(h, light(elev), method=method)
    assert not np.any(v[10:20, 10:20])
    assert np.all(v[h == 0.0])  # the top is lit
    assert np.all(sh.directional(h, light(elev))[10:20, 10:20] == 0.0)

    # the same pit under a light 3 degrees higher: the far part of the floor is lit
    T3 = math.tan(math.radians(elev + 3.0))
    v3 = sh.visibility(h, light(elev + 3.0), method=method)[10:20, 10:20]
    expected = dist * T3 >= d
    assert expected.any() and not expected.all()
    assert np.all(v3 == expected[None, :])
    assert np.all(v3[:, :2]) and not np.any(v3[:, 2:])  # cols 10, 11 (8.5, 9.5 samples away)


@pytest.mark.parametrize("method", ["auto", "march"])
def test_floor_sloped_along_the_ray_is_shadowed_then_lit_a_bit_higher(method):
    """A floor following the shadow line Delta below it (one module) is not self-shadowed."""
    elev, delta = 20.0, 0.01
    T, T3 = math.tan(math.radians(elev)), math.tan(math.radians(elev + 3.0))
    h = np.zeros((8 * S, 8 * S))
    cols = np.arange(15, 20)
    dist = (20 - (cols + 0.5)) * DX
    h[15:20, 15:20] = -(dist * T + delta)[None, :]
    sh = Shader(DX, S)
    assert not np.any(sh.visibility(h, light(elev), method=method)[15:20, 15:20])
    v3 = sh.visibility(h, light(elev + 3.0), method=method)[15:20, 15:20]
    expected = dist * (T3 - T) > delta + SHADOW_TOLERANCE_MM
    assert expected.sum() == 4
    assert np.all(v3 == expected[None, :])


# -- fast path vs general march vs references ------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kr=st.integers(1, 6), kc=st.integers(1, 6), s=st.integers(1, 5),
       axis=st.sampled_from([0.0, 90.0, 180.0, 270.0]), elev=st.floats(3.0, 70.0),
       seed=st.integers(0, 2**31 - 1), constant=st.booleans())
def test_axis_fast_path_equals_general_march(kr, kc, s, axis, elev, seed, constant):
    rng = np.random.default_rng(seed)
    if constant:
        h = blocks(np.round(rng.uniform(-2, 2, (kr, kc)), 2), s)
    else:
        h, _ = module_planes(rng, kr, kc, s, DX)
    sh = Shader(DX, s)
    l = light(elev, axis)
    fast = sh.visibility(h, l, method="axis")
    march = sh.visibility(h, l, method="march")
    np.testing.assert_array_equal(fast, march)
    assert np.array_equal(fast, sh.visibility(h, l))  # 'auto' takes the fast path


def _reference_boxes(Hm, s, dx, l):
    """Exact visibility over heights constant per module: the ray against module prisms."""
    kr, kc = Hm.shape
    hor = math.hypot(l[0], l[1])
    dX, dY, T = l[0] / hor, l[1] / hor, l[2] / hor
    r, c = np.mgrid[0:kr * s, 0:kc * s]
    X0, Y0 = c + 0.5, r + 0.5
    h0 = Hm[r // s, c // s]
    vis = np.ones(r.shape, dtype=bool)

    def slab(p0, d, lo, hi):
        if abs(d) < 1e-15:
            inside = (p0 >= lo) & (p0 <= hi)
            return np.where(inside, -np.inf, np.inf), np.where(inside, np.inf, -np.inf)
        t0, t1 = (lo - p0) / d, (hi - p0) / d
        return np.minimum(t0, t1), np.maximum(t0, t1)

    for i in range(kr):
        for j in range(kc):
            ax, bx = slab(X0, dX, j * s, (j + 1) * s)
            ay, by = slab(Y0, dY, i * s, (i + 1) * s)
            t_in, t_out = np.maximum(ax, ay), np.minimum(bx, by)
            crosses = (t_out >= t_in) & (t_out >= 0)
            z = h0 + np.maximum(t_in, 0.0) * dx * T
            vis &= ~(crosses & (Hm[i, j] > z + SHADOW_TOLERANCE_MM))
    return vis


def test_general_march_matches_exact_box_reference():
    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(12):
        kr, kc, s = rng.integers(2, 8), rng.integers(2, 8), int(rng.integers(1, 6))
        Hm = rng.uniform(0.0, 2.0, (kr, kc))
        az = rng.uniform(0, 360)
        elev = rng.uniform(8, 45)
        l = light(elev, az)
        sh = Shader(DX, s)
        got = sh.visibility(blocks(Hm, s), l)
        ref = _reference_boxes(Hm, s, DX, l)
        np.testing.assert_array_equal(got, ref, err_msg=f"trial {trial} az={az} elev={elev}")
        checked += (~ref).sum()
    assert checked > 100  # the fields did cast shadows


def test_general_march_at_module_corners_diagonal_light():
    """45-degree rays pass exactly through module corners: both sides count there."""
    rng = np.random.default_rng(3)
    c, z = math.cos(math.radians(25.0)) / math.sqrt(2.0), math.sin(math.radians(25.0))
    for s in (1, 2, 4, 5):
        Hm = rng.uniform(0.0, 2.0, (6, 6))
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            l = np.array([sx * c, sy * c, z])  # exactly diagonal: through the corners
            got = Shader(DX, s).visibility(blocks(Hm, s), l)
            np.testing.assert_array_equal(got, _reference_boxes(Hm, s, DX, l))


def _dense_margin(params, shape, s, dx, l, step=0.02):
    """max over the ray of (surface - ray) by dense sampling of the planar-module surface."""
    base, *_ = params
    kr, kc = base.shape
    H, W = shape
    hor = math.hypot(l[0], l[1])
    dX, dY, T = l[0] / hor, l[1] / hor, l[2] / hor
    r, c = np.mgrid[0:H, 0:W]
    X0, Y0 = (c + 0.5).ravel(), (r + 0.5).ravel()
    I0, J0 = (r // s).ravel(), (c // s).ravel()
    h0 = plane_surface(params, s, dx, X0, Y0, I0, J0)
    # continuity of each module side: both modules base (left, right, top, bottom)
    bp = np.pad(base, 1, constant_values=False)
    cont_l = base & bp[1:-1, :-2]
    cont_r = base & bp[1:-1, 2:]
    cont_t = base & bp[:-2, 1:-1]
    cont_b = base & bp[2:, 1:-1]
    margin = np.full(X0.size, -np.inf)
    t = step
    while True:
        X, Y = X0 + t * dX, Y0 + t * dY
        inside = (X >= 0) & (X <= W) & (Y >= 0) & (Y <= H)
        if not inside.any():
            break
        X, Y = X[inside], Y[inside]
        J = np.minimum((X // s).astype(int), kc - 1)
        I = np.minimum((Y // s).astype(int), kr - 1)
        lo_x = np.where(cont_l[I, J], J * s, J * s + 0.5)
        hi_x = np.where(cont_r[I, J], (J + 1) * s, (J + 1) * s - 0.5)
        lo_y = np.where(cont_t[I, J], I * s, I * s + 0.5)
        hi_y = np.where(cont_b[I, J], (I + 1) * s, (I + 1) * s - 0.5)
        val = plane_surface(params, s, dx, np.clip(X, lo_x, hi_x), np.clip(Y, lo_y, hi_y), I, J)
        m = val - (h0[inside] + t * dx * T)
        margin[inside] = np.maximum(margin[inside], m)
        t += step
    return margin.reshape(shape)


def test_general_march_matches_dense_reference_on_planar_modules():
    rng = np.random.default_rng(11)
    compared = disagreements = 0
    for trial in range(6):
        kr, kc, s = int(rng.integers(3, 7)), int(rng.integers(3, 7)), int(rng.integers(2, 6))
        h, params = module_planes(rng, kr, kc, s, DX)
        az, elev = rng.uniform(0, 360), rng.uniform(10, 40)
        l = light(elev, az)
        sh = Shader(DX, s)
        cx, cy = sh.border_continuity(h)
        base = params[0]
        np.testing.assert_array_equal(cx, base[:, :-1] & base[:, 1:])
        np.testing.assert_array_equal(cy, base[:-1, :] & base[1:, :])
        got = sh.visibility(h, l)
        margin = _dense_margin(params, h.shape, s, DX, l)
        clear = np.abs(margin) > 0.01
        compared += clear.sum()
        disagreements += (got[clear] != (margin[clear] <= 0)).sum()
    assert compared > 500
    assert disagreements == 0


# -- symmetry --------------------------------------------------------------------------------


@pytest.mark.parametrize("az", [0.0, 90.0, 37.0, 200.0])
def test_rotating_field_and_light_rotates_results(az):
    rng = np.random.default_rng(5)
    h, _ = module_planes(rng, 7, 7, S, DX)
    h[10:15, 20:30] -= 1.3  # some pits
    sh = Shader(DX, S)
    l = light(22.0, az)
    hr = np.rot90(h)  # (row, col) -> (W-1-col, row): directions (x, y) -> (y, -x)
    lr = np.array([l[1], -l[0], l[2]])
    n, nr = sh.normals(h), sh.normals(hr)
    np.testing.assert_allclose(nr[..., 0], np.rot90(n[..., 1]), atol=1e-15)
    np.testing.assert_allclose(nr[..., 1], np.rot90(-n[..., 0]), atol=1e-15)
    np.testing.assert_array_equal(sh.visibility(hr, lr), np.rot90(sh.visibility(h, l)))
    np.testing.assert_allclose(sh.directional(hr, lr), np.rot90(sh.directional(h, l)),
                               atol=1e-12)
    np.testing.assert_allclose(sh.ambient_occlusion(hr), np.rot90(sh.ambient_occlusion(h)),
                               atol=1e-6)
    im, imr = sh.images(h, h, l), sh.images(hr, hr, lr)
    for name in ("U", "Qa", "Qad"):
        np.testing.assert_allclose(getattr(imr, name), np.rot90(getattr(im, name)), atol=1e-6)


def test_mirror_symmetry_of_ambient_occlusion():
    rng = np.random.default_rng(9)
    h = blocks(rng.uniform(0, 1.5, (6, 7)))
    sh = Shader(DX, S)
    ao = sh.ambient_occlusion(h)
    np.testing.assert_allclose(sh.ambient_occlusion(h[:, ::-1]), ao[:, ::-1], atol=1e-6)
    np.testing.assert_allclose(sh.ambient_occlusion(h[::-1, :]), ao[::-1, :], atol=1e-6)
    np.testing.assert_allclose(sh.ambient_occlusion(h.T), ao.T, atol=1e-6)


# -- ambient occlusion -----------------------------------------------------------------------


def test_narrow_trench_is_darker_than_wide_shallow_pit():
    sh = Shader(DX, S)
    trench = np.zeros((9, 9))
    trench[:, 4] = -1.0  # one module wide, 1 mm deep, the whole grid long
    pit = np.zeros((9, 9))
    pit[3:6, 3:6] = -0.3  # three modules wide, 0.3 mm deep
    ao_t = sh.ambient_occlusion(blocks(trench))
    ao_p = sh.ambient_occlusion(blocks(pit))
    c = 4 * S + S // 2  # centre sample of the middle module
    assert ao_t[c, c] < ao_p[c, c] < 1.0
    assert ao_t[c, c] < 0.6
    # the floor of the trench is darker everywhere along it than the pit's centre
    assert ao_t[S:-S, c].max() < ao_p[c, c]
    # and the top far from both stays white
    assert ao_t[c, 0] == 1.0 and ao_p[0, 0] == 1.0


def test_trench_floor_matches_the_exact_horizon_quadrature():
    """Walls are flat cell tops standing on the module border, in every AO direction.

    At the centre of a one-module trench (walls 2.5 samples to each side) the horizon in
    lattice direction (a, b) is at tan e = depth / (2.5 * |(a, b)| / |a| * dx) (nothing along
    the trench), so with the slices' angular weights w and q = 1 / (1 + tan^2 e),
    O_a = sum w (q+ + q-) / 2 / sum w exactly (the floor's normal is N).
    """
    depth = 1.0
    m = np.zeros((9, 9))
    m[:, 4] = -depth  # along the rows (v)
    h = blocks(m)
    dirs = [(a, b) for a in range(-2, 3) for b in range(-2, 3)
            if (a, b) != (0, 0) and math.gcd(abs(a), abs(b)) == 1]
    assert len(dirs) == 16
    half = sorted((math.atan2(b, a) % math.pi, a, b) for a, b in dirs
                  if math.atan2(b, a) % (2 * math.pi) < math.pi - 1e-12)
    phis = np.array([p for p, _, _ in half])
    w = 0.5 * (np.roll(phis, -1) - np.roll(phis, 1))
    w[0] = 0.5 * (phis[1] - (phis[-1] - math.pi))
    w[-1] = 0.5 * (phis[0] + math.pi - phis[-2])
    assert w.sum() == pytest.approx(math.pi)
    radius = 3 * S
    q = []
    for _, a, b in half:
        if a == 0:
            q.append(1.0)
            continue
        dist = 2.5 * math.hypot(a, b) / abs(a)  # samples to the wall along the ray
        t = depth / (dist * DX) if dist <= radius else 0.0
        q.append(1.0 / (1.0 + t * t))
    expected = float((w * np.array(q)).sum() / w.sum())  # both sides are alike
    c = 4 * S + S // 2
    ao = Shader(DX, S).ambient_occlusion(h)
    assert ao[c, c] == pytest.approx(expected, abs=2e-6)
    assert ao[2 * S:-2 * S, c] == pytest.approx(expected, abs=2e-6)  # all along the trench
    assert expected == pytest.approx(0.5968, abs=1e-4)  # the continuous integral gives 0.6


def test_deepening_a_pit_never_brightens_its_floor():
    sh = Shader(DX, S)
    prev = None
    for depth in np.linspace(0.0, 2.5, 26):
        m = np.zeros((8, 8))
        m[3, 3:5] = -depth
        ao = sh.ambient_occlusion(blocks(m))
        floor = ao[15:20, 15:25]
        if prev is not None:
            assert np.all(floor <= prev)
            assert floor.mean() < prev.mean()
        prev = floor
    assert prev.max() < 0.6


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), s=st.integers(1, 6), ndir=st.sampled_from([4, 8, 16, 32]),
       radius=st.floats(0.0, 4.0))
def test_ambient_occlusion_is_in_unit_interval(seed, s, ndir, radius):
    rng = np.random.default_rng(seed)
    h, _ = module_planes(rng, 5, 4, s, DX, g_max=1.0, local_max=1.0)
    cfg = ShadeConfig(ao_directions=ndir, ao_radius_modules=radius)
    ao = Shader(DX, s, cfg).ambient_occlusion(h)
    assert ao.shape == h.shape and ao.dtype == np.float64
    assert np.all((ao >= 0.0) & (ao <= 1.0))
    flat = Shader(DX, s, cfg).ambient_occlusion(np.zeros_like(h))
    assert np.all(flat == 1.0)


# -- normals, tone mapping, API --------------------------------------------------------------


def test_normals_ignore_steps_between_modules():
    rng = np.random.default_rng(2)
    h, params = module_planes(rng, 5, 6, S, DX, p_base=0.3)
    n = Shader(DX, S).normals(h)
    base, off, lx, ly, G = params
    gx = np.kron(G[0] + lx, np.ones((S, S)))
    gy = np.kron(G[1] + ly, np.ones((S, S)))
    norm = np.sqrt(1 + gx**2 + gy**2)
    np.testing.assert_allclose(n, np.stack([-gx / norm, -gy / norm, 1 / norm], -1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-15)
    stepped = blocks(rng.uniform(0, 2, (4, 4)))
    assert np.all(Shader(DX, S).normals(stepped) == np.array([0.0, 0.0, 1.0]))


def test_illumination_and_tone_map():
    """Eq. 3 and 4 exactly (the walls' bounce switched off; it has its own tests)."""
    cfg = ShadeConfig(wall_bounce=False)
    sh = Shader(DX, S, cfg)
    l = light(30.0, 0.0)
    amb_ref = cfg.ambient_lux * cfg.albedo * math.pi
    lit_ref = amb_ref + cfg.directional_lux * cfg.albedo * math.sin(math.radians(30.0))
    h = np.zeros((20, 20))
    np.testing.assert_allclose(sh.illumination(h, None), amb_ref, rtol=1e-15)
    np.testing.assert_allclose(sh.illumination(h, l), lit_ref, rtol=1e-15)
    x = np.array([-1.0, 0.0, 0.25, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(sh.tone_map(x * amb_ref, None),
                               np.clip(x, 0, 1) ** cfg.gamma, rtol=1e-14)
    np.testing.assert_allclose(sh.tone_map(x * lit_ref, l),
                               np.clip(x, 0, 1) ** cfg.gamma, rtol=1e-14)
    # shadowed floor: only the ambient term, dark under the light, near-white without it
    m = np.zeros((6, 6))
    m[2, 2:4] = -2.0
    hh = blocks(m)
    im = sh.images(np.zeros_like(hh), hh, l)
    i = sh.illumination(hh, l)
    np.testing.assert_allclose(i, amb_ref * im.ambient_occlusion
                               + cfg.directional_lux * cfg.albedo * im.directional, rtol=1e-14)
    np.testing.assert_allclose(im.Qad, sh.tone_map(i, l), rtol=1e-14)
    floor = hh < -1
    assert np.all(im.directional[floor] == 0.0)
    assert np.all(im.Qad[floor] < im.Qa[floor])
    np.testing.assert_allclose(im.Qad[floor],
                               (amb_ref * im.ambient_occlusion[floor] / lit_ref) ** cfg.gamma,
                               rtol=1e-14)
    assert im.Qad[floor].max() < 0.3
    assert np.all(im.U == 1.0)
    for g in (im.U, im.Qa, im.Qad):
        assert np.all((g >= 0) & (g <= 1))


def test_wall_bounce_lights_the_floor_in_front_of_a_lit_wall_only():
    """A raised module facing the light (light from +u) bounces light onto the floor on its
    light side, most next to the wall, fading with distance; nothing behind it, nothing on a
    flat surface, nothing from a wall that faces away, and the bounce enters Q_ad."""
    l = light(20.0, 0.0)
    sh = Shader(DX, S)
    assert np.all(sh.wall_bounce(np.zeros((30, 30)), l) == 0.0)
    m = np.zeros((6, 6))
    m[:, 2] = 1.0                      # a ridge one module wide, along v
    h = blocks(m)
    bounce = sh.wall_bounce(h, l)
    row = bounce[12]
    front = row[3 * S:4 * S]           # the module on the light's side (+u) of the ridge
    assert np.all(front > 0) and np.all(np.diff(front) < 0)
    assert np.all(row[:3 * S] == 0.0)  # the ridge top and the floor behind it (away from light)
    assert np.all(row[4 * S + 3:] < front[-1])
    # The view factor of the first sample: one module's width of wall from the floor (0) to
    # the ridge (1 mm), times n_w.l = cos(20°); the factor tends to the 2-D strip's.
    x, c = 0.5 * DX, 0.5 * S * DX
    r = math.hypot(x, 1.0)
    expected = (math.atan(c / x) - x / r * math.atan(c / r)) / math.pi
    assert front[0] == pytest.approx(expected * math.cos(math.radians(20.0)), rel=1e-12)
    assert wall_view(0.2, 1.0, 1e9) == pytest.approx(0.5 * (1 - 0.2 / math.hypot(0.2, 1.0)))
    # Mirror symmetry: the mirrored ridge under the light from -u, and the transposed one
    # under the light from +v, give the same bounce mirrored / transposed.
    mirrored = sh.wall_bounce(h[:, ::-1], light(20.0, 180.0))[12]
    np.testing.assert_allclose(mirrored[::-1], row, atol=1e-15)
    np.testing.assert_allclose(sh.wall_bounce(h.T, light(20.0, 90.0)).T, bounce, atol=1e-15)
    # A shadowed wall does not bounce: a taller block in front of the ridge (toward the light)
    # shades it completely at this light.
    m2 = m.copy()
    m2[:, 4] = 3.0
    assert np.all(sh.wall_bounce(blocks(m2), l)[12, 3 * S:4 * S] == 0.0)
    # Q_ad: the floor in front of the ridge is brighter with the bounce than without.
    with_b = sh.images(np.zeros_like(h), h, l).Qad
    without = Shader(DX, S, ShadeConfig(wall_bounce=False)).images(np.zeros_like(h), h, l).Qad
    assert np.all(with_b[12, 3 * S:4 * S] > without[12, 3 * S:4 * S])
    assert np.array_equal(with_b[12, :2 * S], without[12, :2 * S])


def test_simulate_equals_shader_images_and_is_deterministic():
    rng = np.random.default_rng(4)
    orig, _ = module_planes(rng, 6, 6, S, DX, p_base=1.0)
    carved = orig + blocks(rng.choice([0.0, -0.8, 0.3], (6, 6)))
    l = light(18.0, 180.0)
    a = simulate(orig, carved, DX, S, l)
    sh = Shader(DX, S)
    b = sh.images(orig, carved, l)
    c = sh.images(orig, carved, l)  # U from the cache
    for name in ("U", "Qa", "Qad", "ambient_occlusion", "directional"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(getattr(b, name), getattr(c, name))
    np.testing.assert_array_equal(b.Qa, sh.images(carved, carved, l).U)  # cache follows input
    assert not np.array_equal(b.U, b.Qa)


def test_input_validation():
    sh = Shader(DX, S)
    with pytest.raises(ValueError):
        sh.ambient_occlusion(np.zeros((12, 10)))  # not a multiple of s
    with pytest.raises(ValueError):
        sh.visibility(np.zeros((10, 10)), [1.0, 0.0, 0.0])  # light in the plane
    with pytest.raises(ValueError):
        sh.visibility(np.zeros((10, 10)), [1.0, 0.0, -0.2])  # light from below
    with pytest.raises(ValueError):
        sh.visibility(np.zeros((10, 10)), light(20, 30), method="axis")
    with pytest.raises(ValueError):
        sh.images(np.zeros((10, 10)), np.zeros((10, 15)), light(20))
    with pytest.raises(ValueError):
        sh.normals(np.full((10, 10), np.nan))
    with pytest.raises(ValueError):
        Shader(0.0, S)
    with pytest.raises(ValueError):
        Shader(DX, 0)


def test_grey_in_room_at_the_design_ambient_is_q_ad_and_fades_brighter():
    from shadowqr.datatypes import ShadeConfig
    from shadowqr.simulate.shade import Shader

    s = 4
    flat = np.zeros((8 * s, 8 * s))
    pit = flat.copy()
    pit[3 * s:5 * s, 3 * s:5 * s] = -1.0
    light = np.array([0.0, np.cos(np.radians(20)), np.sin(np.radians(20))])
    shader = Shader(0.25, s, ShadeConfig())
    lit = shader.images(flat, pit, light)
    term = shader.lit_term(pit, light, directional=lit.directional)
    assert np.allclose(shader.grey_in_room(lit.ambient_occlusion, term, light, 1.0), lit.Qad)
    # A brighter room lifts the shadowed pit toward the lit surface: less contrast.
    bright = shader.grey_in_room(lit.ambient_occlusion, term, light, 10.0)
    assert bright[4 * s, 4 * s] > lit.Qad[4 * s, 4 * s]
    assert bright[0, 0] == pytest.approx(1.0)


def test_one_surface_under_many_lights_shades_as_a_fresh_shader_would():
    """The window walks shade one carved surface under many lights and keep its normals and
    ambient occlusion: every image equals a fresh shader's, and a caller editing the returned
    arrays cannot change the next image."""
    rng = np.random.default_rng(3)
    original = np.zeros((24, 24))
    carved = rng.normal(0.0, 0.4, (24, 24))
    kept = Shader(0.2, 4)
    for azimuth in (0.0, 17.0, 90.0, 200.0):
        frame = light(25.0, azimuth)
        images = kept.images(original, carved, frame)
        images.ambient_occlusion[:] = 0.0
        images.Qad[:] = 0.0
        again = kept.images(original, carved, frame)
        fresh = Shader(0.2, 4).images(original, carved, frame)
        for name in ("Qa", "Qad", "ambient_occlusion", "directional"):
            assert np.array_equal(getattr(again, name), getattr(fresh, name)), name
    other = carved + 0.1 * (rng.random(carved.shape) > 0.5)
    assert np.array_equal(kept.images(original, other, frame).ambient_occlusion,
                          Shader(0.2, 4).images(original, other, frame).ambient_occlusion)
