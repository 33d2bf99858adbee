import numpy as np
import pytest

from chaoslink import Leader, Motion, Obstacles, RangeSensor, ScenarioError
from chaoslink.motion import attraction, clip_norm, control, leader_center, repulsion, scan

WALL = Obstacles((np.array([[5.0, -50.0], [6.0, -50.0], [6.0, 50.0], [5.0, 50.0]]),))


def test_leader_interpolates_and_holds_at_the_ends():
    leader = Leader(waypoints=((0.0, 0.0, 0.0), (10.0, 10.0, 20.0), (20.0, 10.0, 0.0)))
    np.testing.assert_allclose(leader_center(5.0, leader), [5.0, 10.0])
    np.testing.assert_allclose(leader_center(15.0, leader), [10.0, 10.0])
    np.testing.assert_allclose(leader_center(-3.0, leader), [0.0, 0.0])
    np.testing.assert_allclose(leader_center(99.0, leader), [10.0, 0.0])


def test_attraction_is_minus_the_gradient_of_the_paper_potential():
    leader = Leader(amplitude=32.0, length=800.0)
    c = np.array([[3.0, -2.0]])
    p = np.array([[10.0, 4.0]])

    def zeta(q):
        return -leader.amplitude / 2 * np.exp(-np.sum((q - c) ** 2) / leader.length)

    h = 1e-6
    grad = np.array([(zeta(p + [[h, 0]]) - zeta(p - [[h, 0]])) / (2 * h),
                     (zeta(p + [[0, h]]) - zeta(p - [[0, h]])) / (2 * h)])
    np.testing.assert_allclose(attraction(p, c, leader)[0], -grad, rtol=1e-6)


def test_scan_sees_only_what_is_in_range():
    sensor = RangeSensor(n_rays=72, max_range=8.0)
    p = np.array([[0.0, 0.0], [-10.0, 0.0]])
    ranges, dirs = scan(p, np.zeros((2, 2)), sensor, WALL)
    assert ranges[0].min() == pytest.approx(5.0 / np.cos(np.deg2rad(2.5)))  # nearest ray
    assert np.all(ranges[1] == 8.0)  # the wall is 15 away: unknown to this robot


def test_partial_field_of_view_follows_the_velocity():
    sensor = RangeSensor(n_rays=36, fov_deg=90.0, max_range=8.0)
    p = np.zeros((1, 2))
    toward, _ = scan(p, np.array([[1.0, 0.0]]), sensor, WALL)
    away, _ = scan(p, np.array([[-1.0, 0.0]]), sensor, WALL)
    assert toward.min() < 6.0 and np.all(away == 8.0)


def test_repulsion_is_the_paper_force_from_the_nearest_return():
    motion = Motion(eta=2.0, rho0=3.0, sensor=RangeSensor(max_range=8.0))
    sensor = motion.sensor
    p = np.array([[3.0, 0.0], [0.0, 0.0]])
    ranges, dirs = scan(p, np.zeros((2, 2)), sensor, WALL)
    push = repulsion(ranges, dirs, motion)
    rho = ranges[0].min()
    expected = 2.0 * (1 / rho - 1 / 3.0) / rho ** 2
    assert np.linalg.norm(push[0]) == pytest.approx(expected)
    assert push[0, 0] < 0  # away from the wall
    np.testing.assert_array_equal(push[1], [0.0, 0.0])  # 5 away: beyond rho0


def test_control_combines_the_terms_and_clips():
    motion = Motion(leader=Leader(waypoints=((0.0, 0.0, 0.0),)), damping=0.5, accel_max=1.0)
    p, v = np.array([[0.0, 0.0]]), np.array([[0.2, 0.0]])
    u = control(0.0, p, v, np.zeros((1, 2)), np.zeros((1, 2)), motion)
    np.testing.assert_allclose(u, [[-0.1, 0.0]])  # only the damping: the robot sits on its slot
    big = clip_norm(np.array([[30.0, 40.0]]), 1.0)
    np.testing.assert_allclose(big, [[0.6, 0.8]])


def test_motion_validation():
    with pytest.raises(ScenarioError, match="rho0"):
        Motion(rho0=20.0, sensor=RangeSensor(max_range=8.0))
    with pytest.raises(ScenarioError, match="waypoints"):
        Leader(waypoints=((0.0, 0.0, 0.0), (0.0, 1.0, 1.0)))


@pytest.mark.parametrize("sensor", [RangeSensor(), RangeSensor(n_rays=7, fov_deg=120.0)])
def test_the_compiled_repulsion_is_numpy_s_to_the_bit(sensor):
    """Every agent and simulate's sampled mode push with kernel.repulsion: motion.repulsion
    bit for bit (signed zeros too), from the nearest return of each scan, the first of equal
    ones, rho floored at 1e-3 rho0, nothing beyond rho0; a NaN range is the nearest as
    np.argmin has it (no push), never a crash."""
    from chaoslink import kernel as K
    from chaoslink.motion import ray_directions

    motion = Motion(sensor=sensor)
    rng = np.random.default_rng(9)
    pushed = 0
    for trial in range(200):
        n = int(rng.integers(1, 7))
        v = rng.normal(0, 1.0, (n, 2)) * (trial % 5 != 0)  # at rest too (heading 0)
        ranges = rng.uniform(0.0, 1.5 * motion.rho0, (n, sensor.n_rays))
        ranges[rng.random(ranges.shape) < 0.3] = sensor.max_range
        ranges = np.round(ranges, int(rng.integers(0, 3)))  # ties, and 0.0 (floored)
        if trial % 7 == 0:
            ranges[0, int(rng.integers(sensor.n_rays))] = np.nan
        directions = ray_directions(v, sensor)
        want = repulsion(ranges, directions, motion)
        got = K.repulsion(ranges, directions, motion)
        assert want.tobytes() == got.tobytes(), (trial, want, got)
        pushed += int(np.count_nonzero(np.any(want != 0.0, axis=1)))
    assert pushed > 100  # within rho0 on most rows: the law exercised, not only its zero


@pytest.mark.parametrize("motion", [Motion(), Motion(leader=Leader(
    waypoints=((0.0, 0.0, 0.0), (10.0, 10.0, 20.0), (20.0, 10.0, 0.0)), amplitude=8.0,
    length=50.0), damping=0.7, accel_max=0.3)])
def test_the_compiled_control_law_is_numpy_s_to_the_last_bits(motion):
    """The swarm's agents and simulate's sampled mode command with kernel.leader_control:
    motion.control to within a bit of its terms (math.exp and NumPy's exp may differ in
    the last one), clipped where NumPy clips, before, between and after the waypoints."""
    from chaoslink import kernel as K

    rng = np.random.default_rng(4)
    clipped = 0
    for t in np.linspace(-5.0, 30.0, 141):
        p, v = rng.uniform(-30, 30, (6, 2)), rng.normal(0, 1.5, (6, 2))
        push = rng.normal(0, 0.5, (6, 2)) * (rng.random() < 0.5)
        offsets = rng.uniform(-5, 5, (6, 2))
        want = control(t, p, v, push, offsets, motion)
        got = K.leader_control(t, p, v, push, offsets, motion)
        scale = np.abs(push) + motion.leader.amplitude / motion.leader.length * 60 + \
            motion.damping * np.abs(v)  # the size of the terms summed
        assert np.all(np.abs(got - want) <= 4e-16 * scale)
        clipped += int(np.sum(np.isclose(np.hypot(*want.T), motion.accel_max)))
    assert clipped > 20  # the clip exercised
    one = K.leader_control(2.0, p[:1], v[:1], push[:1], offsets[:1], motion)
    np.testing.assert_array_equal(one, K.leader_control(2.0, p, v, push, offsets, motion)[:1])
