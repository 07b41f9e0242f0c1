"""`harnesswam run` and `eval` with `--wam ws://...` against one served scripted executor (`serve-wam`'s server on a
thread, 127.0.0.1, an ephemeral port): the same results as in process, one mirror per announced episode (two at
once from two workers), a recovery's extra WAM reset replayed, the WAM recorded in the manifest, and a resume with
another WAM refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.commands.serve_wam import MirroredExecutor, scripted_server
from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.errors import UserError
from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, run_one
from harnesswam.eval.store import ResultsLog
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.baselines import make_runner
from harnesswam.runtime.config import preset
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import EpisodeResult, ExitStatus
from harnesswam.wam.mapping import KeyMapping
from harnesswam.wam.server import WAMServer
from harnesswam.wam.websocket import WebsocketWAM

TASK, SEEDS = "tabletop/sequence-refill-v0", (10000, 10001)
REMOTE = ["--wam-keys", "harnesswam"]
RECOVERY_TASK = "tabletop/transfer-bin-v0"
MISSES = FailureConfig(missed_grasp=0.5, drop=0.0, partial_open=0.0, stall=0.0)
PROFILE = CapabilityProfile.scripted_tabletop()


def _same(result) -> tuple:
    """What must not change between in process and remote: everything but wall time and the trace's path."""
    return (result.status, result.reason, result.stages, result.steps, result.manager_calls, result.recoveries,
            result.replans)  # fmt: skip


@pytest.fixture(scope="module")
def in_process() -> dict[int, tuple]:
    options = EpisodeOptions(keyframe_size=0)
    return {seed: _same(run_one(EpisodeSpec(TASK, seed), options)) for seed in SEEDS}


@pytest.fixture(scope="module")
def server():
    served = scripted_server("tabletop/transfer-bin-v0", 0).start()  # another default episode: clients announce theirs
    yield served
    served.close()


@pytest.mark.slow
def test_run_against_serve_wam_gives_the_in_process_result(tmp_path: Path, server, in_process, capsys) -> None:
    args = ["run", "--task", TASK, "--seed", str(SEEDS[0]), "--out", str(tmp_path), "--no-video"]
    assert main([*args, "--wam", server.url, *REMOTE]) == 0
    lines = capsys.readouterr().out.splitlines()
    trace = Path(lines[1].removeprefix("trace: "))
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    assert _same(EpisodeResult.from_json(records[-1]["result"])) == in_process[SEEDS[0]]


@pytest.mark.slow
def test_eval_of_two_episodes_in_two_workers_against_one_server_gives_the_in_process_results(
    tmp_path: Path, server, in_process, capsys
) -> None:
    out = tmp_path / "eval"
    args = ["eval", "--out", str(out), "--tasks", TASK, "--rollouts", "2", "--methods", "harnesswam"]
    assert main([*args, "--executor", "process", "--workers", "2", "--wam", server.url, *REMOTE]) == 0
    results = {r.seed: _same(r) for r in ResultsLog(out / "results.jsonl").read()}
    assert results == in_process
    manifest = json.loads((out / "evaluation.json").read_text())
    assert manifest["config"]["episode"]["wam"] == {"url": server.url, "protocol": "openpi", "keys": "harnesswam",
                                                    "timeout": 30.0}  # fmt: skip
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2  # the scripted executor in process is another WAM
    one_line_error(capsys, "--resume", "config.episode.wam", "harnesswam")


def _recovering_episode(remote_url: str | None):
    """transfer-bin seed 24 with only missed grasps at even odds: the first pick misses, recovery restores and
    resets the WAM, the retry resets it again and grasps (tests/runtime/test_recovery_episode.py). Each reset
    draws the executor's failure: a remote run matches only if the server replays every reset."""
    ep = make_tabletop(RECOVERY_TASK, render=True, image_size=128, defer_views=True)
    try:
        if remote_url is None:
            wam = ScriptedExecutor(ep.privileged, failures=MISSES, seed=24)
        else:
            episode = {"task": RECOVERY_TASK, "seed": 24}
            wam = WebsocketWAM(remote_url, mapping=KeyMapping.harnesswam(), sim_state=ep.privileged.world_state,
                               episode=episode, timeout=10)  # fmt: skip
        manager = TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
        runner = make_runner("harnesswam", manager, ProgressEstimator.load(), PROFILE, preset(), Trace(keyframe_size=0))
        return run_episode(ep.env, ep.judge, wam, runner, seed=24)
    finally:
        ep.close()


@pytest.mark.slow
def test_a_recovery_with_its_extra_reset_gives_the_in_process_result_remotely() -> None:
    served = MirroredExecutor("tabletop/sequence-refill-v0", 0, MISSES)
    with WAMServer(served, port=0, before_infer=served.sync) as server:
        remote = _recovering_episode(server.url)
    local = _recovering_episode(None)
    assert local.recoveries == 1 and local.status is ExitStatus.SUCCESS, local.reason
    assert _same(remote) == _same(local)


def test_the_manifest_records_the_wam_and_an_earlier_manifest_resumes_with_the_scripted_executor(tmp_path) -> None:
    from harnesswam.eval import manifest
    from harnesswam.eval.episodes import specs
    from harnesswam.wam.websocket import RemoteWAM

    plan = specs([TASK], [SEEDS[0]], ["harnesswam"])
    scripted = manifest.resolved_config(plan, EpisodeOptions(), None, None)
    assert scripted["episode"]["wam"] is None
    remote = EpisodeOptions(wam=RemoteWAM("ws://127.0.0.1:8000", keys="harnesswam"))
    assert manifest.resolved_config(plan, remote, None, None)["episode"]["wam"]["url"] == "ws://127.0.0.1:8000"
    del scripted["episode"]["wam"]  # written before the option existed
    manifest.start(tmp_path, scripted, {"executor": "local"}, resume=False)
    manifest.start(tmp_path, manifest.resolved_config(plan, EpisodeOptions(), None, None), {}, resume=True)
    with pytest.raises(UserError, match=r"config\.episode\.wam"):
        manifest.start(tmp_path, manifest.resolved_config(plan, remote, None, None), {}, resume=True)
    with pytest.raises(UserError, match=r"EpisodeOptions\.wam must be a RemoteWAM"):
        EpisodeOptions(wam="ws://127.0.0.1:8000")


def test_the_served_executor_mirrors_each_announced_episode_and_refuses_what_it_does_not_hold(monkeypatch) -> None:
    from harnesswam.commands import serve_wam
    from harnesswam.wam.websocket import EPISODE_KEY, SIM_STATE_KEY

    monkeypatch.setattr(serve_wam, "MAX_EPISODES", 2)
    served = MirroredExecutor(RECOVERY_TASK, 0, FailureConfig.off())
    ep = make_tabletop(TASK, render=False)
    try:
        ep.env.reset(SEEDS[0])
        state = ep.privileged.world_state()

        def announce(key: str, start: bool, **extra) -> dict:
            episode = {"task": TASK, "seed": SEEDS[0], "id": key, "start": start, "resets": []} | extra
            return {SIM_STATE_KEY: state, EPISODE_KEY: episode}

        served.sync(announce("a", True))
        served.sync(announce("a", False, resets=["pick up the purple cube", "pick up the purple cube"]))
        assert served._current[1].prompt == "pick up the purple cube", "the extra reset was replayed"
        served.sync(announce("b", True))
        served.sync(announce("c", True))  # a third: the least recently used, a, is dropped
        with pytest.raises(UserError, match="episode a is not \\(or no longer\\) mirrored here"):
            served.sync(announce("a", False))
        served.sync(announce("b", False))
        with pytest.raises(UserError, match="must be a map of task, seed, id, start, resets"):
            served.sync({SIM_STATE_KEY: state, EPISODE_KEY: {"task": TASK, "seed": "0"}})
        with pytest.raises(UserError, match="did you mean"):
            served.sync(announce("d", True, task="tabletop/sequence-refil-v0"))
        with pytest.raises(UserError, match="does not fit this tabletop/transfer-bin-v0 episode"):
            served.sync({SIM_STATE_KEY: state})  # no announcement: the default episode, of another task
    finally:
        ep.close()
