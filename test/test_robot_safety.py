"""The command guards without ROS: watchdog, soft start, rate limit, safe behaviour, e-stop."""

from __future__ import annotations

import numpy as np
import pytest
from sspg_ros.errors import InputError
from sspg_ros.robot.safety import CommandGuard, SourceWatch
from sspg_ros.robot.samples import JointSample

LOWER, UPPER = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
PERIOD = 0.008


def guard(**kw: object) -> CommandGuard:
    """Return a guard over two joints with a default pose of (0.5, -0.5)."""
    return CommandGuard(np.array([0.5, -0.5]), LOWER, UPPER, **kw)


def test_watchdog_names_missing_and_stale_sources_by_their_stamps() -> None:
    watch = SourceWatch({'joints': 'joint_states', 'imu': 'imu'}, max_age_ns=50_000_000)
    assert watch.problems(0) == ["source 'joints' (joint_states): nothing received",
                                 "source 'imu' (imu): nothing received"]
    watch.put('joints', JointSample(1_000_000_000, ('a',), (0.0,)))
    watch.put('imu', JointSample(1_000_000_000, ('a',), (0.0,)))
    assert watch.problems(1_050_000_000) == []  # exactly max_age old: still fresh
    stale = watch.problems(1_050_000_001)
    assert len(stale) == 2 and "source 'joints' (joint_states): 50.0 ms old" in stale[0]


def test_soft_start_moves_from_the_start_pose_and_never_overshoots() -> None:
    g = guard(soft_start_s=0.1)
    start = np.array([-0.8, 1.5])
    g.activate(0.0, start)
    target = np.array([0.9, -1.9])
    outs = []
    for k in range(20):
        out, _ = g.tick(target, None, k * PERIOD)
        outs.append(out)
    outs = np.array(outs)
    lo, hi = np.minimum(start, target), np.maximum(start, target)
    assert np.all(outs >= lo - 1e-12) and np.all(outs <= hi + 1e-12)
    assert np.all(np.diff(outs[:, 0]) >= -1e-12) and np.all(np.diff(outs[:, 1]) <= 1e-12)
    np.testing.assert_allclose(outs[0], start)
    np.testing.assert_allclose(outs[-1], target)  # reached once soft_start_s has passed
    assert g.state == 'running'


def test_soft_start_from_a_pose_outside_the_limits_starts_inside_them() -> None:
    g = guard(soft_start_s=0.1)
    g.activate(0.0, np.array([5.0, -5.0]))
    out, _ = g.tick(np.zeros(2), None, 0.0)
    np.testing.assert_allclose(out, [1.0, -2.0])


def test_rate_limit_bounds_every_tick_change() -> None:
    g = guard(soft_start_s=0.0, rate_limit=0.05)
    g.activate(0.0, np.zeros(2))
    prev = g.tick(np.zeros(2), None, 0.0)[0]
    for k in range(1, 30):
        out = g.tick(np.array([1.0, -2.0]) * (-1) ** k, None, k * PERIOD)[0]
        assert np.all(np.abs(out - prev) <= 0.05 + 1e-12)
        prev = out


@pytest.mark.parametrize('safe', ['hold', 'default_pose', 'stop'])
def test_a_problem_enters_the_safe_behaviour_at_once_and_fresh_input_leaves_it(safe: str) -> None:
    g = guard(soft_start_s=0.0, safe=safe)
    g.activate(0.0)
    sent, _ = g.tick(np.array([0.2, 0.3]), None, 0.0)
    out, event = g.tick(np.array([0.9, 0.9]), "source 'joints': 60.0 ms old", PERIOD)
    assert g.state == 'safe' and event is not None and 'joints' in event
    expected = {'hold': sent, 'default_pose': np.array([0.5, -0.5]), 'stop': None}[safe]
    if expected is None:
        assert out is None
    else:
        np.testing.assert_allclose(out, expected)
    # the same problem, older: not logged again; another problem: logged
    assert g.tick(np.array([0.9, 0.9]), "source 'joints': 68.0 ms old", 2 * PERIOD)[1] is None
    assert 'foot' in g.tick(None, "joint 'foot' missing", 2 * PERIOD)[1]
    out, event = g.tick(np.array([0.9, 0.9]), None, 3 * PERIOD)
    assert event is not None and 'fresh again' in event and g.state == 'running'
    assert "joint 'foot' missing" in event  # names the problem that ended
    np.testing.assert_allclose(out, [0.9, 0.9])


def test_recovery_goes_through_a_soft_start_from_the_last_command() -> None:
    g = guard(soft_start_s=0.1, safe='hold')
    g.activate(0.0, np.zeros(2))
    for k in range(20):
        g.tick(np.array([0.4, 0.4]), None, k * PERIOD)
    g.tick(None, 'stale', 0.2)
    out, _ = g.tick(np.array([-0.4, -0.4]), None, 0.3)
    np.testing.assert_allclose(out, [0.4, 0.4])  # the first tick after recovery: where it was
    assert g.state == 'soft_start'


def test_estop_is_latched_until_reset_whatever_the_input() -> None:
    g = guard(soft_start_s=0.05, safe='default_pose')
    g.activate(0.0, np.zeros(2))
    for k in range(10):
        g.tick(np.array([0.8, 0.8]), None, k * PERIOD)
    assert g.estop('test') is not None and g.estop('again') is None
    for k in range(10, 20):
        out, _ = g.tick(np.array([0.8, 0.8]), None, k * PERIOD)
        np.testing.assert_allclose(out, [0.5, -0.5])
    assert g.state == 'estop'
    assert g.reset_estop(0.2) is not None and g.reset_estop(0.2) is None
    out, _ = g.tick(np.array([0.8, 0.8]), None, 0.2)
    np.testing.assert_allclose(out, [0.5, -0.5])  # the soft start begins at the last command
    out, _ = g.tick(np.array([0.8, 0.8]), None, 0.3)
    np.testing.assert_allclose(out, [0.8, 0.8])


def test_inactive_guard_sends_nothing_and_deactivate_sends_the_safe_command() -> None:
    g = guard(soft_start_s=0.0, safe='default_pose')
    assert g.tick(np.zeros(2), None, 0.0) == (None, None)
    g.activate(0.0)
    g.tick(np.zeros(2), None, 0.0)
    np.testing.assert_allclose(g.deactivate(), [0.5, -0.5])
    assert g.tick(np.zeros(2), None, 1.0) == (None, None)


def test_bad_guard_settings_are_refused_naming_them() -> None:
    with pytest.raises(InputError, match='safe_behaviour'):
        guard(safe='freeze')
    with pytest.raises(InputError, match='soft_start_s'):
        guard(soft_start_s=-1.0)


def test_the_estop_outlives_deactivation_and_activation() -> None:
    g = guard(soft_start_s=0.0, safe='default_pose')
    g.activate(0.0)
    g.tick(np.array([0.8, 0.8]), None, 0.0)
    g.estop('test')
    g.deactivate()
    assert 'latched' in g.activate(1.0)  # activation does not release it
    np.testing.assert_allclose(g.tick(np.array([0.8, 0.8]), None, 1.0)[0], [0.5, -0.5])
    g.deactivate()
    assert g.reset_estop(2.0) == 'emergency stop reset'  # reset while inactive
    g.activate(3.0)
    np.testing.assert_allclose(g.tick(np.array([0.8, 0.8]), None, 3.0)[0], [0.8, 0.8])
    g.deactivate()
    assert g.estop('while inactive') is not None  # latched even when not acting
    assert 'latched' in g.activate(4.0)
