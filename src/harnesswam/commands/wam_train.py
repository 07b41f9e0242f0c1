"""CLI commands of the learned WAM: `train-wam` (behaviour cloning from a LeRobot v3 dataset) and `eval-wam`
(its success in the simulator on seeds disjoint from its training data).

`eval-wam` on a skill-conditioned checkpoint measures each skill of each task's reference decomposition from the
state the scripted executor reaches when it runs the plan up to that skill: a fresh episode per skill, the
reference prefix replayed (a skill whose prefix the executor itself fails is counted as skipped), then the policy
runs on that skill's canonical prompt for at most --max-skill-steps steps. A skill succeeds when its node's effect
holds in the simulator's symbolic state: pick `holding(x)`, place `in/on(x, y)` (x located in y), open / close the
drawer open / closed; press has no effect literal in the plans, so a press succeeds when the button's press count
rises (what the counting tasks' stage predicates count). On a task-conditioned checkpoint it runs the whole task on
the global instruction up to the task's step budget and reports SR_task / SR_sub from the judge's stage predicates.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import typer

from harnesswam.commands._output import print_json
from harnesswam.errors import UserError
from harnesswam.wam.learned.conditioning import Conditioning

DEFAULT_SKILL_STEPS = 400  # the reference rollouts' per-skill cap (`envs.tabletop.rollout.DEFAULT_SKILL_STEPS`)


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command("train-wam", help="Train the learned WAM by behaviour cloning on a LeRobot v3 dataset.")(train_wam_cmd)
    app.command("eval-wam", help="Per-skill (or whole-task) success of a learned-WAM checkpoint in the simulator.")(
        eval_wam_cmd
    )


def train_wam_cmd(
    data: Path = typer.Option(..., "--data", help="LeRobot v3 dataset directory with subtask annotations."),
    conditioning: Conditioning = typer.Option(
        ..., "--conditioning", help="skill: segments + canonical prompts; task: whole episodes + the instruction."
    ),
    out: Path = typer.Option(..., "--out", help="Checkpoint file to write (best validation L1)."),
    epochs: int = typer.Option(10, "--epochs", help="Training epochs."),
    steps_per_epoch: int | None = typer.Option(None, "--steps-per-epoch", help="Steps per epoch (default: one pass)."),
    lr: float = typer.Option(3e-4, "--lr", help="AdamW peak learning rate."),
    batch_size: int = typer.Option(32, "--batch-size", help="Samples per step."),
    context: int = typer.Option(4, "--context", help="L: observations the policy sees (its memory)."),
    horizon: int = typer.Option(16, "--horizon", help="H: actions per predicted chunk."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the episode split, initialisation and sampling."),
    threads: int = typer.Option(2, "--threads", help="torch CPU threads."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Reuse decoded frames across runs here."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run saved beside --out."),
    force: bool = typer.Option(False, "--force", help="Replace an existing checkpoint (and saved run) at --out."),
) -> None:
    """Train the policy and print a JSON summary (checkpoint, best epoch, validation L1, sizes)."""
    from harnesswam.envs.tabletop.scene import JOINT_LIMITS
    from harnesswam.wam.learned.train import WAMTrainConfig, check_config, train_wam, with_model

    config = WAMTrainConfig(
        conditioning=conditioning,
        epochs=epochs,
        steps_per_epoch=steps_per_epoch,
        lr=lr,
        batch_size=batch_size,
        seed=seed,
        threads=threads,
    )
    config = with_model(config, context=context, horizon=horizon, joint_limits=tuple(JOINT_LIMITS))
    check_config(config)
    if not data.is_dir():
        raise UserError(f"--data {data} is not a dataset directory")
    result = train_wam(data, out, config, resume=resume, force=force, cache_dir=cache_dir)
    print_json(
        {
            "checkpoint": str(result.checkpoint),
            "conditioning": conditioning.value,
            "best_epoch": result.best_epoch,
            "val_l1": result.val_l1,
            "parameters": result.parameters,
            "megabytes": round(result.checkpoint.stat().st_size / 1e6, 2),
            "samples": result.samples,
            "seconds": round(result.seconds, 1),
        }
    )


def parse_seeds(text: str) -> list[int]:
    """'10000-10004,10010' -> [10000, ..., 10004, 10010]; a one-line UserError for anything else."""
    seeds: list[int] = []
    for item in (p.strip() for p in text.split(",")):
        lo, sep, hi = item.partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise UserError(f"--seeds: {item!r} is not a seed or a range a-b of non-negative integers") from None
        if a < 0 or b < a:
            raise UserError(f"--seeds: {item!r} is not a non-negative seed or an increasing range a-b")
        seeds.extend(range(a, b + 1))
    return sorted(set(seeds))


def eval_wam_cmd(
    ckpt: Path = typer.Option(..., "--ckpt", help="Checkpoint written by train-wam."),
    tasks: str = typer.Option(..., "--tasks", help="Comma-separated task ids."),
    seeds: str = typer.Option(..., "--seeds", help="Seeds: comma-separated, ranges a-b allowed (e.g. 10000-10019)."),
    max_skill_steps: int = typer.Option(DEFAULT_SKILL_STEPS, "--max-skill-steps", help="Control steps per skill."),
    max_task_steps: int | None = typer.Option(
        None, "--max-task-steps", help="Task checkpoints: stop a whole-task run here (default: the task's budget)."
    ),
    threads: int = typer.Option(2, "--threads", help="torch CPU threads."),
    as_json: bool = typer.Option(False, "--json", help="Print the full JSON report (default: a short table)."),
) -> None:
    """Run the policy in the simulator and print success rates with 95 % Wilson intervals."""
    from harnesswam.envs.tabletop.tasks import get_task

    task_ids = [t.strip() for t in tasks.split(",") if t.strip()]
    if not task_ids:
        raise UserError("--tasks names no task")
    for t in task_ids:
        get_task(t)  # an unknown id is a one-line error naming the known ones
    seed_list = parse_seeds(seeds)
    for flag, value in (
        ("--max-skill-steps", max_skill_steps),
        ("--max-task-steps", max_task_steps),
        ("--threads", threads),
    ):
        if value is not None and value < 1:
            raise UserError(f"{flag} must be at least 1, got {value}")
    from harnesswam._optional import require
    from harnesswam.wam.learned.policy import LearnedWAM

    require("torch", "train").set_num_threads(threads)
    policy = LearnedWAM.load(ckpt)
    overlap = sorted(set(seed_list) & set(policy.checkpoint.training_seeds or ()))
    if overlap:
        raise UserError(f"--seeds {overlap[:5]} overlap the seeds of the demonstrations {ckpt} was trained on")
    report = evaluate_wam(policy, task_ids, seed_list, max_skill_steps, max_task_steps)
    if as_json:
        print_json(report)
        return
    for name, row in report["rates"].items():
        lo, hi = row["interval"]
        print(f"{name:10s} {row['rate']:.2f} [{lo:.2f}, {hi:.2f}]  n={row['n']}")


def evaluate_wam(
    policy: Any, task_ids: list[str], seeds: list[int], max_skill_steps: int, max_task_steps: int | None = None
) -> dict[str, Any]:
    """The report of `eval-wam` (module docstring): per-skill or whole-task rates and the per-episode records
    (``max_task_steps`` below a task's budget makes a whole-task run shorter than the paper's: smoke runs only)."""
    from harnesswam.eval.metrics import wilson

    episodes: list[dict[str, Any]] = []
    counts: dict[str, list[float]] = defaultdict(list)
    skill_mode = policy.checkpoint.conditioning is Conditioning.SKILL
    for task in task_ids:
        for seed in seeds:
            print(f"eval-wam: {task} seed {seed}", file=sys.stderr)
            if skill_mode:
                for rec in _skill_trials(policy, task, seed, max_skill_steps):
                    episodes.append(rec)
                    if rec["outcome"] != "skipped":
                        counts[rec["op"]].append(float(rec["outcome"] == "success"))
            else:
                rec = _task_trial(policy, task, seed, max_task_steps)
                episodes.append(rec)
                counts["SR_task"].append(float(rec["success"]))
                counts["SR_sub"].append(rec["subtask_fraction"])
    rates = {}
    for name, values in sorted(counts.items()):
        n, total = len(values), sum(values)
        rates[name] = {"rate": total / n, "interval": list(wilson(total, n)), "n": n}
    limits = {"max_skill_steps": max_skill_steps} if skill_mode else {"max_task_steps": max_task_steps}
    return {"conditioning": policy.checkpoint.conditioning.value, **limits, "rates": rates, "episodes": episodes}


def _effect_holds(node: dict[str, Any], sym: Any, presses_before: int) -> bool:
    args = node["args"]
    match node["op"]:
        case "pick":
            return sym.holding == args["object"]
        case "place":
            return sym.holding != args["object"] and sym.location.get(args["object"]) == args["target"]
        case "open":
            return sym.is_open(args["target"])
        case "close":
            return sym.is_closed(args["target"])
        case "press":
            return sym.button_presses > presses_before
    raise ValueError(f"no success predicate for skill op {node['op']!r}")


JUDGED_OPS = ("pick", "place", "open", "close", "press")  # the ops `_effect_holds` judges; others are skipped


def _skill_trials(policy: Any, task: str, seed: int, max_steps: int) -> list[dict[str, Any]]:
    from harnesswam.envs.tabletop.rollout import SkillSegment, make_reference_episode, motor_order, run_reference

    image_size = policy.checkpoint.image_size
    records = []
    k = 0
    while True:
        episode, executor = make_reference_episode(task, seed, render=True, image_size=image_size)
        try:
            motor = [n for n in motor_order(episode.judge.reference_plan()) if n["kind"] == "motor"]
            if k >= len(motor):
                return records
            node, prefix_ok, done = motor[k], True, 0
            if k:
                for item in run_reference(episode, executor):
                    if isinstance(item, SkillSegment):
                        prefix_ok &= item.outcome == "success"
                        done += 1
                        if done == k:
                            break
            rec = {"task": task, "seed": seed, "skill": k, "op": node["op"], "node": node["id"]}
            if node["op"] not in JUDGED_OPS:
                records.append({**rec, "outcome": "skipped", "why": "no success predicate for this op", "steps": 0})
            elif not prefix_ok or done != k:
                records.append({**rec, "outcome": "skipped", "why": "the reference prefix failed", "steps": 0})
            else:
                records.append({**rec, **_run_skill(policy, episode, node, max_steps)})
        finally:
            episode.close()
        k += 1


def _run_skill(policy: Any, episode: Any, node: dict[str, Any], max_steps: int) -> dict[str, Any]:
    from harnesswam.skills.capabilities import CapabilityProfile

    env, sym = episode.env, episode.privileged.symbolic_state
    prompt = CapabilityProfile.scripted_tabletop().render_prompt(node["op"], node["args"])
    presses = sym().button_presses
    policy.reset(prompt)
    obs = env.observe()
    start = obs.step
    while obs.step - start < max_steps and obs.step < env.step_budget:
        for action in policy.infer(obs).actions:
            obs = env.step(action)
            if _effect_holds(node, sym(), presses):
                return {"prompt": prompt, "outcome": "success", "steps": obs.step - start}
            if obs.step - start >= max_steps or obs.step >= env.step_budget:
                break
    return {"prompt": prompt, "outcome": "timeout", "steps": obs.step - start}


def _task_trial(policy: Any, task: str, seed: int, max_steps: int | None) -> dict[str, Any]:
    from harnesswam.envs.tabletop.env import make_tabletop
    from harnesswam.types import subtask_fraction

    episode = make_tabletop(task, image_size=policy.checkpoint.image_size, render=True)
    try:
        env = episode.env
        obs = env.reset(seed)
        policy.reset(env.instruction)
        budget = env.step_budget if max_steps is None else min(max_steps, env.step_budget)
        while obs.step < budget and not all(episode.judge.stage_status()):
            for action in policy.infer(obs).actions:
                obs = env.step(action)
                if obs.step >= budget:
                    break
        stages = episode.judge.stage_status()
        return {
            "task": task,
            "seed": seed,
            "success": all(stages),
            "subtask_fraction": subtask_fraction(stages),
            "stages": list(stages),
            "steps": obs.step,
        }
    finally:
        episode.close()
