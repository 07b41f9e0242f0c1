"""One LIBERO episode from an `EpisodeSpec` (docs/libero.md): what `eval.episodes.build` makes for a ``libero/`` task.

The parts, and the labels every result of them carries:

- the env, judge and privileged handle of `envs.libero.env.make_libero` (images at ``image_size`` per step, the
  Task Manager's views at ``view_size``);
- the WAM: the scripted LIBERO executor (an oracle stand-in for a learned WAM, seeded failures as on the
  tabletop), or the server `options.wam` names (an openpi / LingBot-VA / vla-eval LIBERO policy), which sees only
  the observation. The served scripted executor (`--wam-keys harnesswam`) mirrors tabletop worlds only;
- the Task Manager: the embedded reasoner with the grounded instruction reader (`manager.grounded`) over LIBERO's
  ORACLE perception (`envs.libero.oracle`), labelled ``oracle-perception``; or a VLM reasoner, which reads the
  views itself (a vision model) or the oracle percept's description (a text-only one, labelled too);
- the progress signal: LIBERO's ORACLE progress (`envs.libero.progress`), labelled ``oracle-progress``: no learned
  progress estimator is trained on LIBERO demonstrations yet. Its events use `LIBERO_MILESTONES` (a stall is no
  gain over 80 steps, not 40: the scripted LIBERO executor creeps for about 3 s above an object before a grasp),
  under every method alike.

WAM + Whole Task uses neither a Task Manager nor a progress signal, so its results carry no label.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from harnesswam.errors import UserError
from harnesswam.manager.reasoners.base import ORACLE_METHOD


def build_libero(spec: Any, options: Any, config: Any, trace: Any) -> Any:
    """The `eval.episodes.Built` of a LIBERO episode (module docstring); `trace` is closed on failure."""
    from harnesswam.eval.episodes import Built, failure_config

    if spec.method == ORACLE_METHOD:
        trace.close()
        raise UserError("the oracle upper bound is defined for the tabletop suite only; LIBERO has no oracle method")
    if options.progress_checkpoint is not None:
        trace.close()
        raise UserError(
            "no progress estimator is trained on LIBERO; LIBERO episodes use the labelled oracle progress signal: "
            "drop --progress-ckpt"
        )
    if options.wam is not None and options.wam.oracle:
        trace.close()
        raise UserError(
            "the served scripted executor (--wam-keys harnesswam) mirrors tabletop worlds only; serve a LIBERO "
            "policy with the openpi or vla-eval key presets"
        )
    from harnesswam.envs.libero.env import make_libero
    from harnesswam.runtime.baselines import make_runner
    from harnesswam.skills.capabilities import CapabilityProfile

    profile = CapabilityProfile.scripted_libero()
    wam = ep = None
    try:
        ep = make_libero(spec.task, image_size=options.image_size, view_size=options.view_size)
        if options.wam is None:
            from harnesswam.envs.libero.executor import LiberoScriptedExecutor

            wam = LiberoScriptedExecutor(ep.privileged, profile, failures=failure_config(options), seed=spec.seed)
        else:
            wam = options.wam.client(connect=False)
        manager = progress = None
        labels: tuple[str, ...] = ()
        if spec.method != "whole-task":
            manager, labels = _task_manager(options, ep.privileged)
            from harnesswam.envs.libero.progress import LIBERO_MILESTONES, ORACLE_PROGRESS_LABEL, LiberoOracleProgress

            progress = LiberoOracleProgress(ep.privileged)
            labels += (ORACLE_PROGRESS_LABEL,)
            config = dataclasses.replace(config, milestones=LIBERO_MILESTONES)
        runner = make_runner(spec.method, manager, progress, profile, config, trace)
        return Built(ep, wam, runner, labels)
    except BaseException:
        trace.close()
        if wam is not None and hasattr(wam, "close"):
            wam.close()
        if ep is not None:
            ep.close()
        raise


def _task_manager(options: Any, privileged: Any) -> tuple[Any, tuple[str, ...]]:
    """The Task Manager over LIBERO and the labels its results carry."""
    from harnesswam.envs.libero.oracle import (
        ORACLE_PERCEPTION_LABEL,
        ORACLE_PERCEPTION_REASONER,
        LiberoOraclePerceiver,
    )
    from harnesswam.manager.manager import TaskManager

    perceiver = LiberoOraclePerceiver(privileged)
    if options.reasoner == "vlm":
        from harnesswam.manager.perception.describe import describe_percept
        from harnesswam.manager.reasoners.vlm import VLMReasoner

        if options.vlm.vision:
            return TaskManager(VLMReasoner(options.vlm)), ()
        describe = lambda obs: describe_percept(perceiver(obs))  # noqa: E731
        return TaskManager(VLMReasoner(options.vlm, describe=describe)), (ORACLE_PERCEPTION_LABEL,)
    from harnesswam.manager.grounded import parse_grounded
    from harnesswam.manager.reasoners.embedded import EmbeddedReasoner

    reasoner = EmbeddedReasoner(perceiver, reader=parse_grounded, name=ORACLE_PERCEPTION_REASONER)
    return TaskManager(reasoner), (ORACLE_PERCEPTION_LABEL,)
