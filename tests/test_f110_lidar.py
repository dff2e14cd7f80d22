"""LiDAR of RobustF110-v0: closed-form ranges on the straight, an independent slow ray cast in the turns."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robust_options.envs.f110 import F110_SUBTASKS, SEGMENTS, F110Env, beam_angles, scan
from robust_options.envs.f110.dynamics import wall_distance

WALLS = {s.name: s.wall_segments for s in SEGMENTS}
RANGE = 5.0


def slow_ray_cast(x: float, y: float, heading: float, walls: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Ranges by solving ``p + t d = a + s (b - a)`` as a 2x2 linear system for every beam and wall."""
    ranges = np.full(len(angles), RANGE)
    for i, angle in enumerate(angles):
        d = np.array([math.cos(heading + angle), math.sin(heading + angle)])
        for x0, y0, x1, y1 in walls:
            e = np.array([x1 - x0, y1 - y0])
            matrix = np.column_stack([d, -e])
            if abs(np.linalg.det(matrix)) < 1e-12:
                continue  # parallel: a wall seen edge-on has zero width
            t, s = np.linalg.solve(matrix, np.array([x0 - x, y0 - y]))
            if t > 0.0 and 0.0 <= s <= 1.0:
                ranges[i] = min(ranges[i], t)
    return ranges


def test_beam_angles_span_the_field_of_view_right_to_left():
    angles = beam_angles()
    assert angles.shape == (1081,)
    assert math.isclose(angles[0], math.radians(-115.0))
    assert math.isclose(angles[-1], math.radians(115.0))
    assert math.isclose(angles[540], 0.0, abs_tol=1e-15)
    np.testing.assert_allclose(np.diff(angles), math.radians(230.0) / 1080)
    np.testing.assert_array_equal(beam_angles(1), [0.0])
    np.testing.assert_allclose(np.degrees(beam_angles(3)), [-115.0, 0.0, 115.0])


def test_centred_on_the_straight_every_beam_is_the_closed_form():
    # Heading up (+y) from the corridor's centre line: the beam at angle a from the heading points
    # along (-sin a, cos a) and meets x = +-0.75 after 0.75 / |sin a|.
    angles = beam_angles()
    ranges = scan(0.0, -10.0, math.pi / 2, WALLS["straight"])
    with np.errstate(divide="ignore"):
        expected = np.minimum(RANGE, 0.75 / np.abs(np.sin(angles)))
    assert ranges.dtype == np.float32
    np.testing.assert_allclose(ranges, expected, rtol=2e-7, atol=1e-6)
    assert ranges[540] == RANGE  # straight ahead: nothing within 5 m
    assert ranges[0] == ranges[-1] == pytest.approx(0.75 / math.sin(math.radians(115.0)), rel=1e-6)
    assert ranges.min() == pytest.approx(0.75, rel=1e-5)  # the beams nearest +-90 deg


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-0.6, 0.6),
    y=st.floats(-9.0, -1.0),
    heading=st.floats(-math.pi, math.pi),
    num_beams=st.integers(1, 400),
)
def test_anywhere_on_the_straight_beams_hit_the_side_walls_in_closed_form(x, y, heading, num_beams):
    # At least 5 m from both ends, every hit is on x = +0.75 (cos > 0) or x = -0.75 (cos < 0).
    directions = heading + beam_angles(num_beams)
    c = np.cos(directions)
    with np.errstate(divide="ignore", invalid="ignore"):
        to_wall = np.where(c > 0, (0.75 - x) / c, np.where(c < 0, (-0.75 - x) / c, np.inf))
    expected = np.minimum(RANGE, to_wall)
    np.testing.assert_allclose(scan(x, y, heading, WALLS["straight"], num_beams), expected, rtol=1e-6, atol=2e-6)


def test_beam_zero_looks_to_the_car_s_right():
    # Near the right wall (x = 0.75) and heading up, beam 0 (-115 deg) reaches it first.
    ranges = scan(0.5, -8.0, math.pi / 2, WALLS["straight"])
    sin115 = math.sin(math.radians(115.0))
    assert ranges[0] == pytest.approx(0.25 / sin115, rel=1e-6)
    assert ranges[-1] == pytest.approx(1.25 / sin115, rel=1e-6)


TURN_POSES = {
    # (x, y, heading): entering, at the corner, diagonal in the corner square, leaving.
    "left": [(0.0, -6.0, math.pi / 2), (0.3, -0.5, 2.2), (-0.2, 0.2, math.pi), (-1.5, 0.1, 3.0), (0.5, -2.0, 1.3)],
    "right": [(0.0, -6.0, math.pi / 2), (-0.3, -0.5, 0.9), (0.2, 0.2, 0.0), (1.5, -0.1, -0.2), (-0.5, -2.0, 1.8)],
    "sharp_left": [(0.0, -6.0, math.pi / 2), (0.4, -0.8, 2.5), (-0.2, 0.1, 3.4), (-1.6, -0.9, 3.7), (0.6, -1.3, 1.2)],
    "sharp_right": [
        (0.0, -6.0, math.pi / 2),
        (-0.4, -0.8, 0.6),
        (0.2, 0.1, -0.3),
        (1.6, -0.9, -0.5),
        (-0.6, -1.3, 1.9),
    ],
    "straight": [(0.0, -14.0, -math.pi / 2), (0.3, 3.0, 1.2), (-0.5, -12.5, 2.9)],
}


@pytest.mark.parametrize("name", F110_SUBTASKS)
def test_matches_an_independent_slow_ray_cast_at_poses_in_each_segment(name):
    walls = WALLS[name]
    angles = beam_angles()
    for x, y, heading in TURN_POSES[name]:
        assert wall_distance(x, y, walls) > 0.1, "test pose must be on the track"
        fast = scan(x, y, heading, walls)
        slow = slow_ray_cast(x, y, heading, walls, angles)
        np.testing.assert_allclose(fast, slow, rtol=1e-6, atol=2e-6, err_msg=f"{name} at {(x, y, heading)}")


@pytest.mark.parametrize("name", ["left", "right", "sharp_left", "sharp_right"])
def test_matches_the_slow_ray_cast_at_random_track_poses(name):
    rng = np.random.default_rng(7)
    segment = SEGMENTS[F110_SUBTASKS.index(name)]
    walls = segment.wall_segments
    angles = beam_angles(181)
    checked = 0
    while checked < 25:
        x, y = rng.uniform(-2.0, 4.0), rng.uniform(-4.0, 1.0)
        x = x if "right" in name else -x
        if not segment.contains_interior(x, y) or wall_distance(x, y, walls) <= 0.1:
            continue
        heading = rng.uniform(-math.pi, math.pi)
        np.testing.assert_allclose(
            scan(x, y, heading, walls, 181), slow_ray_cast(x, y, heading, walls, angles), rtol=1e-6, atol=2e-6
        )
        checked += 1


def test_the_turn_shows_up_in_the_scan_only_near_the_corner():
    # At the nominal start the straight and the 90 deg turns show the plain corridor ...
    corridor = scan(0.0, -10.0, math.pi / 2, WALLS["straight"])
    for name in ("left", "right"):
        np.testing.assert_allclose(scan(0.0, -6.0, math.pi / 2, WALLS[name]), corridor, rtol=1e-6)
    # ... while a sharp turn's inner corner (y = -1.299, 4.7 m ahead) already shows on its side.
    for name, side in (("sharp_left", 1.0), ("sharp_right", -1.0)):
        ranges = scan(0.0, -6.0, math.pi / 2, WALLS[name])
        differ = np.flatnonzero(np.abs(ranges - corridor) > 1e-3)
        assert len(differ) > 0
        assert (np.sign(beam_angles()[differ]) == side).all()
        assert (ranges[differ] > corridor[differ]).all()  # those beams look past the corner
    # ... and 1 m before it, beams 35-70 deg to one side look out of the corridor where it opens.
    angles = beam_angles()
    to_left = (angles > 0.6) & (angles < 1.2)
    to_right = (angles < -0.6) & (angles > -1.2)
    left = scan(0.0, -1.0, math.pi / 2, WALLS["left"])
    right = scan(0.0, -1.0, math.pi / 2, WALLS["right"])
    assert (left[to_left] > right[to_left] + 0.5).all()
    assert (right[to_right] > left[to_right] + 0.5).all()


def test_env_observation_is_the_scan_in_the_current_segment():
    env = F110Env(num_beams=241)
    for name in F110_SUBTASKS:
        obs, _ = env.reset(seed=3, options={"initial_subtask": name})
        x, y, _, heading = env.state
        np.testing.assert_array_equal(obs["observation"], scan(x, y, heading, WALLS[name], 241))
        assert obs["observation"].dtype == np.float32
        assert env.observation_space["observation"].contains(obs["observation"])


def test_range_noise_is_gaussian_clipped_and_seeded():
    clean = F110Env(num_beams=1081)
    noisy = F110Env(num_beams=1081, range_noise=0.05)
    state = {"initial_state": (0.0, -8.0, 2.5, math.pi / 2), "initial_subtask": "straight"}
    reference, _ = clean.reset(seed=0, options=state)
    first, _ = noisy.reset(seed=0, options=state)
    again, _ = noisy.reset(seed=0, options=state)
    other, _ = noisy.reset(seed=1, options=state)
    np.testing.assert_array_equal(first["observation"], again["observation"])
    assert not np.array_equal(first["observation"], other["observation"])
    error = first["observation"].astype(np.float64) - reference["observation"]
    inside = reference["observation"] < 4.5  # away from the 5 m cap, the noise is unclipped
    assert abs(error[inside].std() - 0.05) < 0.01
    assert abs(error[inside].mean()) < 0.01
    assert first["observation"].dtype == np.float32
    assert first["observation"].min() >= 0.0 and first["observation"].max() <= RANGE


def test_bad_lidar_arguments():
    with pytest.raises(ValueError, match="num_beams"):
        beam_angles(0)
    with pytest.raises(TypeError, match="num_beams"):
        beam_angles(2.5)
    with pytest.raises(ValueError, match="walls"):
        scan(0.0, 0.0, 0.0, np.zeros((3, 3)))
