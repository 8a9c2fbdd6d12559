"""The humans: simulated look-ahead leaves the sim untouched; keyboard and gamepad events drive FIRE."""

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest

from lerobot_fire.experts import ExpertConfig, make_expert
from lerobot_fire.humans import PolicyContext, SimulatedHuman, SimulatedHumanConfig
from lerobot_fire.humans.interactive import GamepadHuman, KeyboardHuman, PadState


@pytest.fixture
def pushing_env():
    env = gym.make("lerobot_fire/PushingXY-v0")
    yield env
    env.close()


def trajectory(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(
            np.concatenate([obs["agent_pos"], obs["environment_state"], [r, info["is_success"]]])
        )
    return np.stack(out)


def _after_lookahead(env, actions, policy):
    obs, _ = env.reset(seed=5)
    for a in actions[:10]:
        obs, *_ = env.step(a)
    human = SimulatedHuman(env, SimulatedHumanConfig(expert=ExpertConfig(noise=0.0)), seed=0)
    human.policy_would_succeed(PolicyContext(env, obs, 10, 70, policy))
    assert human.stats.lookahead_steps > 0
    rest = trajectory(env, actions[10:])
    assert env.unwrapped.step_count == 30  # the look-ahead's steps are not counted
    return rest


def test_lookahead_leaves_the_simulator_as_it_was(pushing_env):
    env = pushing_env
    actions = np.random.default_rng(0).uniform(-1, 1, (30, 2)).astype(np.float32)
    env.reset(seed=5)
    trajectory(env, actions[:10])
    reference = trajectory(env, actions[10:])
    # No new contact during the look-ahead: bit for bit.
    idle = _after_lookahead(env, actions, lambda o: np.zeros(2, np.float32))
    np.testing.assert_array_equal(idle, reference)
    # The look-ahead pushes the cube: PyBullet's restoreState leaves solver internals of the new
    # contact behind (a known Bullet limitation), visible only at the 1e-7 m level.
    expert = make_expert(env, ExpertConfig(noise=0.0))
    pushed = _after_lookahead(env, actions, lambda o: expert.clean_action())
    np.testing.assert_allclose(pushed, reference, rtol=0, atol=1e-6)


def test_lookahead_judges_a_good_and_a_bad_policy(pushing_env):
    env = pushing_env
    obs, _ = env.reset(seed=1)
    human = SimulatedHuman(env, SimulatedHumanConfig(), seed=0)
    expert = make_expert(env, ExpertConfig(noise=0.0))
    good = PolicyContext(env, obs, 0, 70, lambda o: expert.clean_action())
    idle = PolicyContext(env, obs, 0, 70, lambda o: np.zeros(2, np.float32))
    assert human.answer_query(good) is False  # it will not fail
    assert human.answer_query(idle) is True  # standing still fails
    assert human.stats.queries_answered == 2


def test_answer_errors_are_seeded_and_flip_answers(pushing_env):
    env = pushing_env
    obs, _ = env.reset(seed=1)
    idle = PolicyContext(env, obs, 0, 70, lambda o: np.zeros(2, np.float32))

    def answers(seed):
        h = SimulatedHuman(env, SimulatedHumanConfig(answer_error_rate=0.5), seed=seed)
        h.start_episode(env, 3)
        return [h.answer_query(idle) for _ in range(12)]

    assert answers(0) == answers(0)
    assert False in answers(0) and True in answers(0)


def test_simulated_human_notices_every_k_steps_with_delay(pushing_env):
    env = pushing_env
    obs, _ = env.reset(seed=1)
    cfg = SimulatedHumanConfig(notice_every=3, reaction_delay=2)
    human = SimulatedHuman(env, cfg, seed=0)
    human.start_episode(env, 1)
    idle = PolicyContext(env, obs, 0, 70, lambda o: np.zeros(2, np.float32))
    decisions = [human.takes_over(idle) for _ in range(6)]
    # looks at the 3rd step, foresees the failure, reacts two steps later
    assert decisions == [False, False, False, False, True, False]


def test_simulated_human_hands_back_when_the_policy_can_finish(pushing_env):
    env = pushing_env
    obs, _ = env.reset(seed=1)
    cfg = SimulatedHumanConfig(
        min_correction_steps=2, handback_check_every=1, max_correction_steps=5
    )
    human = SimulatedHuman(env, cfg, seed=0)
    expert = make_expert(env, ExpertConfig(noise=0.0))
    good = lambda n: PolicyContext(env, obs, 0, 70, lambda o: expert.clean_action(), n)  # noqa: E731
    idle = lambda n: PolicyContext(env, obs, 0, 70, lambda o: np.zeros(2, np.float32), n)  # noqa: E731
    assert human.hands_back(good(1)) is False  # not before min_correction_steps
    assert human.hands_back(good(2)) is True
    assert human.hands_back(idle(3)) is False
    assert human.hands_back(idle(5)) is True  # max_correction_steps


class FakeKeys:
    """Feeds PyBullet-style keyboard events: {key: state flags} per poll."""

    def __init__(self):
        self.queue = []

    def push(self, events):
        self.queue.append(events)

    def __call__(self):
        return self.queue.pop(0) if self.queue else {}


def test_keyboard_events_drive_takeover_answers_steering_and_gripper():
    env = gym.make("lerobot_fire/PickAndPlaceXY-v0")
    env.reset(seed=0)
    keys = FakeKeys()
    human = KeyboardHuman(env, read_events=keys, sleep_s=0.0)
    ctx = PolicyContext(env, {}, 0, 70, lambda o: np.zeros(3, np.float32))
    down, hit = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED
    keys.push({})
    assert human.takes_over(ctx) is False
    keys.push({ord("t"): hit})
    assert human.takes_over(ctx) is True
    keys.push({p.B3G_UP_ARROW: down, p.B3G_LEFT_ARROW: down, ord(" "): hit})
    np.testing.assert_array_equal(human.act({}), [1.0, 1.0, 1.0])  # +x, +y, gripper closed
    keys.push({p.B3G_RIGHT_ARROW: down})
    np.testing.assert_array_equal(human.act({}), [0.0, -1.0, 1.0])
    keys.push({ord("h"): hit})
    human.act({})
    assert human.hands_back(ctx) is True
    assert human.hands_back(ctx) is False
    keys.push({})
    keys.push({ord("n"): hit})
    assert human.answer_query(ctx) is False  # waits through an empty poll, then "no"
    keys.push({ord("y"): hit})
    assert human.answer_query(ctx) is True
    keys.push({27: hit})
    with pytest.raises(KeyboardInterrupt):
        human.takes_over(ctx)
    env.close()


def test_gamepad_buttons_trigger_on_press_and_sticks_steer():
    env = gym.make("lerobot_fire/PickAndPlaceXY-v0")
    env.reset(seed=0)
    states = [
        PadState(buttons=frozenset({"a"})),
        PadState(buttons=frozenset({"a"})),  # still held: no second trigger
        PadState(axes=(0.0, -1.0, 0.0, 0.0), buttons=frozenset({"x"})),
        PadState(axes=(-0.5, -1.0, 0.0, 0.0)),
        PadState(axes=(0.05, 0.05, 0.0, 0.0), buttons=frozenset({"b"})),
    ]
    human = GamepadHuman(env, read_state=lambda: states.pop(0))
    ctx = PolicyContext(env, {}, 0, 70, lambda o: np.zeros(3, np.float32))
    assert human.takes_over(ctx) is True
    assert human.takes_over(ctx) is False
    human.act({})  # X pressed: gripper toggles closed
    np.testing.assert_allclose(human.act({}), [1.0, 0.5, 1.0])
    assert human.answer_query(ctx) is False  # B, and the stick inside the dead zone does nothing
    env.close()
