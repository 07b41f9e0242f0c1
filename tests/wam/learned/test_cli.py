"""`harnesswam train-wam` and `eval-wam`: options checked before any work (one line, exit 2), strict JSON, seeds
of the training data refused, and an end-to-end evaluation in the simulator."""

import pytest
from tests.cli_checks import one_line_error, strict_json
from tests.wam.learned.conftest import FIRST_SEED, small_config

from harnesswam.cli import main

TASK = "tabletop/counting-press-v0"


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--lr", "0"], "--lr must be a positive number"),
        (["--context", "0"], "--context must be at least 1"),
        (["--horizon", "0"], "--horizon must be at least 1"),
        (["--batch-size", "0"], "--batch-size must be at least 1"),
        (["--steps-per-epoch", "0"], "--steps-per-epoch must be at least 1"),
        (["--conditioning", "episode"], "--conditioning"),
    ],
)
def test_bad_training_options_are_one_line_before_any_work(dataset, tmp_path, capsys, flags, words) -> None:
    out = tmp_path / "wam.pt"
    args = ["train-wam", "--data", str(dataset), "--out", str(out), "--conditioning", "skill", *flags]
    assert main(args) == 2
    one_line_error(capsys, words)
    assert not out.exists()


def test_a_missing_dataset_or_an_existing_checkpoint_is_one_line(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "wam.pt"
    assert main(["train-wam", "--data", str(tmp_path / "nope"), "--out", str(out), "--conditioning", "task"]) == 2
    one_line_error(capsys, "is not a dataset directory")
    out.write_bytes(b"mine")
    assert main(["train-wam", "--data", str(dataset), "--out", str(out), "--conditioning", "task"]) == 2
    one_line_error(capsys, str(out))
    assert out.read_bytes() == b"mine"


def test_train_wam_prints_a_strict_json_summary(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "wam.pt"
    flags = ["--epochs", "1", "--steps-per-epoch", "1", "--batch-size", "2", "--context", "2", "--horizon", "4"]
    assert main(["train-wam", "--data", str(dataset), "--out", str(out), "--conditioning", "skill", *flags]) == 0
    summary = strict_json(capsys.readouterr().out)
    assert summary["checkpoint"] == str(out) and out.is_file()
    assert summary["conditioning"] == "skill" and summary["best_epoch"] == 1
    assert 0 < summary["megabytes"] < 20 and summary["parameters"] > 0


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--tasks", "tabletop/nope-v0", "--seeds", "10000"], "unknown task id 'tabletop/nope-v0'"),
        (["--tasks", TASK, "--seeds", "10-x"], "--seeds: '10-x'"),
        (["--tasks", TASK, "--seeds", "9-3"], "increasing range"),
        (["--tasks", TASK, "--seeds", "10000", "--max-task-steps", "0"], "--max-task-steps must be at least 1"),
        (["--tasks", TASK, "--seeds", f"{FIRST_SEED + 1},10000"], f"[{FIRST_SEED + 1}] overlap the seeds"),
    ],
)
def test_bad_eval_options_and_training_seeds_are_one_line(skill_ckpt, capsys, flags, words) -> None:
    assert main(["eval-wam", "--ckpt", str(skill_ckpt.checkpoint), *flags]) == 2
    one_line_error(capsys, words)


def test_eval_of_a_file_that_is_not_a_checkpoint_is_one_line(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    assert main(["eval-wam", "--ckpt", str(bad), "--tasks", TASK, "--seeds", "10000"]) == 2
    one_line_error(capsys, "not a learned-WAM checkpoint")


def _rates_are_proportions(report, names) -> None:
    assert set(report["rates"]) <= set(names) and report["rates"]
    for row in report["rates"].values():
        lo, hi = row["interval"]
        assert 0.0 <= lo <= row["rate"] <= hi <= 1.0 and row["n"] >= 1


def test_eval_wam_measures_each_reference_skill_of_one_task_and_seed(skill_ckpt, capsys) -> None:
    args = ["eval-wam", "--ckpt", str(skill_ckpt.checkpoint), "--tasks", TASK, "--seeds", "10000"]
    assert main([*args, "--max-skill-steps", "3", "--json"]) == 0
    report = strict_json(capsys.readouterr().out)
    assert report["conditioning"] == "skill"
    _rates_are_proportions(report, {"pick", "place", "open", "close", "press"})
    trials = report["episodes"]
    assert [t["skill"] for t in trials] == list(range(len(trials))) and trials[0]["op"] == "press"
    assert all(t["outcome"] in ("success", "timeout", "skipped") and t["steps"] <= 3 for t in trials)


def test_eval_wam_runs_a_task_conditioned_policy_on_the_whole_task(dataset, tmp_path, capsys) -> None:
    from harnesswam.wam.learned.data import Conditioning
    from harnesswam.wam.learned.train import train_wam

    ckpt = train_wam(dataset, tmp_path / "t.pt", small_config(conditioning=Conditioning.TASK), show_progress=False)
    args = ["eval-wam", "--ckpt", str(ckpt.checkpoint), "--tasks", TASK, "--seeds", "10000", "--json"]
    assert main([*args, "--max-task-steps", "30"]) == 0
    report = strict_json(capsys.readouterr().out)
    _rates_are_proportions(report, {"SR_task", "SR_sub"})
    (episode,) = report["episodes"]
    assert report["max_task_steps"] == 30 and 30 <= episode["steps"] < 30 + 5  # stops within the chunk it runs
    assert len(episode["stages"]) >= 1 and episode["success"] is all(episode["stages"])


def test_each_skill_is_judged_by_its_plan_nodes_effect_in_the_symbolic_state() -> None:
    from harnesswam.commands.wam_train import _effect_holds
    from harnesswam.envs.tabletop.spec import SymbolicState

    def state(location="table", holding=None, drawer=0.0, presses=0):
        return SymbolicState(0, {"cube": (0, 0, 0)}, {"cube": location}, {"top_drawer": drawer}, presses, holding, 1.0)

    pick = {"op": "pick", "args": {"object": "cube"}}
    place = {"op": "place", "args": {"object": "cube", "relation": "in", "target": "bowl"}}
    opened, closed = ({"op": op, "args": {"target": "top_drawer"}} for op in ("open", "close"))
    press = {"op": "press", "args": {"target": "button"}}
    assert _effect_holds(pick, state("gripper", "cube"), 0) and not _effect_holds(pick, state(), 0)
    assert _effect_holds(place, state("bowl"), 0) and not _effect_holds(place, state("table"), 0)
    assert _effect_holds(opened, state(drawer=0.9), 0) and not _effect_holds(opened, state(drawer=0.2), 0)
    assert _effect_holds(closed, state(drawer=0.0), 0) and not _effect_holds(closed, state(drawer=0.3), 0)
    assert _effect_holds(press, state(presses=3), 2) and not _effect_holds(press, state(presses=2), 2)
