"""Algorithm 1 of FIRE, one episode at a time.

The policy acts; after warm-up every step's D feeds the failure predictor. A prediction
halts the policy and asks the human; yes (true positive) hands control to the human, no
(false positive) makes the predictor more patient. A human who stops an unflagged policy
(false negative) makes it quicker. Human steps go to D_E, policy steps to D_pi, and the
last pair of a successful episode to D_E. After each episode D and the policy are updated,
and every ``reclone_every`` new expert pairs the policy is re-cloned on all of D_E.

The actor is the fire policy's MLP, or (``actor``) any LeRobot policy wrapped by
``LeRobotActor``: it acts through its own processors, D scores the action it executed, its
look-ahead runs in ``imagine`` (no side effects on its action queue), and it is retrained
with its own loss by a ``PolicyFinetuner`` on D_E kept as episodes.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from lerobot_fire.humans.base import Human, PolicyContext
from lerobot_fire.loop.actors import LeRobotActor
from lerobot_fire.loop.buffers import PairBuffer, is_validation_episode
from lerobot_fire.loop.finetune import PolicyFinetuner
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.trainer import FireTrainer
from lerobot_fire.policies.fire.modeling_fire import FirePolicy


@dataclass
class LoopConfig:
    warmup_policy_pairs: int = (
        10_000  # policy pairs collected before D trains and failures are predicted
    )
    reclone_every: int = 500  # d: re-clone after this many new expert pairs
    end_on_success: bool = True  # an episode ends at success (its last pair goes to D_E)

    def __post_init__(self) -> None:
        if self.warmup_policy_pairs < 0 or self.reclone_every < 1:
            raise ValueError("warmup_policy_pairs must be >= 0 and reclone_every >= 1.")


@dataclass
class Counters:
    """Everything the loop counts; saved for --resume."""

    episodes: int = 0
    env_steps: int = 0
    policy_pairs: int = 0
    expert_samples: int = 0  # expert pairs from the human in the loop (corrections + last pairs)
    demo_samples: int = 0  # expert pairs from the initial demonstrations
    expert_at_last_clone: int = 0
    discriminator_updates: int = 0
    reclones: int = 0
    queries: int = 0
    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0
    correction_steps: int = 0
    successes: int = 0

    @property
    def warmed_up(self) -> bool:
        return self.discriminator_updates > 0


@dataclass
class Frame:
    """One recorded step: the observation the action was chosen from and what followed."""

    observation: dict
    action: np.ndarray
    reward: float
    done: bool
    success: bool
    intervention: bool
    expert: bool
    discriminator_score: float
    failure_predicted: bool
    beta: int


@dataclass
class EpisodeResult:
    seed: int
    frames: list[Frame] = field(default_factory=list)
    success: bool = False
    queries: int = 0
    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0
    correction_steps: int = 0
    mean_d: float = float("nan")

    def metrics(self) -> dict:
        out = asdict(self)
        out.pop("frames")
        out["steps"] = len(self.frames)
        return out


class FireLoop:
    def __init__(
        self,
        env,
        policy: FirePolicy,
        normalization: Normalization,
        trainer: FireTrainer,
        human: Human,
        config: LoopConfig,
        expert_pairs: PairBuffer,
        policy_pairs: PairBuffer,
        counters: Counters | None = None,
        actor: LeRobotActor | None = None,
        finetuner: PolicyFinetuner | None = None,
    ):
        """``policy`` holds D and the failure predictor; its MLP acts unless ``actor`` is given."""
        if (actor is None) != (finetuner is None):
            raise ValueError("a wrapped actor needs its finetuner, and a finetuner its actor.")
        self.env = env
        self.policy = policy
        self.norm = normalization
        self.trainer = trainer
        self.human = human
        self.config = config
        self.expert_pairs = expert_pairs
        self.policy_pairs = policy_pairs
        self.counters = counters or Counters()
        self.actor = actor
        self.finetuner = finetuner
        self.horizon = env.spec.max_episode_steps if env.spec else env.unwrapped.task.horizon

    # -- the policy as the loop and the human see it ------------------------------------------
    @torch.no_grad()
    def _actor(self, state_n: np.ndarray) -> tuple[np.ndarray, float]:
        s = torch.from_numpy(state_n).unsqueeze(0)
        a = self.policy.actor_action(s)
        d = torch.sigmoid(self.policy.discriminator_logits(s, a))
        return a[0].numpy(), float(d[0])

    @torch.no_grad()
    def _score(self, state_n: np.ndarray, action_n: np.ndarray) -> float:
        s = torch.from_numpy(state_n).unsqueeze(0)
        a = torch.from_numpy(action_n).unsqueeze(0)
        return float(torch.sigmoid(self.policy.discriminator_logits(s, a))[0])

    def policy_action(self, observation: dict) -> np.ndarray:
        """The policy's env action for an observation; no side effects (used by look-ahead)."""
        if self.actor is not None:
            raise RuntimeError(
                "a wrapped policy keeps state between steps: look ahead through "
                "actor.imagine(env) and evaluate with actor.env_policy(env)."
            )
        a_n, _ = self._actor(self.norm.state(observation))
        return np.clip(self.norm.unnormalize_action(a_n), -1.0, 1.0)

    def _imagination(self, fresh: bool):
        """The ``policy_action`` a human may roll forward now, restoring the actor afterwards."""
        if self.actor is None:
            return nullcontext(self.policy_action)
        return self.actor.imagine(self.env, fresh=fresh)

    # -- one episode -------------------------------------------------------------------------
    def run_episode(self, seed: int) -> EpisodeResult:
        env, human, predictor = self.env, self.human, self.policy.failure_predictor
        result = EpisodeResult(seed=seed)
        obs, info = env.reset(seed=seed)
        self.policy.reset()
        if self.actor is not None:
            self.actor.reset()
        human.start_episode(env, seed)
        warmed = self.counters.warmed_up
        human_drives = False
        correction_steps = 0
        d_values = []
        # This episode's expert pairs are held out for early stopping, or all trained on.
        held_out = is_validation_episode(
            self.counters.episodes, self.trainer.config.clone_validation_fraction
        )
        for step in range(self.horizon):
            state_n = self.norm.state(obs)
            predicted = False
            beta = predictor.beta  # the beta this step is judged with
            if not human_drives:
                if self.actor is None:
                    action_n, d = self._actor(state_n)
                else:  # D scores the action the wrapped policy executes (from its queue)
                    action = self.actor.act(obs)
                    action_n = self.norm.action(action)
                    d = self._score(state_n, action_n)
                if warmed:
                    with self._imagination(fresh=False) as policy_action:
                        ctx = PolicyContext(env, obs, step, self.horizon, policy_action)
                        predicted = predictor.step(d)
                        if predicted:
                            result.queries += 1
                            if human.answer_query(ctx):
                                result.true_positives += 1
                                human_drives = True
                            else:
                                result.false_positives += 1
                                predictor.false_positive()
                        elif human.takes_over(ctx):
                            result.false_negatives += 1
                            predictor.false_negative()
                            human_drives = True
            intervention = human_drives
            if intervention:
                action = np.asarray(human.act(obs), dtype=np.float32)
                action_n = self.norm.action(action)
                d = self._score(state_n, action_n)
                correction_steps += 1
            elif self.actor is None:
                action = np.clip(self.norm.unnormalize_action(action_n), -1.0, 1.0)
                action_n = self.norm.action(action)  # what ran, after clipping
            next_obs, reward, terminated, truncated, info = env.step(action)
            success = bool(info["is_success"])
            done = bool(terminated or truncated or (success and self.config.end_on_success))
            done = done or step == self.horizon - 1
            d_values.append(d)
            result.frames.append(
                Frame(
                    observation=obs,
                    action=action,
                    reward=float(reward),
                    done=done,
                    success=success,
                    intervention=intervention,
                    expert=intervention,
                    discriminator_score=d,
                    failure_predicted=predicted,
                    beta=beta,
                )
            )
            if intervention:
                self.expert_pairs.add(state_n, action_n, held_out)
            else:
                self.policy_pairs.add(state_n, action_n)
            obs = next_obs
            if intervention:
                with self._imagination(fresh=True) as policy_action:
                    ctx = PolicyContext(
                        env, obs, step + 1, self.horizon, policy_action, correction_steps
                    )
                    hand_back = human.hands_back(ctx)
                if hand_back:
                    human_drives = False
                    correction_steps = 0
                    predictor.reset()
                    if self.actor is not None:
                        self.actor.reset()  # its plan predates the correction
            if done:
                result.success = success
                break
        if result.success and not result.frames[-1].expert:
            # The last pair of a successful episode goes to D_E, whoever produced it.
            self.expert_pairs.add(*self.policy_pairs.pop_last(), held_out)
            result.frames[-1].expert = True
        if self.finetuner is not None:  # D_E as episodes, split where control changes hands
            self.finetuner.episodes.add_expert_runs(result.frames)
        result.correction_steps = sum(f.intervention for f in result.frames)
        result.mean_d = float(np.mean(d_values)) if d_values else float("nan")
        self._count(result)
        return result

    def _count(self, r: EpisodeResult) -> None:
        c = self.counters
        c.episodes += 1
        c.env_steps += len(r.frames)
        c.policy_pairs += sum(not f.expert for f in r.frames)
        c.expert_samples += sum(f.expert for f in r.frames)
        c.queries += r.queries
        c.true_positives += r.true_positives
        c.false_positives += r.false_positives
        c.false_negatives += r.false_negatives
        c.correction_steps += r.correction_steps
        c.successes += int(r.success)

    # -- learning after an episode -----------------------------------------------------------
    def learn(self) -> dict:
        """D and policy updates (T steps each), and the periodic full re-clone."""
        c, steps = self.counters, self.trainer.config.updates_per_episode or self.horizon
        info: dict = {}
        if c.policy_pairs >= self.config.warmup_policy_pairs:
            info.update(
                self.trainer.update_discriminator(self.expert_pairs, self.policy_pairs, steps)
            )
            c.discriminator_updates += 1
        if self.finetuner is None:
            info.update(self.trainer.update_policy(self.expert_pairs, steps))
        else:  # the wrapped policy's own loss
            policy_steps = self.finetuner.config.updates_per_episode
            info.update(self.finetuner.update(steps if policy_steps is None else policy_steps))
        if c.expert_samples - c.expert_at_last_clone >= self.config.reclone_every:
            if self.finetuner is None:
                info.update(self.trainer.clone(self.expert_pairs))
            else:
                info.update(self.finetuner.clone())
            c.expert_at_last_clone = c.expert_samples
            c.reclones += 1
        return info
