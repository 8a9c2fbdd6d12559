"""A person at the PyBullet GUI, through a command source (keyboard or gamepad).

Sources turn raw events into one ``Command`` per poll; ``InteractiveHuman`` turns commands
into FIRE's duties. Sources take their raw events from a callable, so tests (and other
front-ends) can feed events in without a display.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lerobot_fire.humans.base import HumanStats, PolicyContext


@dataclass
class Command:
    """What the person asked for since the last poll."""

    motion: np.ndarray = field(default_factory=lambda: np.zeros(6))  # vx vy vz wx wy wz in [-1, 1]
    toggle_gripper: bool = False
    take_over: bool = False  # stop the policy now (a failure the predictor missed)
    hand_back: bool = False
    yes: bool = False  # answer to "will it fail?"
    no: bool = False
    quit: bool = False


class CommandSource(abc.ABC):
    """Polls a device; subclasses map raw events to a Command."""

    help_text: str = ""

    @abc.abstractmethod
    def poll(self) -> Command:
        """What the person asked for since the last poll."""


class InteractiveHuman:
    """FIRE's human duties driven by a person through ``source``."""

    def __init__(
        self,
        env,
        source: CommandSource,
        answer_timeout_s: float | None = None,
        sleep_s: float = 0.02,
    ):
        self.task = env.unwrapped.task
        self.source = source
        self.answer_timeout_s = answer_timeout_s
        self.sleep_s = sleep_s
        self.stats = HumanStats()
        self._gripper_closed = False
        self._pending = Command()
        print(self.source.help_text, flush=True)

    def start_episode(self, env, seed: int) -> None:
        self._gripper_closed = False
        self._pending = Command()

    def _poll(self) -> Command:
        cmd = self.source.poll()
        if cmd.quit:
            raise KeyboardInterrupt("the person quit the session")
        return cmd

    def act(self, observation) -> np.ndarray:
        cmd = self._poll()
        if cmd.toggle_gripper:
            self._gripper_closed = not self._gripper_closed
        if cmd.hand_back:
            self._pending.hand_back = True
        motion = cmd.motion[list(self.task.motion_axes)]
        if self.task.has_gripper:
            motion = np.append(motion, 1.0 if self._gripper_closed else -1.0)
        return np.clip(motion, -1.0, 1.0).astype(np.float32)

    def answer_query(self, ctx: PolicyContext) -> bool:
        """Block until the person answers yes (it will fail) or no."""
        self.stats.queries_answered += 1
        print(
            f"FIRE predicts a failure at step {ctx.step}: will the policy fail? [y]es / [n]o",
            flush=True,
        )
        start = time.monotonic()
        while True:
            cmd = self._poll()
            if cmd.yes or cmd.no:
                return cmd.yes
            if (
                self.answer_timeout_s is not None
                and time.monotonic() - start > self.answer_timeout_s
            ):
                return False
            time.sleep(self.sleep_s)

    def takes_over(self, ctx: PolicyContext) -> bool:
        cmd = self._poll()
        if cmd.toggle_gripper:
            self._gripper_closed = not self._gripper_closed
        if cmd.take_over:
            self.stats.takeovers_unprompted += 1
        return cmd.take_over

    def hands_back(self, ctx: PolicyContext) -> bool:
        self.stats.correction_steps += 1
        back = self._pending.hand_back
        self._pending.hand_back = False
        return back


# -- keyboard in the PyBullet GUI ------------------------------------------------------------
KEY_HELP = """FIRE keyboard controls (PyBullet window focused):
  arrows        move in x / y          e / q   up / down (6-DoF)
  i k / j l / u o   rotate about x / y / z (6-DoF)
  space         open / close the gripper
  t             take over (stop a policy that is about to fail)
  h             hand control back to the policy
  y / n         answer "will it fail?" when FIRE asks
  esc           quit (the session is saved; --resume=true continues it)"""


class KeyboardSource(CommandSource):
    """PyBullet GUI keyboard events (``p.getKeyboardEvents``): held keys move, presses trigger."""

    help_text = KEY_HELP

    def __init__(self, read_events: Callable[[], dict[int, int]]):
        import pybullet as p

        self.read_events = read_events
        self.down, self.triggered = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED
        self.axes = {
            p.B3G_UP_ARROW: (0, 1.0),
            p.B3G_DOWN_ARROW: (0, -1.0),
            p.B3G_LEFT_ARROW: (1, 1.0),
            p.B3G_RIGHT_ARROW: (1, -1.0),
            ord("e"): (2, 1.0),
            ord("q"): (2, -1.0),
            ord("i"): (3, 1.0),
            ord("k"): (3, -1.0),
            ord("j"): (4, 1.0),
            ord("l"): (4, -1.0),
            ord("u"): (5, 1.0),
            ord("o"): (5, -1.0),
        }
        self.escape = 27

    def poll(self) -> Command:
        events = self.read_events()
        cmd = Command()
        for key, state in events.items():
            if key in self.axes and state & self.down:
                axis, sign = self.axes[key]
                cmd.motion[axis] += sign
            if state & self.triggered:
                cmd.toggle_gripper |= key == ord(" ")
                cmd.take_over |= key == ord("t")
                cmd.hand_back |= key == ord("h")
                cmd.yes |= key == ord("y")
                cmd.no |= key == ord("n")
                cmd.quit |= key == self.escape
        cmd.motion = np.clip(cmd.motion, -1.0, 1.0)
        return cmd


def KeyboardHuman(
    env, read_events: Callable[[], dict[int, int]] | None = None, **kwargs
) -> InteractiveHuman:
    """A person on the keyboard of the PyBullet GUI (``render_mode="human"``)."""
    if read_events is None:
        import pybullet as p

        client = env.unwrapped.client
        if p.getConnectionInfo(client)["connectionMethod"] != p.GUI:
            raise RuntimeError(
                "--human.type=keyboard needs the PyBullet GUI: run with --env.render_mode=human."
            )
        read_events = lambda: p.getKeyboardEvents(physicsClientId=client)  # noqa: E731
    return InteractiveHuman(env, KeyboardSource(read_events), **kwargs)


# -- gamepad ---------------------------------------------------------------------------------
PAD_HELP = """FIRE gamepad controls:
  left stick    move in x / y          right stick   z (vertical) / yaw (6-DoF)
  LB / RB       roll -/+ ; hold X + left stick for pitch/roll (6-DoF)
  A             yes ("it will fail") / take over      B   no
  X             open / close the gripper              Y   hand back
  start         quit (the session is saved; --resume=true continues it)"""


@dataclass
class PadState:
    """Raw gamepad state: axes in [-1, 1] (lx, ly, rx, ry) and pressed buttons by name."""

    axes: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    buttons: frozenset[str] = frozenset()


class GamepadSource(CommandSource):
    """Sticks move (with a dead zone); buttons trigger on press (edge), not while held."""

    help_text = PAD_HELP

    def __init__(self, read_state: Callable[[], PadState], dead_zone: float = 0.1):
        self.read_state = read_state
        self.dead_zone = dead_zone
        self._held: frozenset[str] = frozenset()

    def poll(self) -> Command:
        state = self.read_state()
        pressed = state.buttons - self._held
        self._held = state.buttons
        lx, ly, rx, ry = (0.0 if abs(v) < self.dead_zone else float(v) for v in state.axes)
        cmd = Command()
        if "x" in state.buttons:  # X held: the left stick tilts the gripper
            cmd.motion[3], cmd.motion[4] = -ly, lx
        else:
            cmd.motion[0], cmd.motion[1] = -ly, -lx
        cmd.motion[2], cmd.motion[5] = -ry, -rx
        cmd.motion[3] += float("rb" in state.buttons) - float("lb" in state.buttons)
        cmd.toggle_gripper = "x" in pressed
        cmd.yes = cmd.take_over = "a" in pressed
        cmd.no = "b" in pressed
        cmd.hand_back = "y" in pressed
        cmd.quit = "start" in pressed
        cmd.motion = np.clip(cmd.motion, -1.0, 1.0)
        return cmd


def _pygame_reader() -> Callable[[], PadState]:
    try:
        import pygame
    except ImportError as err:
        raise ImportError("--human.type=gamepad needs pygame: pip install pygame") from err
    pygame.init()
    pygame.joystick.init()
    if pygame.joystick.get_count() == 0:
        raise RuntimeError("no gamepad found; plug one in or use --human.type=keyboard.")
    pad = pygame.joystick.Joystick(0)
    names = {0: "a", 1: "b", 2: "x", 3: "y", 4: "lb", 5: "rb", 7: "start"}

    def read() -> PadState:
        pygame.event.pump()
        axes = tuple(pad.get_axis(i) if i < pad.get_numaxes() else 0.0 for i in (0, 1, 3, 4))
        buttons = frozenset(
            n for i, n in names.items() if i < pad.get_numbuttons() and pad.get_button(i)
        )
        return PadState(axes, buttons)

    return read


def GamepadHuman(
    env, read_state: Callable[[], PadState] | None = None, **kwargs
) -> InteractiveHuman:
    """A person with a gamepad (pygame), watching the PyBullet GUI."""
    return InteractiveHuman(env, GamepadSource(read_state or _pygame_reader()), **kwargs)
