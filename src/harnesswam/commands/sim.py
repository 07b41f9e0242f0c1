"""CLI commands of the tabletop suite: `demos` (a LeRobot v3 dataset of reference episodes), `record` (a video)
and `tasks` (the task registry, with measured statistics)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from harnesswam.errors import UserError

DEMO_RETRIES = 2  # retries of a failed skill in demonstrations (failure segments followed by recoveries)
MIN_IMAGE_SIZE = 16  # pixels (H.264 with yuv420p needs even sizes; the largest is envs.tabletop.env.MAX_IMAGE_SIZE)
MAX_EPISODES = 1_000_000  # episodes of one `demos` run (the dataset stores every index as int64)
MAX_SEED = 2**63 - 1  # seeds are stored as int64 in the episodes table


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command("demos", help="Run reference decompositions with the scripted executor; write a LeRobot v3 dataset.")(
        demos
    )
    app.command("record", help="Write an mp4 of one reference episode (agent view, optionally with the wrist view).")(
        record
    )
    app.command("tasks", help="List the tabletop tasks; --stats measures history dependence and step budgets.")(
        tasks_command
    )


SUITES = ("tabletop", "libero")
LIBERO_DEFAULT = "libero_10"  # `--suite libero` without --tasks: LIBERO-10's ten tasks


def select_tasks(tasks: str | None, family: str | None, suite: str | None = None) -> list[str]:
    """Task ids from `--tasks ID,ID` or `--family F` (default: every registered task of `suite`). LIBERO task ids
    (``libero/<suite>-<index>``) are checked against the installed LIBERO (the `libero` extra); a list mixing
    suites, or ids of another suite than `--suite`, is refused."""
    from harnesswam.envs.tabletop.tasks import TASKS, family_tasks, get_task

    if suite is not None and suite not in SUITES:
        raise UserError(f"unknown --suite {suite!r}; choose one of {', '.join(SUITES)}")
    if tasks and family:
        raise UserError("give either --tasks or --family, not both")
    ids = [t.strip() for t in (tasks or "").split(",") if t.strip()]
    libero = [t for t in ids if t.startswith("libero/")]
    if suite == "libero" or libero:
        return _libero_tasks(ids, libero, family, suite)
    if family:
        return [t.id for t in family_tasks(family)]
    if tasks is not None:
        ids = [t.strip() for t in tasks.split(",") if t.strip()]
        if not ids:
            raise UserError(f"--tasks needs at least one task id, got {tasks!r}")
        return [get_task(t).id for t in ids]
    return list(TASKS)


def _libero_tasks(ids: list[str], libero: list[str], family: str | None, suite: str | None) -> list[str]:
    from harnesswam.envs.libero.tasks import resolve_libero_task

    if family:
        raise UserError("--family selects tabletop tasks; give LIBERO tasks with --tasks libero/<suite>-<index>")
    if suite == "tabletop":
        raise UserError(f"{libero[0]} is a LIBERO task: give --suite libero (or leave --suite out)")
    if len(libero) != len(ids):
        other = next(t for t in ids if not t.startswith("libero/"))
        raise UserError(f"--tasks mixes suites ({other!r} is not a LIBERO task); evaluate one suite at a time")
    chosen = ids or [f"libero/{LIBERO_DEFAULT}-{k}" for k in range(10)]
    return [resolve_libero_task(t).task_id for t in chosen]


def _check_seed(seed: int, episodes: int = 1) -> None:
    """Seeds seed .. seed + episodes - 1 must be non-negative int64 values (the dataset stores them)."""
    if seed < 0:
        raise UserError(f"--seed must be a non-negative integer, got {seed}")
    if seed + episodes - 1 > MAX_SEED:
        last = "" if episodes == 1 else f" (the last of {episodes} episodes uses seed + {episodes - 1})"
        raise UserError(f"--seed must be at most {MAX_SEED - episodes + 1}{last}, got {seed}")


def _check_image_size(size: int, option: str = "--image-size") -> None:
    from harnesswam.envs.tabletop.env import MAX_IMAGE_SIZE

    if not MIN_IMAGE_SIZE <= size <= MAX_IMAGE_SIZE or size % 2:
        raise UserError(f"{option} must be an even number of pixels in {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE}, got {size}")


def _failures(enabled: bool, scale: float = 1.0, option: str = "--failure-scale") -> Any:
    """The executor's failure injection: the default rates times `scale`, or none (`option` names the flag)."""
    from harnesswam.envs.tabletop.executor import FailureConfig

    if not 0.0 <= scale < float("inf"):  # also rejects NaN; checked whether or not failures are on
        raise UserError(f"{option} must be a non-negative number, got {scale}")
    if not enabled:
        return FailureConfig.off()
    try:
        return FailureConfig.scaled(scale)
    except ValueError as exc:
        raise UserError(f"{option} {scale}: {exc}") from None


def demos(
    episodes: Annotated[int, typer.Option("--episodes", help="Number of episodes to record.")],
    out: Annotated[Path, typer.Option("--out", help="New dataset directory (must not exist or be empty).")],
    tasks: Annotated[str | None, typer.Option("--tasks", help="Comma-separated task ids (round-robin).")] = None,
    family: Annotated[str | None, typer.Option("--family", help="All tasks of one family.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the first episode; episode k uses seed + k.")] = 0,
    failures: Annotated[bool, typer.Option("--failures/--no-failures", help="Inject the executor's failures.")] = True,
    failure_scale: Annotated[
        float,
        typer.Option(
            "--failure-scale", help="Multiply the executor's default failure rates (e.g. 2.5 for more failures)."
        ),
    ] = 1.0,
    image_size: Annotated[int, typer.Option("--image-size", help="Camera resolution (square).")] = 256,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing dataset at --out.")] = False,
) -> None:
    """Run reference decompositions across tasks and write the LeRobot v3 demonstration dataset."""
    from harnesswam.data.lerobot_writer import check_dataset_output

    if not 1 <= episodes <= MAX_EPISODES:
        raise UserError(f"--episodes must be in 1..{MAX_EPISODES}, got {episodes}")
    _check_seed(seed, episodes)
    _check_image_size(image_size)
    ids = select_tasks(tasks, family)
    failure_config = _failures(failures, failure_scale)
    check_dataset_output(out, force=force)
    done = _write_demos(out, ids, episodes, seed, failure_config, image_size, force)
    print(f"wrote {episodes} episodes ({done} complete, all stages true) to {out}")


def _write_demos(
    out: Path, ids: list[str], episodes: int, seed: int, failures: Any, image_size: int, force: bool = False
) -> int:
    """Write the dataset (atomically: nothing is left at or beside `out` if anything fails); return #complete."""
    from tqdm import tqdm

    from harnesswam.data.lerobot import LeRobotWriter
    from harnesswam.envs.tabletop.spec import RENDER_VERSION

    done = 0
    size = (image_size, image_size)
    with LeRobotWriter(out, image_size=size, force=force, render_version=RENDER_VERSION) as writer:
        bar = tqdm(range(episodes), desc="demos", unit="episode", file=sys.stderr)
        for k in bar:
            task_id = ids[k % len(ids)]
            bar.set_postfix_str(task_id.split("/")[-1])
            done += write_demo(writer, task_id, seed + k, failures=failures, image_size=image_size)
    return done


def write_demo(writer: Any, task_id: str, seed: int, *, failures: Any, image_size: int) -> bool:
    """Record one reference episode into `writer`; return whether every stage ended true."""
    from harnesswam.data.lerobot import Segment
    from harnesswam.envs.tabletop.rollout import SkillSegment, StepRecord, make_reference_episode, run_reference

    episode, executor = make_reference_episode(task_id, seed, failures=failures, render=True, image_size=image_size)
    try:
        writer.begin_episode(episode.env.instruction)
        segments: list[Segment] = []
        for rec in run_reference(episode, executor, retries=DEMO_RETRIES if failures.enabled else 0):
            match rec:
                case StepRecord(obs=obs, action=action):
                    state = np.concatenate([obs.q, [obs.u]])
                    writer.add_frame(obs.agent_rgb, obs.wrist_rgb, state, action)
                case SkillSegment(prompt=prompt, start=start, end=end, outcome=outcome) if end >= start:
                    segments.append(Segment(prompt, start, end, outcome))
        stages = episode.judge.stage_status()
        writer.end_episode(
            segments, {"harnesswam/task_id": task_id, "harnesswam/seed": seed, "harnesswam/stages": list(stages)}
        )
        return all(stages)
    finally:
        episode.close()


def record(
    task: Annotated[str, typer.Option("--task", help="Task id, e.g. tabletop/occlusion-search-v0.")],
    out: Annotated[Path, typer.Option("--out", help="Output .mp4 file.")],
    seed: Annotated[int, typer.Option("--seed", help="Episode seed.")] = 0,
    wrist: Annotated[bool, typer.Option("--wrist/--no-wrist", help="Put the wrist view beside the agent view.")] = True,
    failures: Annotated[bool, typer.Option("--failures/--no-failures", help="Inject the executor's failures.")] = False,
    image_size: Annotated[int, typer.Option("--image-size", help="Camera resolution (square).")] = 256,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing file at --out.")] = False,
) -> None:
    """Write a video of the reference episode of (task, seed)."""
    from harnesswam.data.paths import check_output_path
    from harnesswam.envs.tabletop.tasks import get_task
    from harnesswam.errors import OutputExistsError

    task_id = get_task(task).id
    _check_seed(seed)
    _check_image_size(image_size)
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out must name an .mp4 file, got {out}")
    if out.is_dir():
        raise UserError(f"--out {out} is a directory")
    check_output_path(out)
    if out.exists() and not force:
        raise OutputExistsError(out)
    steps, stages = write_video(
        task_id, seed, out, wrist=wrist, failures=_failures(failures), image_size=image_size, force=force
    )
    print(f"wrote {out}: {steps} frames at 20 fps; {stages_line(stages)}")


def stages_line(stages: tuple[tuple[str, bool], ...]) -> str:
    """ "stages: 2/3 met (open top drawer ✓, cube on plate ✗, ...)" from (name, value) pairs."""
    met = sum(v for _, v in stages)
    marks = ", ".join(f"{name} {'✓' if value else '✗'}" for name, value in stages)
    return f"stages: {met}/{len(stages)} met ({marks})"


def write_video(
    task_id: str, seed: int, out: Path, *, wrist: bool, failures: Any, image_size: int, force: bool = False
) -> tuple[int, tuple[tuple[str, bool], ...]]:
    """Render a reference episode into `out`; return the frame count and (stage name, value) pairs. The video is
    written atomically (`harnesswam._io`: an existing `out` is replaced only with `force`); on any exception or
    interrupt the temporary file and any parent directory created for it are removed."""
    from harnesswam._io import atomic_output
    from harnesswam.data.paths import make_parent_dirs, remove_empty_dirs

    created = make_parent_dirs(out)
    try:
        with atomic_output(out, force=force) as tmp:
            return _render_episode(task_id, seed, tmp, wrist=wrist, failures=failures, image_size=image_size)
    except OSError as exc:
        remove_empty_dirs(created)
        raise UserError(f"cannot write {out} ({exc.strerror or exc})") from None
    except BaseException:
        remove_empty_dirs(created)
        raise


def _render_episode(
    task_id: str, seed: int, path: Path, *, wrist: bool, failures: Any, image_size: int
) -> tuple[int, tuple[tuple[str, bool], ...]]:
    from tqdm import tqdm

    from harnesswam.envs.tabletop.rollout import StepRecord, make_reference_episode, run_reference
    from harnesswam.viz.video import mp4_writer

    episode, executor = make_reference_episode(task_id, seed, failures=failures, render=True, image_size=image_size)
    steps = 0
    bar = tqdm(desc="record", unit="frame", file=sys.stderr)
    try:
        with mp4_writer(path) as video:
            for rec in run_reference(episode, executor, retries=DEMO_RETRIES if failures.enabled else 0):
                if isinstance(rec, StepRecord):
                    frame = np.hstack([rec.obs.agent_rgb, rec.obs.wrist_rgb]) if wrist else rec.obs.agent_rgb
                    video.append_data(frame)
                    steps += 1
                    bar.update()
            last = episode.env.observe()
            video.append_data(np.hstack([last.agent_rgb, last.wrist_rgb]) if wrist else last.agent_rgb)
        verdict = episode.judge.verdict()
        return steps + 1, tuple(zip(verdict.names, verdict.stages, strict=True))
    finally:
        bar.close()
        episode.close()


TASKS_FORMAT = "harnesswam.tasks/v1"


def tasks_command(
    family: Annotated[str | None, typer.Option("--family", help="Only the tasks of one family.")] = None,
    tasks: Annotated[str | None, typer.Option("--tasks", help="Comma-separated task ids.")] = None,
    stats: Annotated[bool, typer.Option("--stats", help="Measure over samples and reference episodes.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    samples: Annotated[int, typer.Option("--samples", help="--stats: sampled episodes per task (seeds 0..S-1).")] = 40,
    seeds: Annotated[int, typer.Option("--seeds", help="--stats: reference episodes per task (seeds 0..N-1).")] = 5,
) -> None:
    """List tasks (id, family, K, budget, history-dependent fraction of seed 0); with --stats, measure them."""
    from tqdm import tqdm

    from harnesswam.commands._output import print_json

    if samples < 1 or seeds < 1:
        raise UserError(f"--samples and --seeds must be at least 1, got {samples} and {seeds}")
    ids = select_tasks(tasks, family)
    n_samples, n_seeds = (samples, seeds) if stats else (1, 0)
    bar = tqdm(ids, desc="tasks --stats", unit="task", file=sys.stderr, disable=not stats)
    rows = []
    for t in bar:
        bar.set_postfix_str(t.split("/")[-1])
        rows.append(task_row(t, samples=n_samples, seeds=n_seeds))
    summary = stats_summary(rows) if stats else None
    if json_out:
        doc = {"format": TASKS_FORMAT, "stats": stats, "samples": n_samples, "seeds": n_seeds, "tasks": rows,
               "summary": summary}  # fmt: skip
        print_json(doc)
        return
    print(_tasks_table(rows, stats))
    if summary is None:
        print("K and history-dependent fraction of each task's seed-0 episode; --stats measures over samples")
    else:
        print(
            f"history-dependent stages: {100 * summary['history_fraction']:.1f} % ({summary['history_stages']} of "
            f"{summary['stages']} stages over {samples} samples of each of {len(rows)} tasks)"
        )
        print(
            f"step budget / longest reference episode (seeds 0-{seeds - 1}, failures off, render off): "
            f"{summary['budget_ratio_min']:.2f}-{summary['budget_ratio_max']:.2f}x; every reference episode "
            f"complete: {'yes' if summary['references_complete'] else 'NO'}"
        )


def task_row(task_id: str, *, samples: int, seeds: int) -> dict[str, Any]:
    """Facts of one task over `samples` sampled episodes (seeds 0..samples-1) and, if `seeds` > 0, the control-step
    length of its reference episode on seeds 0..seeds-1 (scripted executor, failures off, render off)."""
    from harnesswam.envs.tabletop.tasks import get_task

    task = get_task(task_id)
    ks, history = [], 0
    for seed in range(samples):
        stages = task.sample(np.random.default_rng(seed)).stages
        ks.append(len(stages))
        history += sum(bool(st.history) for st in stages)
    row: dict[str, Any] = {"id": task.id, "family": task.family, "budget": task.step_budget, "k_min": min(ks),
                           "k_max": max(ks), "stages": sum(ks), "history_stages": history,
                           "history_fraction": history / sum(ks)}  # fmt: skip
    if seeds > 0:
        from harnesswam.envs.tabletop.rollout import run_episode

        results = [run_episode(task.id, seed) for seed in range(seeds)]
        longest = max(r.steps for r in results)
        row |= {"reference_steps": [r.steps for r in results], "reference_complete": all(r.success for r in results),
                "longest_reference": longest, "budget_ratio": task.step_budget / longest}  # fmt: skip
    return row


def stats_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Stage-weighted history fraction over every row, and the range of budget ratios."""
    stages, history = sum(r["stages"] for r in rows), sum(r["history_stages"] for r in rows)
    ratios = [r["budget_ratio"] for r in rows]
    return {"stages": stages, "history_stages": history, "history_fraction": history / stages,
            "budget_ratio_min": min(ratios), "budget_ratio_max": max(ratios),
            "references_complete": all(r["reference_complete"] for r in rows)}  # fmt: skip


def _tasks_table(rows: list[dict[str, Any]], stats: bool) -> str:
    head = ["id", "family", "K", "budget", "history"] + (["longest ref", "budget/ref"] if stats else [])
    body = []
    for r in rows:
        k = str(r["k_min"]) if r["k_min"] == r["k_max"] else f"{r['k_min']}-{r['k_max']}"
        cells = [r["id"], r["family"], k, str(r["budget"]), f"{100 * r['history_fraction']:.0f} %"]
        if stats:
            cells += [str(r["longest_reference"]), f"{r['budget_ratio']:.2f}x"]
        body.append(cells)
    widths = [max(len(c) for c in col) for col in zip(head, *body, strict=True)]
    lines = ("  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)).rstrip() for cells in [head, *body])
    return "\n".join(lines)
