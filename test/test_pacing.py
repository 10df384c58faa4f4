"""The pacing protocol without ROS: what the learner reports paid and when the simulator waits."""

from sspg_ros.data.pacing import PaidTracker, parse_progress, PROGRESS_FIELDS, UnpaidWindow


def test_paid_moves_only_when_the_earned_updates_have_run():
    tracker = PaidTracker()
    tracker.received((0, 0), 0)  # before learning_starts: nothing earned, paid at once
    assert tracker.advance(0) and tracker.paid == (0, 0)
    tracker.received((0, 1), 2)  # UTD 2
    tracker.received((0, 2), 4)
    assert not tracker.advance(1) and tracker.paid == (0, 0)
    assert tracker.advance(3) and tracker.paid == (0, 1)
    assert tracker.advance(4) and tracker.paid == (0, 2)
    dims, data = tracker.record(3, 4, 4)
    assert [d[0] for d in dims] == list(PROGRESS_FIELDS) and dims[0][2] == 5
    assert parse_progress([d[0] for d in dims], data) == {
        'transitions': 3.0, 'updates': 4.0, 'earned': 4.0, 'paid_episode': 0.0, 'paid_step': 2.0,
    }
    assert parse_progress(['x'], [1.0]) is None


def test_the_simulator_waits_once_more_than_max_ahead_are_unpaid():
    window = UnpaidWindow(max_ahead=1)
    window.sent((0, 0))
    assert not window.must_wait()
    window.sent((0, 1))
    assert window.must_wait() and window.outstanding == 2
    window.paid((7, 7))  # a tag this simulator never sent (another run's): ignored
    assert window.outstanding == 2
    window.paid((0, 0))
    assert not window.must_wait() and window.outstanding == 1
    window.sent((1, 0))
    window.paid((1, 0))  # paying a later tag pays everything before it
    assert window.outstanding == 0
    strict = UnpaidWindow()
    strict.sent((0, 0))
    assert strict.must_wait()
    strict.clear()
    assert not strict.must_wait()
