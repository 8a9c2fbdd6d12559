"""``lerobot-fire-eval``: failure prediction (ROC, AUC, mean D) of a FIRE run's snapshots.

For each snapshot of ``--run_dir`` at ``--fractions`` of its budget (default 20, 50 and 70 %;
1.0 is the final policy, ``checkpoints/last``):
the policy and D of that checkpoint run ``--episodes`` (default 200) seeded episodes to the
end without intervention; an ensemble of ``--ensemble_members`` (default 10) BC actors is
trained on the run's expert pairs *as of that snapshot* (demonstrations + corrections +
last pairs: the first ``demo_samples + expert_samples`` pairs of the run's append-only D_E)
and its doubt is recorded alongside (only at ``--roc_fractions``, default all). Per-episode ROC curves and AUCs for FIRE over beta,
ensemble doubt over its threshold and FIRE OR ensemble (see ``lerobot_fire.evaluation.roc``),
and mean D per time step for successful and failed episodes.

With ``--bc=true`` it also trains BC on equal data (``lerobot_fire.baselines.bc_equal_data``)
for every snapshot's number of expert samples and plots held-out success against expert
samples for FIRE's snapshots (their ROC episodes are exactly such an evaluation) and BC.

Writes to ``--output_dir`` (default ``<run_dir>/eval``)::

    roc.json  roc.png                    all snapshots' ROC results, one panel each
    mean_d.json  mean_d.png              mean D per step, snapshot nearest 70 %
    snapshots/<NNNNNN>/traces.json       the per-step D / doubt of every episode
    snapshots/<NNNNNN>/result.json       that snapshot's evaluation
    snapshots/<NNNNNN>/ensemble/         the trained ensemble (reused when re-run)
    success_vs_env_steps.png             held-out success of every snapshot (curve in summary.json)
    bc/<NNNNNN>/result.json  success_vs_expert_samples.{json,png}   (with --bc=true;
    bc/demos/                            BC on the run's initial demonstrations alone)

Re-running skips snapshots whose result.json exists with the same episodes and ensemble
size (``--overwrite=true`` redoes them; a saved ensemble is reused unless overwriting).

Example::

    lerobot-fire-eval --run_dir=outputs/fire_pushing_xy_seed0
    lerobot-fire-eval --run_dir=outputs/fire_pushing_xy_seed0 --episodes=50 --bc=true
"""

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import gymnasium as gym
import numpy as np
import torch

from lerobot_fire.baselines.bc_equal_data import bc_on_equal_data, run_expert_config
from lerobot_fire.baselines.ensemble import BCEnsemble, train_ensemble
from lerobot_fire.cli.common import write_json
from lerobot_fire.envs import gym_id
from lerobot_fire.evaluation.aggregate import save_success_plot
from lerobot_fire.evaluation.roc import (
    evaluate_traces,
    plot_mean_d,
    plot_roc,
    rollout_traces,
    save_traces,
)
from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.session import PolicyArgs
from lerobot_fire.loop.trainer import TrainerConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy
from lerobot_fire.seeds import ROC, episode_seeds


@dataclass
class EvalConfig:
    run_dir: str = ""
    output_dir: str | None = None  # default <run_dir>/eval
    fractions: list[float] = field(default_factory=lambda: [0.2, 0.5, 0.7])  # 1.0: the last
    # Snapshots that get the doubt ensemble and a ROC panel; default: all of --fractions.
    roc_fractions: list[float] | None = None
    episodes: int = 200
    ensemble: bool = True  # train the doubt ensemble per ROC snapshot (ensemble and OR curves)
    ensemble_members: int = 10
    ensemble_bootstrap: bool = False  # default: same data, different initialisations (paper)
    ensemble_trainer: TrainerConfig = field(default_factory=TrainerConfig)
    mean_d_fraction: float = (
        0.7  # the snapshot for the mean-D plot (FIRE.md: about 70 percent of the run)
    )
    bc: bool = False  # also BC on equal data at each snapshot's expert samples
    bc_eval_episodes: int | None = None  # default: --episodes
    bc_trainer: TrainerConfig = field(default_factory=TrainerConfig)
    torch_threads: int = 1
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        # --run_dir is checked in evaluate_run, so that --help works without one.
        if self.run_dir and self.output_dir is None:
            self.output_dir = str(Path(self.run_dir) / "eval")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {self.episodes}.")
        if self.ensemble and self.ensemble_members < 2:
            raise ValueError("--ensemble_members must be >= 2 (doubt is a variance).")
        if any(not 0.0 < f <= 1.0 for f in self.fractions):
            raise ValueError(f"--fractions must be in (0, 1], got {self.fractions}.")
        if self.roc_fractions is None:
            self.roc_fractions = list(self.fractions)
        missing = [
            f for f in self.roc_fractions if not any(abs(f - g) < 1e-9 for g in self.fractions)
        ]
        if missing:
            raise ValueError(
                f"--roc_fractions {missing} are not in --fractions {self.fractions}; add them there."
            )


def find_snapshots(run_dir: Path, fractions: list[float]) -> list[dict]:
    """For each fraction, the checkpoint saved for it (else the nearest by budget fraction)."""
    metas = []
    for path in sorted((run_dir / "checkpoints").glob("*/checkpoint.json")):
        meta = json.loads(path.read_text())
        meta["name"] = path.parent.name
        meta["path"] = str(path.parent / "pretrained_model")
        metas.append(meta)
    summary_path = run_dir / "summary.json"
    last = run_dir / "checkpoints" / "last" / "pretrained_model"
    if summary_path.exists() and last.exists():
        # The final policy: the run's end, fraction 1.0.
        s = json.loads(summary_path.read_text())
        metas.append(
            {
                "name": "last",
                "path": str(last),
                "episode": s["episodes"],
                "env_steps": s["env_steps"],
                "expert_samples": s["expert_samples"],
                "budget_fraction": 1.0,
                "fractions": [1.0],
            }
        )
    if not metas:
        raise FileNotFoundError(
            f"{run_dir}/checkpoints holds no checkpoint.json; is it a lerobot-fire-run directory "
            "with checkpoint_fractions set, and has the run reached the first one?"
        )
    out = []
    for f in fractions:
        exact = [m for m in metas if any(abs(x - f) < 1e-9 for x in m.get("fractions", []))]
        best = exact[0] if exact else min(metas, key=lambda m: abs(m["budget_fraction"] - f))
        out.append({**best, "fraction": f, "label": f"{round(100 * f)}%"})
    return out


def load_run_state(run_dir: Path) -> tuple[dict, dict, PairBuffer | None]:
    """The run config, its normalization stats, and its D_E (None without a saved state)."""
    cfg = json.loads((run_dir / "run_config.json").read_text())
    stats_raw = json.loads((run_dir / "state" / "stats.json").read_text())
    stats = {k: {s: np.asarray(v) for s, v in d.items()} for k, d in stats_raw.items()}
    state_path = run_dir / "state" / "loop_state.pt"
    expert = None
    if state_path.exists():
        state = torch.load(state_path, weights_only=False)
        pairs = state["expert_pairs"]
        state_dim, action_dim = np.shape(pairs["states"])[1], np.shape(pairs["actions"])[1]
        expert = PairBuffer(state_dim, action_dim, capacity=max(1, len(pairs["states"])))
        expert.load_state_dict(pairs)
        cfg["_demo_samples"] = int(state["counters"]["demo_samples"])
    return cfg, stats, expert


def expert_prefix(expert: PairBuffer, n: int) -> PairBuffer:
    """The first ``n`` pairs of D_E: D_E as it was when it had ``n`` pairs (it only grows)."""
    if n > len(expert):
        raise ValueError(
            f"the snapshot had {n} expert pairs but the run's saved D_E has only {len(expert)}."
        )
    return expert.subset(n)


def warmed_up_by_episode(run_dir: Path) -> dict[int, bool]:
    """Whether D had been trained by the end of each episode (from metrics.jsonl)."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return {}
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {int(r["episode"]): bool(r.get("warmed_up")) for r in rows}


def evaluate_run(cfg: EvalConfig) -> dict:
    if not cfg.run_dir or not (Path(cfg.run_dir) / "run_config.json").exists():
        raise FileNotFoundError(
            f"--run_dir={cfg.run_dir!r} is not a lerobot-fire-run output directory "
            "(no run_config.json); pass the directory a FIRE run wrote."
        )
    torch.set_num_threads(cfg.torch_threads)
    run_dir = Path(cfg.run_dir)
    out = Path(cfg.output_dir) if cfg.output_dir else run_dir / "eval"
    run_cfg, stats, expert = load_run_state(run_dir)
    task, seed = run_cfg["env"]["task"], int(run_cfg["seed"])
    demo_samples = run_cfg.get("_demo_samples", 0)
    if cfg.ensemble and expert is None:
        raise FileNotFoundError(
            f"{run_dir}/state/loop_state.pt is missing: the ensemble needs the run's expert pairs "
            "(or pass --ensemble=false)."
        )
    snapshots = find_snapshots(run_dir, cfg.fractions)
    warmed = warmed_up_by_episode(run_dir)
    seeds = episode_seeds(ROC, seed, cfg.episodes)
    env = gym.make(gym_id(task))
    results: dict[str, dict] = {}
    timings: dict[str, float] = {}
    try:
        for snap in snapshots:
            snap_dir = out / "snapshots" / snap["name"]
            result_path = snap_dir / "result.json"
            if result_path.exists() and not cfg.overwrite:
                done = json.loads(result_path.read_text())
                with_roc = any(abs(snap["fraction"] - f) < 1e-9 for f in cfg.roc_fractions)
                members = cfg.ensemble_members if cfg.ensemble and with_roc else None
                if (
                    done.get("seeds") == [seeds[0], seeds[-1]]
                    and done.get("ensemble_members") == members
                ):
                    results[snap["label"]] = done
                    continue
            started = time.perf_counter()
            policy = FirePolicy.from_pretrained(snap["path"])
            policy.eval()
            norm = Normalization(policy.config, stats)
            n_expert = demo_samples + int(snap["expert_samples"])
            ensemble, ensemble_info = None, None
            with_roc = any(abs(snap["fraction"] - f) < 1e-9 for f in cfg.roc_fractions)
            if cfg.ensemble and with_roc:
                ens_dir = snap_dir / "ensemble"
                saved = ens_dir / "ensemble.json"
                reuse = saved.exists() and not cfg.overwrite
                if reuse:
                    meta = json.loads(saved.read_text())
                    reuse = (
                        meta.get("members") == cfg.ensemble_members
                        and meta.get("expert_pairs") == n_expert
                    )
                if reuse:
                    ensemble = BCEnsemble.load(ens_dir)
                else:
                    ensemble, ensemble_info = train_ensemble(
                        policy.config,
                        expert_prefix(expert, n_expert),
                        members=cfg.ensemble_members,
                        seed=seed,
                        trainer_config=cfg.ensemble_trainer,
                        bootstrap=cfg.ensemble_bootstrap,
                    )
                    ensemble.save(ens_dir)
            traces = rollout_traces(
                env,
                policy,
                norm,
                seeds,
                ensemble,
                progress=cfg.progress,
                desc=f"ROC {snap['label']} ({snap['name']})",
            )
            snap_dir.mkdir(parents=True, exist_ok=True)
            save_traces(traces, snap_dir / "traces.json")
            result = evaluate_traces(
                traces, policy.failure_predictor.threshold, policy.failure_predictor.beta
            )
            result["snapshot"] = {
                k: snap[k]
                for k in ("name", "fraction", "budget_fraction", "episode", "env_steps")
                if k in snap
            }
            result["snapshot"]["expert_samples"] = n_expert  # demos included
            # Before warm-up D has never been trained, and its ROC means nothing.
            result["snapshot"]["warmed_up"] = warmed.get(snap.get("episode"))
            result["seeds"] = [seeds[0], seeds[-1]]
            result["ensemble_members"] = len(ensemble) if ensemble is not None else None
            result["roc_snapshot"] = with_roc
            if ensemble_info is not None:
                result["ensemble_training"] = ensemble_info
            result["wall_s"] = round(time.perf_counter() - started, 1)
            write_json(result_path, result)
            results[snap["label"]] = result
            timings[snap["label"]] = result["wall_s"]
    finally:
        env.close()

    write_json(out / "roc.json", {"task": task, "run_dir": str(run_dir), "snapshots": results})
    roc_results = {k: r for k, r in results.items() if r.get("roc_snapshot", True)}
    plot_roc(roc_results, out / "roc.png", title=f"{task}: per-episode failure prediction")
    label = min(
        results, key=lambda k: abs(results[k]["snapshot"]["fraction"] - cfg.mean_d_fraction)
    )
    write_json(
        out / "mean_d.json",
        {"snapshot": results[label]["snapshot"], **results[label]["mean_d"]},
    )
    plot_mean_d(
        results[label],
        out / "mean_d.png",
        title=f"{task}, snapshot {label}",
        threshold=results[label]["threshold"],
    )
    summary = {
        "task": task,
        "output_dir": str(out),
        "auc": {
            k: {
                "fire": r["fire"]["auc"],
                "ensemble": r.get("ensemble", {}).get("auc"),
                "or_envelope": r.get("or", {}).get("envelope", {}).get("auc"),
                "or_fixed_beta": r.get("or", {}).get("fixed_beta", {}).get("auc"),
            }
            for k, r in results.items()
        },
        "success_rate": {k: r["success_rate"] for k, r in results.items()},
        "curve": [
            {
                "snapshot": k,
                "fraction": r["snapshot"]["fraction"],
                "env_steps": r["snapshot"].get("env_steps"),
                "expert_samples": r["snapshot"]["expert_samples"],
                "success_rate": r["success_rate"],
                "episodes": r["episodes"],
            }
            for k, r in results.items()
        ],
        "demo_samples": demo_samples,
        "roc_snapshots": list(roc_results),
        "wall_s": timings,
    }
    if cfg.bc:
        summary["bc"] = bc_at_snapshots(cfg, run_dir, run_cfg, task, seed, results, demo_samples)
    plot_success_vs_env_steps(summary, out / "success_vs_env_steps.png", task)
    write_json(out / "summary.json", summary)
    return summary


def bc_at_snapshots(
    cfg: EvalConfig,
    run_dir: Path,
    run_cfg: dict,
    task: str,
    seed: int,
    results: dict,
    demo_samples: int = 0,
) -> list[dict]:
    """BC on equal data at each snapshot's expert samples, and the success-vs-samples plot.

    A first row, ``"demos"``, is BC on the initial demonstrations alone (the same episodes the
    run started from): the paper's plain BC baseline, which uses no env steps.
    """
    out = Path(cfg.output_dir) if cfg.output_dir else run_dir / "eval"
    expert_cfg = run_expert_config(run_dir)
    policy_raw = dict(run_cfg.get("policy", {}))
    policy_args = PolicyArgs(**policy_raw) if policy_raw else PolicyArgs()
    episodes = cfg.bc_eval_episodes or cfg.episodes
    rows = []
    targets = [("demos", None, demo_samples, "demos")] if demo_samples > 0 else []
    targets += [
        (label, r, int(r["snapshot"]["expert_samples"]), r["snapshot"]["name"])
        for label, r in results.items()
    ]
    for label, r, n, name in targets:
        bc_dir = out / "bc" / name
        path = bc_dir / "result.json"
        if path.exists() and not cfg.overwrite:
            bc = json.loads(path.read_text())
        else:
            started = time.perf_counter()
            bc = bc_on_equal_data(
                task,
                n,
                seed=seed,
                expert_config=expert_cfg,
                policy_args=policy_args,
                trainer_config=cfg.bc_trainer,
                eval_episodes=episodes,
                output_dir=bc_dir,
                progress=cfg.progress,
            )
            bc.pop("policy"), bc.pop("stats")
            bc["wall_s"] = round(time.perf_counter() - started, 1)
            write_json(path, bc)
        rows.append(
            {
                "snapshot": label,
                "expert_samples": n,
                "fire_success_rate": r["success_rate"] if r else None,
                "fire_episodes": r["episodes"] if r else None,
                "bc_success_rate": bc["eval"]["success_rate"],
                "bc_episodes": bc["eval"]["episodes"],
                "bc_accounting": {k: v for k, v in bc["accounting"].items() if k != "seeds"},
            }
        )
    write_json(out / "success_vs_expert_samples.json", rows)
    plot_success_vs_samples(rows, out / "success_vs_expert_samples.png", task)
    return rows


def plot_success_vs_samples(rows: list[dict], path: Path, task: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(rows, key=lambda r: r["expert_samples"])
    x = [r["expert_samples"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    fire = [r for r in rows if r["fire_success_rate"] is not None]
    ax.plot(
        [r["expert_samples"] for r in fire],
        [r["fire_success_rate"] for r in fire],
        "o-",
        label="FIRE snapshot",
    )
    ax.plot(x, [r["bc_success_rate"] for r in rows], "s--", label="BC, equal demo data")
    for r in fire:
        ax.annotate(r["snapshot"], (r["expert_samples"], r["fire_success_rate"]), fontsize=7)
    return save_success_plot(fig, ax, Path(path), "expert (s, a) samples, demos included", task)


def plot_success_vs_env_steps(summary: dict, path: Path, task: str) -> Path:
    """FIRE's snapshots against env steps, with BC on the initial demos as a level line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = sorted(summary["curve"], key=lambda r: r["env_steps"] or 0)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(
        [r["env_steps"] for r in curve],
        [r["success_rate"] for r in curve],
        "o-",
        label="FIRE snapshot",
    )
    demos = [r for r in summary.get("bc", []) if r["snapshot"] == "demos"]
    if demos:
        ax.axhline(demos[0]["bc_success_rate"], ls="--", color="C1", label="BC, initial demos")
    return save_success_plot(fig, ax, Path(path), "env steps", task)


@draccus.wrap()
def eval_cli(cfg: EvalConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    summary = evaluate_run(cfg)
    print(json.dumps(summary, indent=2, default=str))


def main() -> None:
    eval_cli()


if __name__ == "__main__":
    main()
