"""Line of sight and range sensing, against shapely as the reference geometry."""

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from chaoslink import Channel, Obstacles, ScenarioError, gains, line_of_sight
from chaoslink import kernel as K
from chaoslink.geometry import points_inside, ray_distances, segments_blocked


def _random_polygon(rng, centre, radius, k):
    angles = np.sort(rng.uniform(0, 2 * np.pi, k))
    radii = rng.uniform(0.5, 1.0, k) * radius
    return centre + np.stack([np.cos(angles) * radii, np.sin(angles) * radii], axis=1)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    polys = [_random_polygon(rng, rng.uniform(-8, 8, 2), rng.uniform(1, 4), rng.integers(3, 8))
             for _ in range(4)]
    polys.append(np.array([[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]))
    return Obstacles(tuple(polys)), [Polygon(p) for p in polys]


def test_segments_blocked_agrees_with_shapely(scene):
    obstacles, shapes = scene
    rng = np.random.default_rng(11)
    a = rng.uniform(-12, 12, (3000, 2))
    b = rng.uniform(-12, 12, (3000, 2))
    ours = segments_blocked(a, b, obstacles)
    union = shapely.union_all(shapes)
    theirs = np.array([LineString([p, q]).intersects(union) for p, q in zip(a, b)])
    assert ours.sum() > 300 and (~ours).sum() > 300  # both outcomes exercised
    np.testing.assert_array_equal(ours, theirs)


def test_degenerate_contacts_count_as_blocked():
    square = Obstacles((np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),))
    a = np.array([[-1.0, 0.0], [-1.0, -1.0], [0.2, 0.2], [-1.0, 2.0]])
    b = np.array([[2.0, 0.0], [1.0, 1.0], [0.8, 0.8], [2.0, 2.0]])
    # along an edge, through a vertex, fully inside, clear above
    np.testing.assert_array_equal(segments_blocked(a, b, square), [True, True, True, False])
    shape = Polygon(square.polygons[0])
    assert [LineString([p, q]).intersects(shape) for p, q in zip(a, b)] == [True, True, True, False]


def test_points_inside(scene):
    obstacles, shapes = scene
    pts = np.random.default_rng(2).uniform(-12, 12, (2000, 2))
    ours = points_inside(pts, obstacles)
    theirs = np.array([[s.contains(shapely.Point(p)) for s in shapes] for p in pts])
    np.testing.assert_array_equal(ours, theirs)


def test_ray_distances_agree_with_shapely(scene):
    obstacles, shapes = scene
    rng = np.random.default_rng(5)
    origins = rng.uniform(-12, 12, (200, 2))
    angles = rng.uniform(0, 2 * np.pi, (200, 8))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=2)
    ours = ray_distances(origins, dirs, 6.0, obstacles)
    boundary = shapely.union_all([s.boundary for s in shapes])
    for i, o in enumerate(origins):
        for k in range(8):
            hit = LineString([o, o + 6.0 * dirs[i, k]]).intersection(boundary)
            expected = 6.0 if hit.is_empty else shapely.Point(o).distance(hit)
            assert ours[i, k] == pytest.approx(expected, abs=1e-9)


def test_compiled_geometry_agrees_with_the_reference(scene):
    obstacles, _ = scene
    rng = np.random.default_rng(9)
    a, b = rng.uniform(-12, 12, (2000, 2)), rng.uniform(-12, 12, (2000, 2))
    ref = segments_blocked(a, b, obstacles)
    got = [K._segment_blocked(p[0], p[1], q[0], q[1], obstacles.edges, obstacles.owner,
                              obstacles.bounds) for p, q in zip(a, b)]
    np.testing.assert_array_equal(ref, got)
    dirs = rng.normal(size=(2000, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ref_r = ray_distances(a, dirs[:, None, :], 5.0, obstacles)[:, 0]
    got_r = [K._ray_distance(p[0], p[1], d[0], d[1], 5.0, obstacles.edges, obstacles.bounds,
                             obstacles.owner) for p, d in zip(a, dirs)]
    np.testing.assert_allclose(got_r, ref_r, rtol=0, atol=1e-12)


@pytest.mark.parametrize("channel", [Channel(), Channel(tau=2.7, range_max=9.0),
                                     Channel(tau=0.0, min_distance=0.5)])
def test_compiled_gains_are_the_reference_s_bits(scene, channel):
    """The sampled exchange forms r with kernel.gains (the channel emulator and simulate's
    sampled mode alike): it is channel.gains to the bit, with and without noise, blocked
    and clear, inside range and beyond, vehicles on one spot; for a τ other than 2 or 0,
    to the last bit or two (NumPy's d**-τ on an array and numba's on a number differ
    there: 0x1.a3c814035e6c9p-9 against ...cap-9)."""
    obstacles, _ = scene
    rng = np.random.default_rng(3)
    blocked = clear = 0
    for count in (1, 2, 5, 12):
        for _ in range(40):
            p = rng.uniform(-12, 12, (count, 2))
            p[-1] = p[0] if count > 1 and rng.random() < 0.2 else p[-1]
            beta = rng.normal(0.0, 0.6, (count, count))
            beta = np.triu(beta, 1) + np.triu(beta, 1).T
            for noise in (None, beta):
                want = gains(p, obstacles, channel, noise)
                got = K.gains(p, obstacles, channel, noise)
                if channel.tau in (0.0, 2.0):
                    assert got.tobytes() == want.tobytes()
                else:
                    np.testing.assert_allclose(got, want, rtol=4e-16, atol=0)
                    assert np.array_equal(got == 0, want == 0)
            off = ~np.eye(count, dtype=bool)
            blocked += int(np.sum((want == 0) & off))
            clear += int(np.sum(want > 0))
    assert blocked > 100 and clear > 100  # both outcomes exercised
    np.testing.assert_array_equal(K.gains(np.zeros((3, 2)), Obstacles(), channel),
                                  gains(np.zeros((3, 2)), Obstacles(), channel))


def test_gains_path_loss_blocking_and_range():
    wall = Obstacles((np.array([[4.0, -1.0], [6.0, -1.0], [6.0, 1.0], [4.0, 1.0]]),))
    p = np.array([[0.0, 0.0], [2.0, 0.0], [10.0, 0.0], [0.0, 30.0]])
    a = gains(p, wall, Channel(tau=2.0, range_max=25.0))
    assert a[0, 1] == pytest.approx(1 / 4) and a[1, 0] == a[0, 1]
    assert a[0, 2] == 0.0 and a[1, 2] == 0.0          # through the wall
    assert a[0, 3] == 0.0                               # beyond range_max
    assert np.all(np.diag(a) == 0)
    np.testing.assert_array_equal(line_of_sight(p, wall)[0], [False, True, False, True])
    a3 = gains(p, Obstacles(), Channel(tau=3.0))
    assert a3[0, 2] == pytest.approx(10.0 ** -3)


def test_coincident_platforms_give_a_finite_gain():
    p = np.array([[1.0, 1.0], [1.0, 1.0]])
    a = gains(p, Obstacles(), Channel(min_distance=1e-3))
    assert np.isfinite(a).all() and a[0, 1] == pytest.approx(1e6)


def test_obstacle_validation_names_the_polygon():
    with pytest.raises(ScenarioError, match=r"obstacles\[0\]"):
        Obstacles((np.array([[0.0, 0.0], [1.0, 1.0]]),))
    with pytest.raises(ScenarioError, match="zero area"):
        Obstacles((np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),))


def test_the_compiled_scan_sweeps_the_same_rays_to_the_same_centimetres(scene):
    """The plant's range finder and simulate's sampled mode sweep with kernel.scan: NumPy's
    rays, each range within 1e-12 of NumPy's, so the same centimetres on the wire."""
    from chaoslink.motion import RangeSensor, scan
    from chaoslink.wire import ranges_to_cm

    obstacles, _ = scene
    rng = np.random.default_rng(13)
    for sensor in (RangeSensor(), RangeSensor(fov_deg=120.0, max_range=3.0, n_rays=9)):
        p, v = rng.uniform(-12, 12, (30, 2)), rng.normal(size=(30, 2))
        want, want_rays = scan(p, v, sensor, obstacles)
        got, rays = K.scan(p, v, sensor, obstacles)
        np.testing.assert_array_equal(rays, want_rays)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        hits = want < sensor.max_range
        assert 10 < hits.sum() < hits.size  # returns and misses both
        np.testing.assert_array_equal(ranges_to_cm(got, sensor.max_range),
                                      ranges_to_cm(want, sensor.max_range))
