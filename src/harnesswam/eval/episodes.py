"""One tabletop episode on the embedded defaults, from a picklable description: what `harnesswam eval` runs in
each worker and `harnesswam run` runs once.

`EpisodeSpec` names the episode (task, seed, method, ablation): the same spec gives the same initial state, the
same executor seed and failures, the same observation interface and the same budgets under every method and
ablation, which is what makes a comparison matched. `EpisodeOptions` holds what is shared by every episode of an
evaluation (image size, failure rates, reasoner, checkpoint, the WAM, where traces go). `run_one(spec, options)`
builds the env, the WAM, the Task Manager and the runner, runs the episode and returns its `EpisodeResult`; the
env and the WAM's connection are closed whatever happens.

The WAM is the in-process scripted executor (the stand-in WAM) unless `options.wam` names a server
(`wam.websocket.RemoteWAM`): then each episode builds its own client, in the worker that runs it, connecting at
its first message, so a server that is gone ends that episode with status error and a written result. Only the
``harnesswam`` key preset (the served scripted executor, an oracle) is given the episode's simulator state and
its (task, seed) announcement; no other server sees privileged state.

The Task Manager is the embedded reasoner over RGB perception, or a VLM behind an OpenAI-compatible server
(text-only servers get the perceiver's scene description), or for ``oracle-upper-bound`` the oracle reasoner over
privileged state (`envs/tabletop/oracle.py`), labelled as an upper bound.

Resolutions: rendering is most of a step's cost, so every step is rendered at ``image_size`` (128) and only the
Task Manager's views, at its calls, at ``view_size`` (256: what the perception is calibrated and measured at).
The progress model reads 64 px, area-resized; it was trained on frames rendered at 256. On the same reference
trajectories (3 tasks x 2 seeds, 42 skills) frames rendered at 128 moved its estimates by a mean 0.008 in progress
and 0.001 in completion, frames rendered at 64 by 0.014 and 0.0015, and in an episode (transfer-bin, seed 10000)
frames rendered at 64 missed a pick's completion that 128 and 256 caught; rendering at 64 costs about what 128
does. So 128 is the default. A step's views are rendered only when read (``defer_views``, envs/tabletop/core.py):
WAM + Whole Task under the scripted executor, which reads state, renders none.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harnesswam.errors import UserError
from harnesswam.manager.reasoners.base import ORACLE_METHOD
from harnesswam.runtime.baselines import METHODS
from harnesswam.runtime.config import ABLATIONS
from harnesswam.types import EpisodeResult

REASONERS = ("embedded", "vlm")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of an evaluation."""

    task: str
    seed: int
    method: str = "harnesswam"
    ablation: str = ""  # "" for the method itself, else one of runtime.config.ABLATIONS

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.ablation and self.ablation not in ABLATIONS:
            raise UserError(f"unknown ablation {self.ablation!r}; choose one of {', '.join(ABLATIONS)}")
        if self.ablation and self.method in ("static-plan", "whole-task"):
            raise UserError(f"the ablations ({self.ablation}) apply to harnesswam, not to the {self.method} baseline")
        if type(self.seed) is not int or not 0 <= self.seed < 2**63:
            raise UserError(f"seed must be an integer in 0..2**63-1, got {self.seed!r}")


@dataclass(frozen=True)
class EpisodeOptions:
    """What every episode of one evaluation shares."""

    image_size: int = 128  # every step's camera resolution: what the WAM and the progress model see (module doc)
    view_size: int = 256  # the Task Manager's views at its calls (the perception figures are measured at 256)
    failures: bool = True  # the scripted executor's injected failures on (at `failure_scale` x its default rates)
    failure_scale: float = 1.0
    reasoner: str = "embedded"  # embedded | vlm (whole-task and the oracle refuse vlm: `check_pair`)
    vlm: Any = None  # a manager.reasoners.vlm.VLMConfig when reasoner is "vlm"
    progress_checkpoint: Path | None = None  # None: the shipped tabletop checkpoint
    trace_dir: Path | None = None  # where each episode's trace goes (None: traces are kept in memory only)
    keyframe_size: int = 128  # side of the keyframe images in traces (0: none)
    wam: Any = None  # a wam.websocket.RemoteWAM (url, protocol, keys, timeout); None: the in-process executor
    monitors: tuple[Any, ...] = field(default=(), compare=False)  # live watchers (single episodes only)

    def __post_init__(self) -> None:
        if self.reasoner not in REASONERS:
            raise UserError(f"unknown reasoner {self.reasoner!r}; choose one of {', '.join(REASONERS)}")
        if self.reasoner == "vlm" and self.vlm is None:
            raise UserError("the vlm reasoner needs a server: give --vlm-base-url and --vlm-model")
        if self.wam is not None:
            from harnesswam.wam.websocket import RemoteWAM

            if not isinstance(self.wam, RemoteWAM):
                raise UserError(f"EpisodeOptions.wam must be a RemoteWAM or None, got {type(self.wam).__name__}")


def check_pair(spec: EpisodeSpec, options: EpisodeOptions) -> None:
    """Refuse a reasoner the method would not use (never ignore a setting silently)."""
    if options.reasoner == "vlm" and spec.method == "whole-task":
        raise UserError("WAM + Whole Task asks no Task Manager: drop --reasoner vlm")
    if options.reasoner == "vlm" and spec.method == ORACLE_METHOD:
        raise UserError("the oracle upper bound has its own privileged reasoner: drop --reasoner vlm")


def run_one(spec: EpisodeSpec, options: EpisodeOptions) -> EpisodeResult:
    """Run the episode `spec` under `options` (module docstring)."""
    from harnesswam.runtime.episode import run_episode

    built = build(spec, options)
    try:
        env, judge = built.episode.env, built.episode.judge
        return run_episode(env, judge, built.wam, built.runner, spec.seed, spec.method, built.labels)
    finally:
        built.close()


@dataclass(frozen=True)
class Built:
    """The parts of one episode, ready to run (`build`); close it after."""

    episode: Any  # envs.tabletop.env.TabletopEpisode (or envs.libero.env.LiberoEpisode)
    wam: Any
    runner: Any  # a runtime.baselines.make_runner runner (its trace and timer are `runner.trace`)
    labels: tuple[str, ...] = ()  # what the episode's result must say produced it (LIBERO: the oracle signals)

    def close(self) -> None:
        self.runner.trace.close()
        try:
            close = getattr(self.wam, "close", None)  # a remote WAM's connection
            if close is not None:
                close()
        finally:
            self.episode.close()


def build(spec: EpisodeSpec, options: EpisodeOptions) -> Built:
    """The env, the WAM, the Task Manager and the runner of `spec` (module docstring)."""
    check_pair(spec, options)
    from harnesswam.envs.tabletop.env import make_tabletop
    from harnesswam.envs.tabletop.executor import ScriptedExecutor
    from harnesswam.runtime.baselines import make_runner
    from harnesswam.runtime.config import preset
    from harnesswam.runtime.episode import trace_path
    from harnesswam.runtime.trace import Trace
    from harnesswam.skills.capabilities import CapabilityProfile

    config = preset(spec.ablation or "harnesswam")
    path = None
    if options.trace_dir is not None:
        path = trace_path(options.trace_dir, spec.task, spec.seed, spec.method, spec.ablation)
        if path.exists():  # a trace of an episode that did not finish: it is run again from the start
            path.unlink()
    trace = Trace(path, keyframe_size=options.keyframe_size, monitors=options.monitors)
    if is_libero(spec.task):
        from harnesswam.eval.libero import build_libero

        return build_libero(spec, options, config, trace)
    profile = CapabilityProfile.scripted_tabletop()
    ep = make_tabletop(
        spec.task, render=True, image_size=options.image_size, view_size=options.view_size, defer_views=True
    )
    try:
        wam = None
        if options.wam is None:
            wam = ScriptedExecutor(ep.privileged, failures=failure_config(options), seed=spec.seed)
        elif options.wam.oracle:  # the served scripted executor mirrors this episode's world
            episode = {"task": spec.task, "seed": spec.seed}
            wam = options.wam.client(sim_state=ep.privileged.world_state, episode=episode, connect=False)
        else:
            wam = options.wam.client(connect=False)
        manager = progress = None
        if spec.method != "whole-task":
            manager = task_manager(spec.method, options, ep.privileged)
            progress = _estimator(options.progress_checkpoint)
        return Built(ep, wam, make_runner(spec.method, manager, progress, profile, config, trace))
    except BaseException:
        trace.close()
        if wam is not None and hasattr(wam, "close"):
            wam.close()
        ep.close()
        raise


def is_libero(task: str) -> bool:
    """Whether a task id names a LIBERO task (``libero/<suite>-<index>``; envs/libero/tasks.py)."""
    return task.startswith("libero/")


def failure_config(options: EpisodeOptions) -> Any:
    """The executor's failure injection: its default rates times `failure_scale`, or none."""
    from harnesswam.envs.tabletop.executor import FailureConfig

    if not options.failures:
        return FailureConfig.off()
    try:
        return FailureConfig.scaled(options.failure_scale)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def task_manager(method: str, options: EpisodeOptions, privileged: Any) -> Any:
    """The Task Manager of `method` under `options` (module docstring); `privileged` only reaches the oracle."""
    from harnesswam.envs.tabletop.calibration import tabletop_calibration
    from harnesswam.manager.manager import TaskManager
    from harnesswam.manager.perception.perceiver import TabletopPerceiver

    if method == ORACLE_METHOD:
        from harnesswam.envs.tabletop.oracle import OracleReasoner

        return TaskManager(OracleReasoner(privileged))
    perceiver = TabletopPerceiver(tabletop_calibration())
    if options.reasoner == "vlm":
        from harnesswam.manager.perception.describe import describe_percept
        from harnesswam.manager.reasoners.vlm import VLMReasoner

        describe = None if options.vlm.vision else (lambda obs: describe_percept(perceiver(obs)))
        return TaskManager(VLMReasoner(options.vlm, describe=describe))
    from harnesswam.manager.reasoners.embedded import EmbeddedReasoner

    return TaskManager(EmbeddedReasoner(perceiver))


@functools.lru_cache(maxsize=2)
def _estimator(checkpoint: Path | None) -> Any:
    """One progress estimator per checkpoint and process (it is reset at every node)."""
    from harnesswam.progress.estimator import ProgressEstimator

    return ProgressEstimator.load(checkpoint)


def specs(tasks: Sequence[str], seeds: Sequence[int], methods: Sequence[str], ablations: Sequence[str] = ()):
    """Every (task, seed) under every method, then under every ablation of HarnessWAM: matched conditions."""
    out = [EpisodeSpec(t, s, m) for m in methods for t in tasks for s in seeds]
    out += [EpisodeSpec(t, s, "harnesswam", a) for a in ablations for t in tasks for s in seeds]
    return out
