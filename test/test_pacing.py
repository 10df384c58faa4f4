"""The pacing protocol without ROS: what the learner reports paid and when the simulator waits."""

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sspg_interfaces.msg import LearnerProgress
from sspg_ros.data import pacing
from sspg_ros.data.pacing import PacingError, PaidTracker, PROGRESS_FIELDS, UnpaidWindow


def test_paid_moves_only_when_the_earned_updates_have_run():
    tracker = PaidTracker()
    tracker.received((0, 0), 0)  # before learning_starts: nothing earned, paid at once
    assert tracker.advance(0) and tracker.paid == {'': (0, 0)}
    tracker.received((0, 1), 2)  # UTD 2
    tracker.received((0, 2), 4)
    assert not tracker.advance(1) and tracker.paid == {'': (0, 0)}
    assert tracker.advance(3) and tracker.paid == {'': (0, 1)}
    assert tracker.advance(4) and tracker.paid == {'': (0, 2)}
    record = tracker.record(3, 4, 4)
    assert record == {'transitions': 3, 'updates': 4, 'earned': 4, 'paid': {'': (0, 2)}}
    assert list(record) == list(PROGRESS_FIELDS)


def test_a_fleet_is_paid_in_the_order_its_transitions_came_each_actor_its_own_tag():
    tracker = PaidTracker()
    tracker.received((0, 0), 2, 'actor_0')
    tracker.received((5, 3), 4, 'actor_1')
    tracker.received((0, 1), 6, 'actor_0')
    assert not tracker.advance(1) and tracker.paid == {}
    assert tracker.advance(4) and tracker.paid == {'actor_0': (0, 0), 'actor_1': (5, 3)}
    assert tracker.advance(6) and tracker.paid == {'actor_0': (0, 1), 'actor_1': (5, 3)}


def test_the_progress_record_survives_the_typed_message():
    tracker = PaidTracker()
    before = tracker.record(5, 0, 0)  # nothing paid yet: no actor named
    msg = deserialize_message(serialize_message(pacing.to_message(before, LearnerProgress())),
                              LearnerProgress)
    assert list(msg.paid_actors) == [] and pacing.from_message(msg) == before
    tracker.received((3, 9), 1, 'actor_1')
    tracker.received((0, 2), 1, 'actor_0')
    tracker.advance(1)
    paid = tracker.record(6, 1, 1)
    msg = deserialize_message(serialize_message(pacing.to_message(paid, LearnerProgress())),
                              LearnerProgress)
    assert list(msg.paid_actors) == ['actor_0', 'actor_1']
    assert list(msg.paid_episodes) == [0, 3] and list(msg.paid_steps) == [2, 9]
    assert pacing.from_message(msg) == paid
    msg.paid_steps = [2]  # a foreign publisher's arrays of two lengths: refused, not misread
    with pytest.raises(PacingError, match='paid_steps of 2, 2 and 1 entries'):
        pacing.from_message(msg)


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
