"""Car dynamics of RobustF110-v0: closed form against integration, and collisions along the step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from robust_options.envs.f110 import F110_SUBTASKS, SEGMENTS, F110Env, step_car
from robust_options.envs.f110.dynamics import (
    CRASH_DISTANCE,
    MAX_STEERING,
    SPEED_RATE,
    TIME_STEP,
    WHEELBASE,
    first_contact,
    wall_distance,
)

WALLS = {s.name: s.wall_segments for s in SEGMENTS}
NO_WALLS = np.zeros((0, 4))


def integrate(x, y, speed, heading, steering, throttle, duration=TIME_STEP):
    """The bicycle ODE integrated numerically (RK45 at tight tolerance): (x, y, speed, heading)."""
    target = 0.2 * max(throttle - 4.0, 0.0)
    rate = math.tan(steering * MAX_STEERING) / WHEELBASE

    def field(_, s):
        return [s[2] * math.cos(s[3]), s[2] * math.sin(s[3]), SPEED_RATE * (target - s[2]), s[2] * rate]

    solution = solve_ivp(field, (0.0, duration), [x, y, speed, heading], rtol=1e-12, atol=1e-12)
    return solution.y[:, -1]


@pytest.mark.parametrize(
    ("speed", "steering", "throttle"),
    [(2.4, 0.0, 16.0), (2.0, 0.7, 16.0), (3.0, -1.0, 16.0), (0.5, 0.3, 30.0), (5.0, -0.2, 0.0), (2.5, 1e-9, 12.0)],
)
def test_closed_form_matches_numerical_integration(speed, steering, throttle):
    start = (0.3, -2.0, speed, 1.1)
    x, y, v, h, crashed = step_car(*start, steering, throttle, NO_WALLS)
    assert not crashed
    np.testing.assert_allclose([x, y, v, h], integrate(*start, steering, throttle), rtol=0, atol=1e-9)


def test_path_is_an_arc_of_the_turning_radius():
    steering = 0.6
    radius = WHEELBASE / math.tan(steering * MAX_STEERING)
    x0, y0, h0 = 0.0, 0.0, 0.4
    centre = (x0 - radius * math.sin(h0), y0 + radius * math.cos(h0))
    x, y, v, h = 0.0, 0.0, 2.2, h0
    for _ in range(30):
        x, y, v, h, _ = step_car(x, y, v, h, steering, 16.0, NO_WALLS)
        assert math.hypot(x - centre[0], y - centre[1]) == pytest.approx(radius, abs=1e-12)
    assert v == pytest.approx(2.4 + (2.2 - 2.4) * math.exp(-SPEED_RATE * 3.0), abs=1e-12)


def test_zero_steering_at_equilibrium_speed_completes_the_straight_in_42_steps():
    env = F110Env(initial_subtask="straight", num_beams=11)
    env.reset(seed=0, options={"initial_state": (0.0, -10.0, 2.4, math.pi / 2)})
    for step in range(1, 43):
        before = env.state.copy()
        _, _, terminated, truncated, info = env.step(np.zeros(1))
        assert not (terminated or truncated)
        if step < 42:
            assert not info["subtask_completed"]
            np.testing.assert_allclose(env.state - before, [0.0, 0.24, 0.0, 0.0], atol=1e-12)
    assert info["subtask_completed"] and info["completed_subtask"] == 0
    assert step == 42


def test_speed_follows_the_first_order_lag_to_the_throttle_s_equilibrium():
    env = F110Env(action="throttle_steering", initial_subtask="straight", num_beams=11, subtask_time_limit=None)
    env.reset(seed=0, options={"initial_state": (0.0, -14.0, 2.5, math.pi / 2)})
    env.step(np.array([1.0, 0.0]))  # full throttle u = 30: V_eq = 5.2
    assert env.state[2] == pytest.approx(5.2 + (2.5 - 5.2) * math.exp(-SPEED_RATE * TIME_STEP), abs=1e-12)
    env.step(np.array([-1.0, 0.0]))  # u = 0: V_eq = 0
    assert env.state[2] > 0.0
    previous = env.state[2]
    env.step(np.array([-1.0, 0.0]))
    assert env.state[2] == pytest.approx(previous * math.exp(-SPEED_RATE * TIME_STEP), abs=1e-12)


def test_crash_when_the_step_cuts_a_corner_with_both_end_points_clear():
    # In the right turn the inner corner is (0.75, -0.75). A straight 45 deg step passing 0.05 m
    # from it starts and would end more than 0.1 m from every wall.
    walls = WALLS["right"]
    speed, heading = 5.0, math.pi / 4
    free = step_car(0.0, 0.0, speed, heading, 0.0, 16.0, NO_WALLS)
    length = math.hypot(free[0], free[1])
    half = length / (2.0 * math.sqrt(2.0))
    offset = 0.05 / math.sqrt(2.0)
    start = (0.75 - half - offset, -0.75 - half + offset)
    end = (start[0] + free[0], start[1] + free[1])
    assert wall_distance(*start, walls) > 0.15 and wall_distance(*end, walls) > 0.15
    x, y, _, _, crashed = step_car(*start, speed, heading, 0.0, 16.0, walls)
    assert crashed
    assert wall_distance(x, y, walls) == pytest.approx(CRASH_DISTANCE, abs=1e-9)  # stopped at first contact
    assert 0.0 < math.hypot(x - start[0], y - start[1]) < length / 2  # before the corner

    env = F110Env(initial_subtask="right", num_beams=11)
    env.reset(seed=0, options={"initial_state": (*start, speed, heading)})
    _, reward, terminated, truncated, info = env.step(np.zeros(1))
    assert terminated and not truncated and info["crashed"] and not info["subtask_completed"]
    assert reward == -100.0


def test_crash_when_a_curved_step_bulges_into_a_wall_with_both_end_points_clear():
    # Full left steering, heading symmetric about +y, near the straight's right wall (x = 0.75):
    # the arc's middle bulges 0.0235 m towards the wall beyond both ends.
    speed = 5.0
    free = step_car(0.0, 0.0, speed, 0.0, 1.0, 16.0, NO_WALLS)
    turned = free[3]
    heading = math.pi / 2 - turned / 2
    radius = WHEELBASE / math.tan(MAX_STEERING)
    bulge = radius * (1.0 - math.cos(turned / 2))
    x0 = 0.75 - CRASH_DISTANCE - 0.01
    end = step_car(x0, -5.0, speed, heading, 1.0, 16.0, NO_WALLS)
    assert end[0] == pytest.approx(x0, abs=1e-12)  # symmetric arc
    assert bulge > 0.02
    walls = WALLS["straight"]
    assert wall_distance(x0, -5.0, walls) > CRASH_DISTANCE and wall_distance(end[0], end[1], walls) > CRASH_DISTANCE
    x, _, _, _, crashed = step_car(x0, -5.0, speed, heading, 1.0, 16.0, walls)
    assert crashed
    assert 0.75 - x == pytest.approx(CRASH_DISTANCE, abs=1e-9)
    # Just wide of the band (the bulge peaks 1 mm short of it), the same arc is safe.
    x_safe = 0.75 - CRASH_DISTANCE - bulge - 0.001
    assert not step_car(x_safe, -5.0, speed, heading, 1.0, 16.0, walls)[4]


def _sampled_path(x, y, speed, heading, steering, throttle, samples=20001):
    """Points along the step's path from the arc-length closed form, written independently."""
    target = 0.2 * max(throttle - 4.0, 0.0)
    t = np.linspace(0.0, TIME_STEP, samples)
    s = target * t + (speed - target) * (1.0 - np.exp(-SPEED_RATE * t)) / SPEED_RATE
    kappa = math.tan(steering * MAX_STEERING) / WHEELBASE
    if kappa == 0.0:
        return x + s * math.cos(heading), y + s * math.sin(heading), s
    theta = heading + kappa * s
    return x + (np.sin(theta) - math.sin(heading)) / kappa, y + (math.cos(heading) - np.cos(theta)) / kappa, s


def _distances(px, py, walls):
    best = np.full(px.shape, np.inf)
    for x0, y0, x1, y1 in walls:
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((px - x0) * ex + (py - y0) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        best = np.minimum(best, np.hypot(px - x0 - t * ex, py - y0 - t * ey))
    return best


@pytest.mark.parametrize("name", F110_SUBTASKS)
def test_crash_detection_agrees_with_a_dense_sampling_of_the_path(name):
    rng = np.random.default_rng(F110_SUBTASKS.index(name))
    segment = SEGMENTS[F110_SUBTASKS.index(name)]
    walls = segment.wall_segments
    crashes = 0
    cases = 0
    while cases < 300:
        # Start near the walls of the corner region, where most steps graze something.
        x = rng.uniform(-1.0, 1.5) * (1.0 if "right" in name else -1.0)
        y = rng.uniform(-2.5, 1.0) if name != "straight" else rng.uniform(-5.0, -4.0)
        if not segment.contains_interior(x, y) or wall_distance(x, y, walls) <= CRASH_DISTANCE:
            continue
        speed, heading = rng.uniform(0.0, 5.2), rng.uniform(-math.pi, math.pi)
        steering, throttle = rng.uniform(-1.0, 1.0), rng.uniform(0.0, 30.0)
        px, py, s = _sampled_path(x, y, speed, heading, steering, throttle)
        d = _distances(px, py, walls)
        nx, ny, _, _, crashed = step_car(x, y, speed, heading, steering, throttle, walls)
        if crashed:
            crashes += 1
            assert d.min() <= CRASH_DISTANCE + 1e-6
            assert wall_distance(nx, ny, walls) == pytest.approx(CRASH_DISTANCE, abs=1e-7)
            # The car stopped on its path, and no earlier point of the path is inside the band.
            gaps = np.hypot(px - nx, py - ny)
            at = int(np.argmin(gaps))
            assert gaps[at] <= np.diff(s).max()
            assert (d[: max(at - 1, 0)] > CRASH_DISTANCE - 1e-7).all()
        else:
            assert d.min() > CRASH_DISTANCE
            assert (nx, ny) == pytest.approx((px[-1], py[-1]), abs=1e-9)
        cases += 1
    assert 10 < crashes < 290  # both outcomes are exercised


def test_first_contact_is_exact_for_a_head_on_approach():
    walls = np.array([[1.0, -1.0, 1.0, 1.0]])  # the wall x = 1
    assert first_contact(0.0, 0.0, 0.0, 0.0, 2.0, walls, 0.1) == pytest.approx(0.9, abs=1e-12)
    assert first_contact(0.0, 0.0, 0.0, 0.0, 0.85, walls, 0.1) == np.inf
    # Touching the band exactly at the end of the step counts ("within 0.1 m").
    assert first_contact(0.0, 0.0, 0.0, 0.0, 0.9, walls, 0.1) == pytest.approx(0.9, abs=1e-12)
    # Past the wall's end the end circle decides: the point (1, 1) is 0.1 away at x = 1 - sqrt(0.01 - 0.0025).
    assert first_contact(0.0, 1.05, 0.0, 0.0, 2.0, walls, 0.1) == pytest.approx(1.0 - math.sqrt(0.0075), abs=1e-12)
    # An arc of curvature 1 from (0, 0) heading +x is the unit circle about (0, 1): it meets x = 0.9 after asin(0.9).
    assert first_contact(0.0, 0.0, 0.0, 1.0, 2.0, walls, 0.1) == pytest.approx(math.asin(0.9), abs=1e-12)
    with pytest.raises(ValueError, match="curvature"):
        first_contact(0.0, 0.0, 0.0, 1.0, 3.2, walls, 0.1)
