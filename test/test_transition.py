"""The transition record codec: round trip and refusals naming the field."""

from types import SimpleNamespace

import numpy as np
import pytest
from sspg_ros.data.transition import (
    BASE_FIELDS,
    decision_label,
    decode,
    encode,
    FIELDS,
    parse_decision,
    parse_tag,
    tag,
    Transition,
    TransitionError,
)


def _dims(dims):
    return [SimpleNamespace(label=n, size=s, stride=st) for n, s, st in dims]


def test_round_trip_is_exact():
    t = Transition(
        np.array([0.1, -2.0, 3.5]),
        np.array([0.25, -1.0]),
        -0.75,
        np.array([1e-9, 2.0, 3.0]),
        True,
        False,
        7,
        41,
        5,
    )
    dims, data = encode(t)
    assert [d[0] for d in dims] == list(FIELDS)
    assert [d[1] for d in dims] == [3, 2, 1, 3, 1, 1, 1, 1, 1]
    assert dims[0][2] == len(data) and dims[-1][2] == 1
    back = decode(_dims(dims), data)
    assert np.array_equal(back.observation, t.observation)
    assert np.array_equal(back.action, t.action)
    assert np.array_equal(back.next_observation, t.next_observation)
    assert (back.reward, back.terminated, back.truncated, back.episode, back.step) == (
        -0.75,
        True,
        False,
        7,
        41,
    )
    assert back.reasoning_steps == 5
    assert parse_tag(tag(3, 12)) == (3, 12) and parse_tag('') is None and parse_tag('exsy') is None


def test_records_of_older_bags_decode_without_reasoning_steps():
    t = Transition(np.zeros(2), np.ones(1), 1.0, np.zeros(2), False, True, 2, 9)
    dims, data = encode(t)
    assert [d[0] for d in dims] == list(BASE_FIELDS)
    back = decode(_dims(dims), data)
    assert back.reasoning_steps is None and back.truncated and back.step == 9


def test_an_action_label_carries_an_exploration_decisions_step_count():
    assert decision_label(tag(3, 12), 7) == 'e3s12/k7'
    assert parse_decision('e3s12/k7') == ((3, 12), 7)
    assert parse_tag('e3s12/k7') == (3, 12)
    assert decision_label(tag(3, 12), 0) == 'e3s12'  # evaluation decision: N̂ untouched
    assert parse_decision('e3s12') == ((3, 12), 0)
    assert parse_decision('e3s12/kx') == ((3, 12), 0) and parse_decision('') == (None, 0)


def test_bad_records_are_refused_by_field():
    t = Transition(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False, False, 0, 0)
    dims, data = encode(t)
    with pytest.raises(TransitionError, match='sum to 10, data has 9'):
        decode(_dims(dims), data[:-1])
    bad = list(data)
    bad[3] = float('nan')
    with pytest.raises(TransitionError, match="'reward' holds non-finite"):
        decode(_dims(dims), bad)
    renamed = [('obs', *dims[0][1:])] + dims[1:]
    with pytest.raises(TransitionError, match='labels'):
        decode(_dims(renamed), data)
    wrong = list(dims)
    wrong[2], wrong[3] = ('reward', 2, dims[2][2]), ('next_observation', 1, dims[3][2])
    with pytest.raises(TransitionError, match="'reward' has size 2"):
        decode(_dims(wrong), data)
