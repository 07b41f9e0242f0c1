"""CLI commands of the evaluation: `eval` (every method and ablation on matched seeds, results, tables, the HTML
report) and `eval-report` (the tables and the HTML report rebuilt from an evaluation's results and manifest)."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated

import typer

from harnesswam.commands._vlm_options import (
    DEFAULT_KEY_ENV,
    DEFAULT_MAX_RETRIES,
    DEFAULT_TEMPERATURE,
    DEFAULT_TIMEOUT_S,
    ReasonerKind,
    ReasonerOption,
    VLMApiKeyEnv,
    VLMBaseUrl,
    VLMMaxRetries,
    VLMModel,
    VLMTemperature,
    VLMTextOnly,
    VLMTimeout,
    reasoner_vlm_config,
)
from harnesswam.commands._wam_options import (
    DEFAULT_PROTOCOL,
    DEFAULT_WAM_TIMEOUT_S,
    WAMKeys,
    WAMOption,
    WAMProtocol,
    WAMTimeout,
    check_reachable,
    wam_option,
)
from harnesswam.commands.run import ImageSize, ProgressCkpt, ViewSize
from harnesswam.errors import UserError

DEFAULT_SEED_START = 10_000  # evaluation seeds: past every seed the shipped estimator's data (2000-2099) and the
# documented held-out sets (1000-1023, 3000-3033, 6000-6005) used
DEFAULT_METHODS = "harnesswam,static-plan,whole-task,oracle-upper-bound"
LIBERO_METHODS = "harnesswam,static-plan,whole-task"  # the oracle upper bound is the tabletop suite's
VLM_METHODS = "harnesswam,static-plan"  # with --reasoner vlm: the methods that ask a Task Manager


class Executor(enum.StrEnum):
    """`eval.runner.EXECUTORS` (kept equal by a test)."""

    LOCAL = "local"
    PROCESS = "process"
    RAY = "ray"


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command(
        "eval",
        help="Evaluate methods and ablations on the tabletop suite (or LIBERO) on matched seeds; write results.jsonl, "
        "traces and the paper's tables to --out (--resume continues an interrupted run).",
    )(eval_command)
    app.command(
        "eval-report",
        help="Rebuild the tables and the HTML report of an evaluation from --out's results.jsonl and evaluation.json.",
    )(eval_report_command)


def eval_command(
    out: Annotated[Path, typer.Option("--out", help="Directory for results.jsonl, traces/ and tables/.")],
    tasks: Annotated[str | None, typer.Option("--tasks", help="Comma-separated task ids (default: all).")] = None,
    family: Annotated[str | None, typer.Option("--family", help="Only the tasks of one family.")] = None,
    suite: Annotated[
        str | None,
        typer.Option(
            "--suite",
            help="tabletop (the embedded suite) or libero (LIBERO-10's ten tasks unless --tasks names LIBERO ids; "
            "the libero extra in its own virtualenv, docs/libero.md). Default: what --tasks names, else tabletop.",
        ),
    ] = None,
    rollouts: Annotated[int, typer.Option("--rollouts", help="Rollouts per task; rollout r uses seed S + r.")] = 20,
    seed_start: Annotated[
        int, typer.Option("--seed-start", help="S, the first evaluation seed (disjoint from training seeds).")
    ] = DEFAULT_SEED_START,
    methods: Annotated[
        str | None,
        typer.Option(
            "--methods",
            help=f"Comma-separated methods (default: {DEFAULT_METHODS}; LIBERO: {LIBERO_METHODS}; with --reasoner vlm: "
            f"{VLM_METHODS}).",
        ),
    ] = None,
    ablations: Annotated[
        str, typer.Option("--ablations", help="Ablations of harnesswam: none, all, or a comma-separated list.")
    ] = "none",
    ablation_rollouts: Annotated[
        int | None, typer.Option("--ablation-rollouts", help="Rollouts per task per ablation (default: --rollouts).")
    ] = None,
    executor: Annotated[
        Executor, typer.Option("--executor", help="local (serial), process (a worker pool) or ray (Ray tasks).")
    ] = Executor.LOCAL,
    workers: Annotated[
        int, typer.Option("--workers", help="Worker processes (process) or episodes at once (ray).")
    ] = 2,
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray-address",
            help="With --executor ray: a running cluster, auto or HOST:PORT (default: "
            "start a local Ray with --workers CPUs).",
        ),
    ] = None,
    image_size: ImageSize = 128,
    view_size: ViewSize = 256,
    progress_ckpt: ProgressCkpt = None,
    failures: Annotated[
        str, typer.Option("--failures", help="The executor's failures: default, off, or SCALE times the default rates.")
    ] = "default",
    reasoner: ReasonerOption = ReasonerKind.EMBEDDED,
    base_url: VLMBaseUrl = None,  # type: ignore[assignment]
    model: VLMModel = None,  # type: ignore[assignment]
    api_key_env: VLMApiKeyEnv = DEFAULT_KEY_ENV,
    timeout: VLMTimeout = DEFAULT_TIMEOUT_S,
    temperature: VLMTemperature = DEFAULT_TEMPERATURE,
    max_retries: VLMMaxRetries = DEFAULT_MAX_RETRIES,
    text_only: VLMTextOnly = False,
    wam: WAMOption = "scripted",
    wam_protocol: WAMProtocol = DEFAULT_PROTOCOL,
    wam_keys: WAMKeys = None,
    wam_timeout: WAMTimeout = DEFAULT_WAM_TIMEOUT_S,
    resume: Annotated[bool, typer.Option("--resume", help="Skip the episodes --out already holds.")] = False,
) -> None:
    """Run the evaluation and print its tables (every option is checked before any episode runs)."""
    from harnesswam.commands.run import failure_option, progress_checkpoint
    from harnesswam.commands.sim import _check_image_size, _check_seed, select_tasks
    from harnesswam.data.paths import check_output_path
    from harnesswam.eval.episodes import EpisodeOptions, check_pair, is_libero, specs
    from harnesswam.eval.runner import check_listening, check_ray_address, check_seeds, evaluate
    from harnesswam.manager.reasoners.base import ORACLE_METHOD
    from harnesswam.runtime.baselines import METHODS
    from harnesswam.runtime.config import ABLATIONS

    task_ids = select_tasks(tasks, family, suite)
    libero = is_libero(task_ids[0])
    for name, value in (("--rollouts", rollouts), ("--workers", workers)):
        if value < 1:
            raise UserError(f"{name} must be a positive integer, got {value}")
    ablation_rollouts = rollouts if ablation_rollouts is None else ablation_rollouts
    if ablation_rollouts < 1:
        raise UserError(f"--ablation-rollouts must be a positive integer, got {ablation_rollouts}")
    if ray_address is not None:
        if executor is not Executor.RAY:
            raise UserError(f"--ray-address is for --executor ray, not --executor {executor.value}")
        check_ray_address(ray_address)
    _check_seed(seed_start, max(rollouts, ablation_rollouts))
    _check_image_size(image_size)
    _check_image_size(view_size, "--view-size")
    vlm = reasoner_vlm_config(reasoner, base_url, model, api_key_env, timeout, temperature, text_only, max_retries)
    default = VLM_METHODS if vlm is not None else LIBERO_METHODS if libero else DEFAULT_METHODS
    chosen = _names(default if methods is None else methods, METHODS, "--methods")
    if libero and ORACLE_METHOD in chosen:
        raise UserError(f"the oracle upper bound is for the tabletop suite only; LIBERO's methods: {LIBERO_METHODS}")
    chosen_ablations = [] if ablations == "none" else list(ABLATIONS) if ablations == "all" else (
        _names(ablations, tuple(ABLATIONS), "--ablations"))  # fmt: skip
    enabled, scale = failure_option(failures)
    remote = wam_option(wam, wam_protocol, wam_keys, wam_timeout, failures, check=False)
    path = check_output_path(out)
    if path.exists() and not path.is_dir():
        raise UserError(f"--out {out} is a file; the results go into a directory")
    seeds = list(range(seed_start, seed_start + rollouts))
    ablation_seeds = list(range(seed_start, seed_start + ablation_rollouts))
    if libero:  # the labelled oracle progress signal: no estimator, no training seeds (eval/libero.py)
        if progress_ckpt is not None:
            raise UserError("no progress estimator is trained on LIBERO; LIBERO episodes use the labelled oracle "
                            "progress signal: drop --progress-ckpt")  # fmt: skip
        checkpoint, training_seeds = None, None
        from harnesswam.envs.libero.progress import ORACLE_PROGRESS_LABEL as progress_signal
    else:
        progress_signal = None
        checkpoint, training_seeds = progress_checkpoint(progress_ckpt)
        check_seeds(sorted(set(seeds) | set(ablation_seeds)), training_seeds)
    plan = specs(task_ids, seeds, chosen) + [s for s in specs(task_ids, ablation_seeds, [], chosen_ablations)]
    options = EpisodeOptions(
        image_size=image_size,
        view_size=view_size,
        failures=enabled,
        failure_scale=scale,
        reasoner=reasoner.value,
        vlm=vlm,
        progress_checkpoint=checkpoint,
        wam=remote,
    )
    for spec in {(s.method, s.ablation): s for s in plan}.values():  # a reasoner a method would not use: refused
        try:
            check_pair(spec, options)
        except UserError as exc:
            raise UserError(f"{exc} (or leave {spec.method} out of --methods: the VLM serves {VLM_METHODS})") from None
    if vlm is not None:  # each worker builds its own client: a missing one is one line now, not an error per episode
        from harnesswam._optional import require

        require("openai", "vlm")
    from harnesswam.eval import manifest

    if ray_address not in (None, "auto"):  # refused before the manifest is written, not after
        check_listening(ray_address)
    if remote is not None:  # a server that is not up is one line, before the manifest and any episode
        check_reachable(remote)

    config = manifest.resolved_config(plan, options, checkpoint, training_seeds, progress_signal)
    run = {"executor": executor.value, "workers": workers, "ray_address": ray_address}
    started = manifest.start(path, config, run, resume=resume)
    results = evaluate(plan, options, path, executor=executor.value, workers=workers,
                       ray_address=ray_address, resume=resume)  # fmt: skip
    _write_reports(path, results, chosen, chosen_ablations, started)


def eval_report_command(
    out: Annotated[Path, typer.Option("--out", help="The directory of an evaluation (holding results.jsonl).")],
) -> None:
    """Rebuild out/tables/ and out/report.html from out/results.jsonl and out/evaluation.json (when there is one)."""
    from harnesswam.eval import manifest
    from harnesswam.eval.report import METHOD_ROWS
    from harnesswam.eval.runner import RESULTS
    from harnesswam.eval.store import ResultsLog

    if not (out / RESULTS).is_file():
        raise UserError(f"--out {out}: no {RESULTS} there; run `harnesswam eval --out {out}` first")
    results = ResultsLog(out / RESULTS).read()
    stored = manifest.read(out / manifest.MANIFEST) if (out / manifest.MANIFEST).exists() else None
    if stored is not None:
        methods, ablations = stored["config"].get("methods", []), stored["config"].get("ablations", [])
    else:  # the rows the results hold
        held = {r.method for r in results if not r.ablation}
        methods = [m for m in METHOD_ROWS if m in held]
        ablations = list(dict.fromkeys(r.ablation for r in results if r.ablation))
    _write_reports(out, results, methods, ablations, stored)


def _write_reports(path: Path, results: list, methods: list[str], ablations: list[str], stored: dict | None) -> None:
    """Write and print the tables, then write the HTML report and print its path."""
    from harnesswam.eval.html import write_report
    from harnesswam.eval.report import tables, write_tables

    written = write_tables(results, path, methods, ablations)
    print(written["main.md"].read_text(encoding="utf-8"))
    if "ablations.md" in written:
        print(written["ablations.md"].read_text(encoding="utf-8"))
    report = write_report(path, results, tables(results, methods, ablations), stored)
    print(f"results: {path / 'results.jsonl'} ({len(results)} episodes)")
    print(f"tables: {path / 'tables'}/")
    print(f"report: {report}")


def _names(value: str, allowed: tuple[str, ...], option: str) -> list[str]:
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise UserError(f"{option} needs at least one name, got {value!r}")
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise UserError(f"{option}: unknown {', '.join(map(repr, unknown))}; choose from {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise UserError(f"{option} names one twice: {value!r}")
    return names
