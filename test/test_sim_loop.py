"""
sim_bridge's stepping rules without ROS (``sspg_ros.envs.loop.SimLoop``), on a real MuJoCo task.

The outbox below records what the loop hands out; time is passed in, so every rule (the lockstep
handshake, stale and late actions, pacing by the learner, real time, the episode limit) is
checked at exact instants.
"""

import numpy as np
import pytest
from sspg_ros.envs import make_env
from sspg_ros.envs.loop import LEFT_AFTER_S, RESEND_S, SimLoop, START_GRACE_S
from sspg_ros.envs.stepper import EnvStepper


class Recorded:
    """An ``Outbox`` that keeps what it was handed."""

    def __init__(self) -> None:
        self.observations, self.steps, self.warnings, self.finished = [], [], [], []

    def observation(self, tag, obs, stamp_ns):
        self.observations.append(tag)

    def last_frame(self, frame, stamp_ns):
        raise AssertionError('a state task has no frames')

    def step(self, out, sim_time_ns):
        self.steps.append((out, sim_time_ns))

    def warn(self, kind, message):
        self.warnings.append((kind, message))

    def done(self, message):
        self.finished.append(message)


@pytest.fixture()
def sim():
    s = EnvStepper(make_env('InvertedPendulum-v5', 5), seed=3)
    yield s
    s.env.close()


def _loop(sim, **kw):
    box = Recorded()
    return SimLoop(sim, box, period_s=0.04, **kw), box


def test_lockstep_handshake_stale_and_held_actions(sim):
    loop, box = _loop(sim, timeout_s=1.0, pacing=False)  # unpaced: no wait for a learner
    loop.lockstep_tick(0.0, ready=False, learner_present=True)
    assert not loop.started and box.observations == []
    loop.lockstep_tick(1.0, ready=True, learner_present=False)
    assert box.observations == [(0, 0)]
    loop.lockstep_tick(1.0 + RESEND_S + 0.01, ready=True, learner_present=True)
    assert box.observations == [(0, 0), (0, 0)]  # re-sent until the first action comes
    loop.on_action((0, 1), [0.1], 3, 1.3)  # not the tag awaited
    assert loop.stale == 1 and box.steps == [] and box.warnings[-1][0] == 'stale'
    loop.on_action((0, 0), [0.1], 3, 1.4)
    out, clock = box.steps[0]
    assert out.transition.step == 0 and out.transition.reasoning_steps == 3
    assert clock == 40_000_000 and box.observations[-1] == (0, 1)
    loop.lockstep_tick(1.5 + RESEND_S, ready=True, learner_present=True)  # connected: no resend
    assert box.observations[-1] == (0, 1) and len(box.observations) == 3
    loop.lockstep_tick(2.41, ready=True, learner_present=True)  # 1.01 s after: the safe action
    held, _ = box.steps[1]
    assert sim.counters.held == 1 and np.array_equal(held.transition.action, sim.safe)
    assert held.transition.reasoning_steps == 0


def test_the_episode_limit_ends_the_run_with_its_returns(sim):
    loop, box = _loop(sim, episodes=2, pacing=False)
    loop.lockstep_tick(0.0, ready=True, learner_present=False)
    now = 0.0
    while not box.finished:
        now += 0.01
        loop.on_action(loop.tag, [0.0], 2, now)
    assert len(loop.returns) == 2 and loop.steps == 10  # max_episode_steps 5
    assert box.finished[0].startswith('done: 2 episodes, returns [')
    assert loop.waiting_since is None and box.observations[-1] == (1, 4)


def test_pacing_holds_for_the_learner_and_goes_on_when_it_leaves(sim):
    loop, box = _loop(sim, pacing=True, pacing_timeout_s=30.0)
    loop.on_progress({'transitions': 0, 'updates': 0, 'earned': 0, 'paid': {}}, 0.0)
    loop.lockstep_tick(0.0, ready=True, learner_present=True)
    loop.on_action((0, 0), [0.0], 2, 0.1)
    assert loop.held_since == 0.1 and box.observations == [(0, 0)]  # waits for the learner
    assert loop.values(0.2)['unpaid'] == 1 and loop.paced()
    loop.on_progress({'transitions': 1, 'updates': 1, 'earned': 1, 'paid': {'': (0, 0)}}, 0.5)
    assert loop.held_since is None and box.observations == [(0, 0), (0, 1)]
    assert loop.learner_wait_s == pytest.approx(0.4)
    loop.on_action((0, 1), [0.0], 2, 0.6)
    assert loop.held_since == 0.6
    loop.lockstep_tick(1.0, ready=True, learner_present=False)  # gone for 0 s: still held
    loop.lockstep_tick(1.0 + LEFT_AFTER_S - 0.01, ready=True, learner_present=False)
    assert loop.held_since is not None
    loop.lockstep_tick(1.0 + LEFT_AFTER_S, ready=True, learner_present=False)
    assert loop.held_since is None and box.observations[-1] == (0, 2)
    assert 'the learner left' in box.warnings[-1][1] and loop.learner == {}


def test_a_silent_learner_is_waited_for_at_most_the_pacing_timeout(sim):
    loop, box = _loop(sim, pacing=True, pacing_timeout_s=5.0)
    loop.on_progress({'transitions': 0, 'updates': 0, 'earned': 0, 'paid': {}}, 0.0)
    loop.lockstep_tick(0.0, ready=True, learner_present=True)
    loop.on_action((0, 0), [0.0], 2, 0.0)
    loop.lockstep_tick(5.0, ready=True, learner_present=True)
    assert loop.held_since is not None
    loop.lockstep_tick(5.01, ready=True, learner_present=True)
    assert loop.held_since is None and 'did not report for 5.0 s' in box.warnings[-1][1]
    assert loop.learner  # it is still there: the records stay, the unpaid window is cleared


def test_a_fleet_simulator_is_released_by_its_own_paid_tag_only(sim):
    loop, box = _loop(sim, pacing=True, actor='actor_1')
    loop.on_progress({'transitions': 0, 'updates': 0, 'earned': 0, 'paid': {}}, 0.0)
    loop.lockstep_tick(0.0, ready=True, learner_present=True)
    loop.on_action((0, 0), [0.0], 2, 0.1)
    assert loop.held_since == 0.1
    others = {'actor_0': (0, 0), '': (0, 0)}  # the same tag, another actor's
    loop.on_progress({'transitions': 2, 'updates': 2, 'earned': 2, 'paid': others}, 0.2)
    assert loop.held_since is not None and box.observations == [(0, 0)]
    mine = dict(others, actor_1=(0, 0))
    loop.on_progress({'transitions': 3, 'updates': 3, 'earned': 3, 'paid': mine}, 0.3)
    assert loop.held_since is None and box.observations == [(0, 0), (0, 1)]


def test_the_start_waits_for_the_first_report_of_a_learner_in_the_graph(sim):
    alone, alone_box = _loop(sim, pacing=True)
    alone.lockstep_tick(0.0, ready=True, learner_present=False)  # a moment for one to show
    assert not alone.started
    alone.lockstep_tick(START_GRACE_S, ready=True, learner_present=False)
    assert alone.started and alone_box.observations == [(0, 0)]
    loop, box = _loop(sim, pacing=True, pacing_timeout_s=5.0)
    loop.lockstep_tick(0.0, ready=True, learner_present=True)  # seen, its record not yet here
    assert not loop.started and box.observations == []
    loop.on_progress({'transitions': 0, 'updates': 0, 'earned': 0, 'paid': {}}, 0.5)
    loop.lockstep_tick(0.6, ready=True, learner_present=True)
    assert loop.started and box.observations == [(0, 0)]
    loop.on_action((0, 0), [0.0], 2, 0.7)
    assert loop.held_since == 0.7  # paced from the first step
    late, late_box = _loop(sim, pacing=True, pacing_timeout_s=5.0)
    late.lockstep_tick(0.0, ready=True, learner_present=True)
    late.lockstep_tick(5.0, ready=True, learner_present=True)
    assert not late.started
    late.lockstep_tick(5.01, ready=True, learner_present=True)  # it never reported: start
    assert late.started and 'sent no record for 5.0 s' in late_box.warnings[-1][1]


def test_without_pacing_the_learner_is_never_waited_for(sim):
    loop, box = _loop(sim, pacing=False)
    loop.lockstep_tick(0.0, ready=True, learner_present=True)
    loop.on_progress({'transitions': 0, 'updates': 0, 'earned': 0, 'paid': {}}, 0.0)
    loop.on_action((0, 0), [0.0], 2, 0.1)
    assert loop.held_since is None and box.observations == [(0, 0), (0, 1)]


def test_realtime_steps_with_the_newest_action_and_counts_late_ones(sim):
    clock = [100.0]  # when an observation goes out (the latency is measured from then)
    loop, box = _loop(sim, mode='realtime', clock=lambda: clock[0])
    loop.realtime_tick(100.0)  # no action yet: the safe one
    assert sim.counters.held == 1 and box.observations == [(0, 1)] and loop.t0 == 100.0
    loop.on_action((0, 1), [0.2], 4, 100.01)
    clock[0] = 100.04
    loop.realtime_tick(100.04)
    out, _ = box.steps[-1]
    assert out.transition.action.tolist() == [0.2] and out.transition.reasoning_steps == 4
    assert loop.late == 0 and loop.values(100.05)['action_latency_p50_ms'] == '10.000'
    loop.realtime_tick(100.08)  # no new action for (0, 2): late, the same action again
    out, _ = box.steps[-1]
    assert loop.late == 1 and out.transition.action.tolist() == [0.2]
    assert out.transition.reasoning_steps == 0  # a decision's steps count once
    assert loop.values(101.0)['steps_per_s'] == '3.0'  # 3 steps in the second since the start


def test_a_failing_simulator_step_abandons_the_episode_and_goes_on(sim, monkeypatch):
    from sspg_ros.envs.base import EnvError

    loop, box = _loop(sim, pacing=False)
    loop.lockstep_tick(0.0, ready=True, learner_present=False)
    loop.on_action((0, 0), [0.0], 2, 0.1)
    real_step = sim.env.step

    def failing(action):
        monkeypatch.setattr(sim.env, 'step', real_step)  # once
        raise EnvError('InvertedPendulum-v5 step: obs[2] = nan (non-finite)')

    monkeypatch.setattr(sim.env, 'step', failing)
    loop.on_action((0, 1), [0.0], 2, 0.2)
    assert box.warnings[-1][0] == 'simulator' and 'episode 0 abandoned' in box.warnings[-1][1]
    assert len(box.steps) == 1 and box.observations[-1] == (1, 0)  # no record; episode 1 goes
    loop.on_action((1, 0), [0.0], 2, 0.3)
    assert box.steps[-1][0].transition.episode == 1 and len(box.steps) == 2
