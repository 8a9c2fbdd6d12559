"""Push FIRE datasets and policies to the Hugging Face Hub, with cards that say what the flags mean.

Datasets go through LeRobot's own ``LeRobotDataset.push_to_hub`` (files, card, version tag); its
card template has ``dataset_description``, ``paper``, ``url`` and ``citation_bibtex`` slots, so
the FIRE text rides along as card arguments. A policy goes the way ``lerobot-train`` pushes one:
``PreTrainedPolicy.push_to_hub`` and ``push_to_hub`` on its pre- and post-processors; its card
(LeRobot's model card template has no free-text slot and assumes a real robot) is written with
huggingface_hub's ``ModelCard``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lerobot_fire.data.export import (
    EXPERT_KEY,
    INTERVENTION_KEY,
    LEROBOT_INDEX_KEYS,
    PROVENANCE_FILE,
    SEGMENT_KINDS,
    find_expert_segments,
)
from lerobot_fire.data.features import (
    ACTION_KEY,
    DONE_KEY,
    ENV_STATE_KEY,
    REWARD_KEY,
    STATE_KEY,
    SUCCESS_KEY,
)
from lerobot_fire.envs import FPS, TASK_NAMES, gym_id, task_spec

FIRE_PAPER = "https://arxiv.org/abs/2007.00245"
FIRE_BIBTEX = """@misc{ablett2020fire,
    title = {Fighting Failures with FIRE: Failure Identification to Reduce Expert Burden in Intervention-Based Learning},
    author = {Ablett, Trevor and Mari{\\'c}, Filip and Kelly, Jonathan},
    year = {2020},
    eprint = {2007.00245},
    archivePrefix = {arXiv},
    primaryClass = {cs.RO}
}"""

# What every per-frame feature of a session dataset means (the card's table).
FEATURE_DOCS = {
    INTERVENTION_KEY: "True: the human drove this step (a correction). LeRobot's DAgger "
    "convention. False: the policy acted, or the frame is an initial demonstration.",
    EXPERT_KEY: "True: the pair is in FIRE's expert set D_E, which the policy clones and D learns "
    "as its expert class: every demonstration frame, every correction frame, and the last pair of "
    "a successful episode whoever produced it (so that D scores success high). False: a policy "
    "step, D's non-expert class.",
    "discriminator_score": "D(s, a) in [0, 1] of the executed action, as scored online at that "
    "step (high: expert-like); -1 for the initial demonstrations (not scored).",
    "failure_predicted": "True: the failure predictor fired at this step (D < 0.5 for the last "
    "`beta` consecutive steps); the robot halted and asked the human whether it would fail.",
    "beta": "How many consecutive low-D steps this step was judged with. A false alarm raises it "
    "by delta_fp (1), a missed failure lowers it by delta_fn (3), never below 1.",
    REWARD_KEY: "The environment's reward for the step (sparse: 1.0 on steps where the task "
    "counts as solved, else 0).",
    DONE_KEY: "True on the last frame of an episode (success or the time limit T).",
    SUCCESS_KEY: "True when the task is solved after this step (`info['is_success']`: within the "
    "task's radius for 5 consecutive steps).",
}
EXPORTED_DOCS = {
    DONE_KEY: "True on the last frame of each episode: where control changed hands or the source "
    "episode ended.",
    INTERVENTION_KEY: "True: a correction frame (the human drove). False: a demonstration frame, "
    "or the policy's successful last pair closing a correction.",
}


def _task_name(meta) -> str | None:
    """The FIRE task whose instruction the dataset records, if any."""
    instructions = {str(t) for t in meta.tasks.index}
    for name in TASK_NAMES:
        if task_spec(name).instruction in instructions:
            return name
    return None


def _read_run_config(root: Path, run_dir: str | Path | None) -> dict | None:
    path = Path(run_dir) / "run_config.json" if run_dir else Path(root).parent / "run_config.json"
    return json.loads(path.read_text()) if path.is_file() else None


def check_repo_id(repo_id: str) -> None:
    """Fail early (before a long run) on an id that cannot be pushed."""
    if repo_id.count("/") != 1 or repo_id.startswith("local/"):
        raise ValueError(
            f"{repo_id!r} is not a Hub repo id; pass <hf_user_or_org>/<name> "
            "(the local/ prefix only names a dataset on disk)."
        )


def _columns(dataset, keys: list[str]) -> dict[str, np.ndarray]:
    """Per-frame scalar columns (shape (1,) features) in (episode, frame) order."""
    keys = [k for k in keys if k in dataset.meta.features]
    table = dataset.hf_dataset.select_columns([*keys, "episode_index", "frame_index"])
    table = table.with_format("numpy")[:]
    order = np.lexsort((table["frame_index"].reshape(-1), table["episode_index"].reshape(-1)))
    return {k: np.asarray(v)[order].reshape(len(order)) for k, v in table.items()}


def session_summary(dataset) -> dict:
    """Counts for the card: demonstrations, loop episodes, corrections, predictions, successes."""
    t = _columns(dataset, [EXPERT_KEY, INTERVENTION_KEY, "failure_predicted", SUCCESS_KEY])
    segments = find_expert_segments(t["episode_index"], t[EXPERT_KEY], t[INTERVENTION_KEY])
    demo_episodes = {s.source_episode for s in segments if s.kind == "demonstration"}
    episodes = np.unique(t["episode_index"])
    last = np.r_[t["episode_index"][1:] != t["episode_index"][:-1], True]
    loop_last = last & ~np.isin(t["episode_index"], list(demo_episodes))
    return {
        "episodes": int(len(episodes)),
        "frames": int(len(t["episode_index"])),
        "demonstration_episodes": len(demo_episodes),
        "demonstration_frames": int(np.isin(t["episode_index"], list(demo_episodes)).sum()),
        "loop_episodes": int(len(episodes) - len(demo_episodes)),
        "loop_successes": int((t[SUCCESS_KEY] & loop_last).sum()),
        "episodes_with_corrections": len(
            {s.source_episode for s in segments if s.kind == "correction"}
        ),
        "intervention_frames": int(t[INTERVENTION_KEY].sum()),
        "expert_frames": int(t[EXPERT_KEY].sum()),
        "failure_predictions": int(t["failure_predicted"].sum()) if "failure_predicted" in t else 0,
    }


def _task_lines(meta) -> list[str]:
    task = _task_name(meta)
    instruction = ", ".join(f'"{t}"' for t in meta.tasks.index)
    if task is None:
        return [f"- **Task:** {instruction}, {meta.fps} Hz."]
    spec = task_spec(task)
    return [
        f"- **Task:** `{task}` (Gymnasium id `{gym_id(task)}`, LeRobot "
        f"`--env.type=fire --env.task={task}`): {instruction}",
        f"- **Environment:** PyBullet simulation of a UR10 arm, end-effector velocity control at "
        f"{FPS} Hz, episodes of at most T = {spec.horizon} steps.",
    ]


def _feature_table(meta, docs: dict[str, str]) -> list[str]:
    lines = ["| feature | shape | meaning |", "| --- | --- | --- |"]
    for key, ft in meta.features.items():
        if key in LEROBOT_INDEX_KEYS:
            continue
        if key in docs:
            meaning = docs[key]
        elif key in (STATE_KEY, ENV_STATE_KEY, ACTION_KEY) or ft.get("names"):
            names = ft.get("names") or []
            kind = {STATE_KEY: "robot state", ENV_STATE_KEY: "object and goal state"}.get(
                key, "commanded action, in [-1, 1]" if key == ACTION_KEY else key
            )
            meaning = f"{kind}: {', '.join(f'`{n}`' for n in names)}" if names else kind
        else:
            meaning = ""
        lines.append(f"| `{key}` | {tuple(ft['shape'])} | {meaning} |")
    return lines


def _produced_lines(run: dict | None) -> list[str]:
    if run is None:
        return [
            "- Produced by `lerobot-fire-run` (its run_config.json was not found next to the dataset)."
        ]
    demos, human, budget = run.get("demos", {}), run.get("human", {}), run.get("budget", {})
    if demos.get("repo_id"):
        demo_text = f"taken from the dataset `{demos['repo_id']}`"
    else:
        noise = demos.get("expert", {}).get("noise")
        demo_text = f"recorded by the scripted expert (imperfection noise {noise})"
    if human.get("type") == "simulated":
        sim = human.get("simulated", {})
        human_text = (
            "a simulated human: the scripted expert corrects; a predicted failure is judged by "
            "look-ahead (save the simulator, roll the policy to the horizon, restore); it checks "
            f"for missed failures every {sim.get('notice_every')} autonomous steps"
        )
    else:
        human_text = f"a person at the PyBullet GUI (`--human.type={human.get('type')}`)"
    spent = ", ".join(f"{k}={v}" for k, v in budget.items() if v) or "none"
    return [
        f"- Produced by `lerobot-fire-run` (lerobot_fire, a LeRobot plugin), seed {run.get('seed')}, "
        f"budget {spent}.",
        f"- {demos.get('num_episodes')} initial demonstrations {demo_text}.",
        f"- The human in the loop: {human_text}.",
        f"- Loop settings: {json.dumps(run.get('loop', {}))}; policy: "
        f"{json.dumps(run.get('policy', {}))}.",
    ]


FIRE_PARAGRAPH = (
    "FIRE (Failure Identification to Reduce Expert burden; Ablett, Marić and Kelly, 2020) is "
    "robot-gated, intervention-based imitation learning. A policy cloned from demonstrations runs "
    "the task; a discriminator D(s, a) in [0, 1], trained to tell expert pairs from the policy's "
    "own, scores every step. When D stays below 0.5 for beta consecutive steps the robot halts and "
    "asks the human whether it will fail: yes, the human takes control and corrects (those steps "
    "are expert data); no, beta grows. If the human stops the policy unasked (a missed failure), "
    "beta shrinks. After each episode D and the policy are updated."
)


def session_card_kwargs(dataset, repo_id: str, run_config: dict | None = None) -> dict:
    """Arguments for ``LeRobotDataset.push_to_hub`` / ``create_lerobot_dataset_card``."""
    meta = dataset.meta
    s = session_summary(dataset)
    task = _task_name(meta) or "<task>"
    text = _card_text(
        meta,
        intro=(
            "A **FIRE session dataset**: every step of one run of FIRE's intervention loop, the initial "
            "demonstrations, the policy's own steps and the human's corrections, with per-frame flags "
            "saying who acted and what the failure predictor did."
        ),
        produced=[
            *_produced_lines(run_config),
            f"- {s['episodes']} episodes, {s['frames']} frames: {s['demonstration_episodes']} "
            f"demonstrations ({s['demonstration_frames']} frames), {s['loop_episodes']} loop episodes "
            f"({s['loop_successes']} successful), {s['episodes_with_corrections']} with a correction "
            f"({s['intervention_frames']} intervention frames), {s['failure_predictions']} failure "
            f"predictions, {s['expert_frames']} expert frames in all.",
        ],
        feature_docs=FEATURE_DOCS,
        training=[
            "The `fire` policy (lerobot_fire) reads the `expert` flag: behaviour cloning on the expert "
            "frames, its discriminator on expert against policy frames:",
            "",
            "```bash",
            "# with the lerobot_fire plugin installed (distribution lerobot_policy_fire):",
            f"lerobot-train --policy.type=fire --dataset.repo_id={repo_id} --policy.push_to_hub=false",
            "```",
            "",
            "Any other policy type would clone every frame, the policy's mistakes included. Export the "
            "expert part first (demonstrations and corrections, one episode per run of expert frames):",
            "",
            "```bash",
            f"lerobot-fire-export --dataset.repo_id={repo_id} --output.repo_id=<hf_user>/<name> "
            "--output.root=outputs/expert",
            "lerobot-train --policy.type=act --dataset.repo_id=<hf_user>/<name> "
            "--dataset.root=outputs/expert --policy.push_to_hub=false",
            f"lerobot-eval --policy.path=outputs/train/.../pretrained_model --env.type=fire "
            f"--env.task={task} --eval.n_episodes=100",
            "```",
        ],
    )
    return _card_kwargs(text, ["fire", "intervention", "imitation-learning", "pybullet", task])


def exported_card_kwargs(dataset, repo_id: str) -> dict:
    """Card arguments for a dataset written by ``lerobot-fire-export``."""
    meta = dataset.meta
    path = Path(dataset.root) / PROVENANCE_FILE
    provenance = json.loads(path.read_text()) if path.is_file() else {}
    kinds = [e["kind"] for e in provenance.get("episodes", [])]
    counts = {k: kinds.count(k) for k in SEGMENT_KINDS}
    task = _task_name(meta) or "<task>"
    docs = {**FEATURE_DOCS, **EXPORTED_DOCS}
    text = _card_text(
        meta,
        intro=(
            "The **expert part of a FIRE session**: the initial demonstrations and the human's "
            "corrections from one run of FIRE's intervention loop, as a plain LeRobotDataset that any "
            "LeRobot policy type trains on. The policy's own steps are left out."
        ),
        produced=[
            f"- `lerobot-fire-export` from the session dataset `{provenance.get('source_repo_id')}`: "
            "each maximal run of consecutive expert frames of a source episode is one episode here, so "
            "an episode ends where control changed hands.",
            f"- {meta.total_episodes} episodes, {meta.total_frames} frames: "
            f"{counts['demonstration']} demonstrations, {counts['correction']} corrections, "
            f"{counts['success_pair']} success pairs; min_episode_length "
            f"{provenance.get('min_episode_length')}; dropped: {provenance.get('dropped')}.",
            "- A correction episode starts where the human took over (the predictor fired and the "
            "human said it would fail, or the human stopped the policy) and ends at hand-back or at "
            "the end of the episode. When the policy solved the task on the step right after "
            "hand-back, that final pair (expert in FIRE) closes the correction.",
            "- Left out by default: the isolated last pair of a successful policy episode (FIRE adds it "
            "to its expert set so D scores success high; it is the policy's own action, one frame).",
            f"- `{PROVENANCE_FILE}` maps every episode to its source episode and frames.",
        ],
        feature_docs=docs,
        training=[
            "```bash",
            f"lerobot-train --policy.type=act --dataset.repo_id={repo_id} --policy.push_to_hub=false",
            f"lerobot-eval --policy.path=outputs/train/.../pretrained_model --env.type=fire "
            f"--env.task={task} --eval.n_episodes=100  # needs the lerobot_fire plugin",
            "```",
        ],
    )
    return _card_kwargs(text, ["fire", "imitation-learning", "pybullet", task])


def _card_text(
    meta, intro: str, produced: list[str], feature_docs: dict, training: list[str]
) -> list[str]:
    """A dataset card's sections, the same for session and exported datasets."""
    return [
        intro,
        "",
        FIRE_PARAGRAPH,
        "",
        *_task_lines(meta),
        "",
        "### How it was produced",
        "",
        *produced,
        "",
        "### Per-frame features",
        "",
        *_feature_table(meta, feature_docs),
        "",
        "### Training on it",
        "",
        *training,
    ]


def _card_kwargs(text: list[str], tags: list[str]) -> dict:
    return {
        "tags": [t for t in tags if t and t != "<task>"],
        "license": "apache-2.0",
        "dataset_description": "\n".join(text),
        "paper": f"[Fighting Failures with FIRE]({FIRE_PAPER})",
        "citation_bibtex": FIRE_BIBTEX,
    }


def dataset_card(root: str | Path, repo_id: str, exported: bool = False, run_dir=None):
    """The card ``push_*_dataset`` would upload, without pushing (to look at or save)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.utils import create_lerobot_dataset_card

    dataset = LeRobotDataset(repo_id, root=root)
    kwargs = _kwargs_for(dataset, repo_id, exported, run_dir)
    return create_lerobot_dataset_card(dataset_info=dataset.meta.info, repo_id=repo_id, **kwargs)


def _kwargs_for(dataset, repo_id: str, exported: bool, run_dir) -> dict:
    if exported:
        return exported_card_kwargs(dataset, repo_id)
    return session_card_kwargs(dataset, repo_id, _read_run_config(dataset.root, run_dir))


def _push_dataset(
    root, repo_id: str, private: bool, exported: bool, run_dir, branch, upload_large_folder
) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    check_repo_id(repo_id)
    if not (Path(root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobotDataset at {root} (no meta/info.json).")
    dataset = LeRobotDataset(repo_id, root=root)
    if not exported and EXPERT_KEY not in dataset.meta.features:
        raise ValueError(f"{root} is not a FIRE session dataset (no {EXPERT_KEY!r} feature).")
    dataset.push_to_hub(
        branch=branch,
        private=private,
        upload_large_folder=upload_large_folder,
        **_kwargs_for(dataset, repo_id, exported, run_dir),
    )


def push_session_dataset(
    root: str | Path,
    repo_id: str,
    private: bool = False,
    *,
    run_dir: str | Path | None = None,
    branch: str | None = None,
    upload_large_folder: bool = False,
) -> None:
    """Upload a ``lerobot-fire-run`` session dataset with the FIRE card.

    ``run_dir`` holds ``run_config.json`` (default: the dataset root's parent, where
    ``lerobot-fire-run`` puts it); the card's "how it was produced" comes from it.
    """
    _push_dataset(root, repo_id, private, False, run_dir, branch, upload_large_folder)


def push_exported_dataset(
    root: str | Path,
    repo_id: str,
    private: bool = False,
    *,
    branch: str | None = None,
    upload_large_folder: bool = False,
) -> None:
    """Upload a ``lerobot-fire-export`` dataset with its card."""
    _push_dataset(root, repo_id, private, True, None, branch, upload_large_folder)


def policy_card(policy, repo_id: str, dataset_repo_id: str | None, task: str | None):
    """A model card for a ``fire`` policy: what it is, its discriminator and beta, how to run it."""
    from huggingface_hub import ModelCard, ModelCardData

    cfg = policy.config
    task = task or "<task>"
    inputs = ", ".join(f"`{k}` {tuple(f.shape)}" for k, f in cfg.input_features.items())
    outputs = ", ".join(f"`{k}` {tuple(f.shape)}" for k, f in cfg.output_features.items())
    data = ModelCardData(
        license=cfg.license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted({"robotics", "lerobot", "fire", *(cfg.tags or [])}),
        model_name="fire",
        datasets=[dataset_repo_id] if dataset_repo_id else None,
    )
    beta = getattr(getattr(policy, "failure_predictor", None), "beta", cfg.beta)
    trained_on = (
        f"[{dataset_repo_id}](https://huggingface.co/datasets/{dataset_repo_id})"
        if dataset_repo_id
        else "its FIRE session dataset"
    )
    text = "\n".join(
        [
            "---",
            data.to_yaml(),
            "---",
            "",
            "# FIRE policy (`--policy.type=fire`)",
            "",
            FIRE_PARAGRAPH,
            "",
            f"Final policy of a `lerobot-fire-run` on `{task}`, trained in the loop on {trained_on}.",
            "",
            "- **Actor:** MLP "
            f"{'-'.join(map(str, cfg.actor_hidden_dims))} ({cfg.actor_activation}), tanh output "
            "in LeRobot's normalized action space; behaviour cloning on the expert frames.",
            "- **Discriminator D(s, a):** MLP "
            f"{'-'.join(map(str, cfg.discriminator_hidden_dims))} ({cfg.discriminator_activation}), "
            "sigmoid output, binary cross-entropy expert vs policy pairs plus a gradient penalty "
            f"({cfg.gradient_penalty_coef}). It ships in `model.safetensors` with the actor.",
            f"- **Failure predictor:** D < {cfg.threshold} for beta consecutive steps; beta adapted "
            f"in the run to **{beta}** (started at {cfg.beta}; +{cfg.delta_fp} per false alarm, "
            f"-{cfg.delta_fn} per missed failure), stored in the checkpoint.",
            f"- **Inputs:** {inputs}. **Outputs:** {outputs}.",
            "- Pre/post-processors (normalization statistics of the run) are in "
            "`policy_preprocessor.json` / `policy_postprocessor.json`.",
            "",
            "## Use",
            "",
            "```bash",
            "# with the lerobot_fire plugin installed (distribution lerobot_policy_fire):",
            f"lerobot-eval --policy.path={repo_id} --env.type=fire --env.task={task} "
            "--eval.n_episodes=100 --eval.batch_size=10 --policy.device=cpu",
            "```",
            "",
            "```python",
            "from lerobot_fire.policies.fire.modeling_fire import FirePolicy",
            f'policy = FirePolicy.from_pretrained("{repo_id}")',
            "score = policy.score_pairs(batch)  # D(s, a) for normalized observation/action batches",
            "```",
            "",
            "## Citation",
            "",
            "```bibtex",
            FIRE_BIBTEX,
            "```",
            "",
        ]
    )
    return ModelCard(text)


def push_policy(
    pretrained_dir: str | Path,
    repo_id: str,
    private: bool = False,
    *,
    dataset_repo_id: str | None = None,
    task: str | None = None,
) -> None:
    """Upload a FIRE checkpoint folder (``checkpoints/last/pretrained_model``) as lerobot-train does.

    Policy (actor + discriminator + beta) with ``PreTrainedPolicy.push_to_hub``, the two processor
    pipelines with their ``push_to_hub``, then the model card. ``task`` defaults to the run's
    (``run_config.json`` three levels up).
    """

    from lerobot_fire.policies.fire.modeling_fire import FirePolicy

    check_repo_id(repo_id)
    pretrained_dir = Path(pretrained_dir)
    if not (pretrained_dir / "config.json").is_file():
        raise FileNotFoundError(
            f"no policy at {pretrained_dir} (no config.json); pass a run's "
            "checkpoints/last/pretrained_model folder."
        )
    if task is None and len(pretrained_dir.parents) > 2:
        run = _read_run_config(pretrained_dir, pretrained_dir.parents[2])
        task = (run or {}).get("env", {}).get("task")
    policy = FirePolicy.from_pretrained(pretrained_dir)
    _push_with_processors(policy, pretrained_dir, repo_id, private)
    policy_card(policy, repo_id, dataset_repo_id, task).push_to_hub(repo_id, repo_type="model")


def _push_with_processors(policy, pretrained_dir: Path, repo_id: str, private: bool) -> None:
    """The policy and its saved pre/post-processors to one repo, as ``lerobot-train`` pushes them."""
    from lerobot.processor import PolicyProcessorPipeline

    policy.config.repo_id = repo_id
    policy.push_to_hub(repo_id, private=private)
    for name in ("policy_preprocessor", "policy_postprocessor"):
        pipeline = PolicyProcessorPipeline.from_pretrained(
            pretrained_dir, config_filename=f"{name}.json"
        )
        pipeline.push_to_hub(repo_id, private=private)


def push_wrapped_policy(
    run_checkpoint: str | Path, repo_id: str, private: bool = False, **card_kwargs
) -> None:
    """Upload a ``--policy.path`` run's checkpoint: the wrapped policy and, beside it, FIRE's D.

    ``run_checkpoint`` is ``checkpoints/<name>`` of the run. The policy (any LeRobot type, with
    its processors) goes to ``repo_id`` as ``lerobot-train`` pushes it; the discriminator and
    its adapted beta (a ``fire`` policy) to ``<repo_id>-discriminator`` with the FIRE card.
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    check_repo_id(repo_id)
    run_checkpoint = Path(run_checkpoint)
    actor_dir, d_dir = run_checkpoint / "pretrained_model", run_checkpoint / "discriminator"
    if not (actor_dir / "config.json").is_file() or not (d_dir / "config.json").is_file():
        raise FileNotFoundError(
            f"{run_checkpoint} has no pretrained_model/ and discriminator/ folders; pass a "
            "checkpoint of a lerobot-fire-run --policy.path run (checkpoints/last)."
        )
    config = PreTrainedConfig.from_pretrained(actor_dir)
    policy = get_policy_class(config.type).from_pretrained(actor_dir)
    _push_with_processors(policy, actor_dir, repo_id, private)
    push_policy(d_dir, f"{repo_id}-discriminator", private=private, **card_kwargs)
