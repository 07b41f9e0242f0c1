"""LeRobotWAM over a real LeRobot ACT policy (random weights, 64x64 views) whose processors normalize with the
meta/stats.json of a small demos dataset of ours: the chunk equals LeRobot's own inference path, reset clears the
policy's queue, the prompt reaches the pipeline as `task`, bad outputs and bad wiring are errors, a saved local
checkpoint loads offline, a hub id is refused, and the policy drives a real tabletop episode.

Needs lerobot, which lives in a virtualenv of its own (`make test-lerobot`); `make test` deselects the marker, and
without lerobot this module is skipped."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.lerobot
pytest.importorskip("lerobot")

import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.datasets.utils import load_stats  # noqa: E402
from lerobot.policies.act.configuration_act import ACTConfig  # noqa: E402
from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: E402
from lerobot.policies.factory import make_pre_post_processors  # noqa: E402
from lerobot.policies.utils import prepare_observation_for_inference  # noqa: E402
from lerobot.processor import ComplementaryDataProcessorStep, PolicyProcessorPipeline  # noqa: E402

from harnesswam.data.lerobot_writer import LeRobotWriter  # noqa: E402
from harnesswam.envs.tabletop.env import JOINT_HI, JOINT_LO, make_tabletop  # noqa: E402
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor  # noqa: E402
from harnesswam.envs.tabletop.rollout import StepRecord, run_reference  # noqa: E402
from harnesswam.errors import UserError, WAMError  # noqa: E402
from harnesswam.types import Observation  # noqa: E402
from harnesswam.wam.base import WAM  # noqa: E402
from harnesswam.wam.lerobot import LeRobotWAM, lerobot_keys  # noqa: E402
from harnesswam.wam.mapping import state_vector  # noqa: E402

TASK, SEED, SIZE, FRAMES = "tabletop/transfer-bin-v0", 0, 64, 24
CHUNK, STEPS = 10, 8  # the policy predicts 10 actions and executes the first 8 before it looks again
KEYS = lerobot_keys(action_low=(*JOINT_LO, 0.0), action_high=(*JOINT_HI, 1.0))
AGENT, WRIST, STATE = "observation.images.agent", "observation.images.wrist", "observation.state"

torch.set_num_threads(1)  # the tiny policy gains nothing from threads on a shared 2-core machine


@dataclass(frozen=True)
class Demos:
    root: Path  # the dataset
    observations: list[Observation]  # its frames, as the env gave them
    prompt: str  # the first skill's canonical prompt


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Demos:
    """The first FRAMES control steps of the scripted reference episode, written as a LeRobot dataset of ours."""
    episode = make_tabletop(TASK, image_size=SIZE)
    try:
        episode.env.reset(SEED)
        executor = ScriptedExecutor(episode.privileged, failures=FailureConfig.off(), seed=SEED)
        items = run_reference(episode, executor)
        records = [r for r in islice(items, FRAMES) if isinstance(r, StepRecord)]
        prompt = executor.prompt
    finally:
        episode.close()
    root = tmp_path_factory.mktemp("lerobot-policy") / "demos"
    with LeRobotWriter(root, image_size=(SIZE, SIZE)) as writer:
        writer.begin_episode(prompt)
        for r in records:
            agent, wrist = r.obs.views()
            writer.add_frame(agent, wrist, state_vector(r.obs), r.action)
        writer.end_episode()
    return Demos(root, [r.obs for r in records], prompt)


@pytest.fixture(scope="module")
def stats(demos: Demos) -> dict[str, dict[str, np.ndarray]]:
    """The dataset's meta/stats.json, read by LeRobot."""
    return load_stats(demos.root)


def act_policy(**overrides: Any) -> ACTPolicy:
    """A tiny ACT with random weights (seeded) over our two 64x64 views and the 8-D state, 8-D actions."""
    features = {
        AGENT: PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        WRIST: PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        STATE: PolicyFeature(FeatureType.STATE, (8,)),
    }
    options = dict(input_features=features, output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))},
                   chunk_size=CHUNK, n_action_steps=STEPS, dim_model=32, n_heads=2, dim_feedforward=64,
                   n_encoder_layers=1, n_decoder_layers=1, use_vae=False, pretrained_backbone_weights=None,
                   device="cpu")  # fmt: skip
    torch.manual_seed(0)
    policy = ACTPolicy(ACTConfig(**(options | overrides)))
    with torch.no_grad():  # a head that stays near the dataset mean: random, yet within the joint limits
        policy.model.action_head.weight.mul_(0.05)
        policy.model.action_head.bias.zero_()
    return policy


def wam_of(policy: ACTPolicy, stats: dict, **options: Any) -> LeRobotWAM:
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    return LeRobotWAM(policy, pre, post, **({"keys": KEYS} | options))


def lerobot_chunk(policy: ACTPolicy, stats: dict, obs: Observation, prompt: str) -> np.ndarray:
    """The first STEPS actions as LeRobot's own inference helpers compute them for `obs`."""
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    agent, wrist = obs.views()
    raw = {AGENT: agent.copy(), WRIST: wrist.copy(), STATE: state_vector(obs).astype(np.float32)}
    with torch.inference_mode():
        batch = pre(prepare_observation_for_inference(raw, torch.device("cpu"), task=prompt))
        chunk = policy.predict_action_chunk(batch)
        return torch.cat([post(chunk[:, i]) for i in range(STEPS)]).double().numpy()


def test_infer_gives_the_chunk_lerobot_computes(demos: Demos, stats: dict) -> None:
    policy = act_policy()
    wam = wam_of(policy, stats)
    assert isinstance(wam, WAM)
    meta = wam.metadata
    assert (meta["policy_type"], meta["mode"], meta["action_horizon"], meta["chunk_size"]) == ("act", "chunk", 8, 10)
    assert meta["keys"] == {"agent": AGENT, "wrist": WRIST, "state": STATE, "prompt": "task", "action": "action"}
    assert meta["camera_keys"] == ("agent", "wrist")
    wam.reset(demos.prompt)
    for obs in (demos.observations[0], demos.observations[-1]):
        chunk = wam.infer(obs)
        assert chunk.actions.shape == (STEPS, 8) and chunk.actions.dtype == np.float64
        assert np.isfinite(chunk.actions).all()
        assert (chunk.actions[:, :7] >= JOINT_LO).all() and (chunk.actions[:, :7] <= JOINT_HI).all()
        np.testing.assert_allclose(chunk.actions, lerobot_chunk(policy, stats, obs, demos.prompt), atol=1e-6)
    first, last = (wam.infer(o).actions for o in (demos.observations[0], demos.observations[-1]))
    assert not np.allclose(first, last)  # the policy reads the observation


def test_views_are_resized_to_the_policys_image_shape(demos: Demos, stats: dict) -> None:
    small = {k: PolicyFeature(FeatureType.VISUAL, (3, 32, 32)) for k in (AGENT, WRIST)}
    policy = act_policy(input_features={**small, STATE: PolicyFeature(FeatureType.STATE, (8,))})
    wam = wam_of(policy, stats)
    wam.reset(demos.prompt)
    batch = wam.batch(demos.observations[0])
    assert batch[AGENT].shape == (1, 3, 32, 32) and batch[AGENT].dtype == torch.float32
    assert float(batch[AGENT].min()) >= 0.0 and float(batch[AGENT].max()) <= 1.0
    assert batch[STATE].shape == (1, 8) and batch["task"] == [demos.prompt]
    assert wam.infer(demos.observations[0]).actions.shape == (STEPS, 8)


def test_select_mode_and_reset_clear_the_policys_action_queue(demos: Demos, stats: dict) -> None:
    policy = act_policy()
    wam = wam_of(policy, stats, mode="select")
    assert wam.metadata["action_horizon"] == 1
    a, b = demos.observations[0], demos.observations[-1]
    expected_a, expected_b = (lerobot_chunk(policy, stats, o, demos.prompt) for o in (a, b))
    wam.reset(demos.prompt)
    np.testing.assert_allclose(wam.infer(a).actions, expected_a[:1], atol=1e-6)
    assert len(policy._action_queue) == STEPS - 1
    np.testing.assert_allclose(wam.infer(b).actions, expected_a[1:2], atol=1e-6)  # still a's chunk, from the queue
    wam.reset(demos.prompt)
    assert len(policy._action_queue) == 0
    np.testing.assert_allclose(wam.infer(b).actions, expected_b[:1], atol=1e-6)  # after reset: b's own chunk


def test_auto_mode_selects_for_an_ensembling_act(stats: dict) -> None:
    policy = act_policy(temporal_ensemble_coeff=0.01, n_action_steps=1)
    assert wam_of(policy, stats).mode == "select"


class RecordTask(ComplementaryDataProcessorStep):
    """A pipeline step that records the `task` it is handed (as a language-conditioned policy's tokenizer is)."""

    def __init__(self) -> None:
        self.seen: list[Any] = []

    def complementary_data(self, complementary_data: dict) -> dict:
        self.seen.append(complementary_data.get("task"))
        return complementary_data

    def transform_features(self, features: dict) -> dict:
        return features


def test_the_prompt_reaches_the_pipeline_as_task(demos: Demos, stats: dict) -> None:
    policy = act_policy()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    record = RecordTask()
    pre = PolicyProcessorPipeline(steps=[*pre.steps, record], name=pre.name)
    wam = LeRobotWAM(policy, pre, post, keys=KEYS)
    with pytest.raises(WAMError, match="before the first reset"):
        wam.infer(demos.observations[0])
    for prompt in ("pick up the red cube", "place the red cube in the bin"):
        wam.reset(prompt)
        wam.infer(demos.observations[0])
        assert record.seen[-1] == [prompt]


@pytest.mark.parametrize(
    ("bias", "message"),
    [
        ((3, float("nan")), "action 0 channel 3 is nan"),
        ((7, 1e3), r"action 0 channel 7 = \S+ is outside the limit \[0, 1\]"),
    ],
)
def test_a_bad_output_is_an_error_never_an_action(demos: Demos, stats: dict, bias: tuple, message: str) -> None:
    policy = act_policy()
    with torch.no_grad():
        policy.model.action_head.bias[bias[0]] = bias[1]
    wam = wam_of(policy, stats)
    wam.reset(demos.prompt)
    with pytest.raises(WAMError, match=f"LeRobot act policy output: {message}"):
        wam.infer(demos.observations[0])


def test_bad_wiring_is_refused_at_construction(stats: dict) -> None:
    policy = act_policy()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    with pytest.raises(UserError, match=r"normalizes .*observation.images.agent.*pass its preprocessor"):
        LeRobotWAM(policy, None, post)
    bare_pre, bare_post = make_pre_post_processors(policy.config, dataset_stats=None)
    with pytest.raises(UserError, match=r"no normalization statistics for \['action'\]"):
        LeRobotWAM(policy, pre, bare_post)
    with pytest.raises(UserError, match=r"no normalization statistics for .*observation.images.agent"):
        LeRobotWAM(policy, bare_pre, post)
    with pytest.raises(UserError, match="which no view of ours is mapped to"):
        LeRobotWAM(policy, pre, post, keys=lerobot_keys(image_key="observation.images.front"))
    with pytest.raises(UserError, match="action has 8 channels; keys ask for 7"):
        LeRobotWAM(policy, pre, post, keys=lerobot_keys(action_dim=7))
    with pytest.raises(UserError, match="mode must be one of"):
        LeRobotWAM(policy, pre, post, mode="stream")
    with pytest.raises(UserError, match="needs a lerobot PreTrainedPolicy"):
        LeRobotWAM(torch.nn.Linear(2, 2), pre, post)


def test_from_pretrained_loads_a_local_checkpoint_offline(demos: Demos, stats: dict, tmp_path: Path) -> None:
    policy = act_policy()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    policy.config.pretrained_backbone_weights = "ResNet18_Weights.IMAGENET1K_V1"  # saved as trained from ImageNet
    for part in (policy, pre, post):
        part.save_pretrained(tmp_path / "act")
    policy.config.pretrained_backbone_weights = None
    saved = json.loads((tmp_path / "act" / "config.json").read_text())
    assert saved["type"] == "act" and saved["pretrained_backbone_weights"] == "ResNet18_Weights.IMAGENET1K_V1"
    loaded = LeRobotWAM.from_pretrained(tmp_path / "act", keys=KEYS)  # fetches no ImageNet weights, no hub file
    original = LeRobotWAM(policy, pre, post, keys=KEYS)
    for wam in (loaded, original):
        wam.reset(demos.prompt)
    obs = demos.observations[5]
    np.testing.assert_allclose(loaded.infer(obs).actions, original.infer(obs).actions, atol=1e-6)
    assert loaded.metadata["policy_type"] == "act" and loaded.metadata["device"] == "cpu"


@pytest.mark.parametrize("path", ["lerobot/act_aloha_sim_transfer_cube_human", "no/such/dir"])
def test_from_pretrained_refuses_anything_but_a_local_directory(path: str) -> None:
    with pytest.raises(UserError, match="is not an existing directory; only a local checkpoint"):
        LeRobotWAM.from_pretrained(path)


def test_from_pretrained_names_a_missing_file(tmp_path: Path) -> None:
    act_policy().save_pretrained(tmp_path)  # the policy without its processors
    with pytest.raises(UserError, match=r"has no policy_preprocessor\.json"):
        LeRobotWAM.from_pretrained(tmp_path)


def test_the_policy_drives_a_tabletop_episode(demos: Demos, stats: dict) -> None:
    """A few chunks on the real env: every action is applied and the arm follows (random: no success expected)."""
    wam = wam_of(act_policy(), stats)
    episode = make_tabletop(TASK, image_size=SIZE)
    try:
        obs = episode.env.reset(SEED + 1)
        wam.reset(demos.prompt)
        q0, latency = np.array(obs.q), []
        for _ in range(3):
            start = time.perf_counter()
            chunk = wam.infer(obs)
            latency.append(time.perf_counter() - start)
            for action in chunk.actions:
                obs = episode.env.step(action)
        assert obs.step == 3 * STEPS
        assert np.abs(np.array(obs.q) - q0).max() > 1e-3  # the arm moved under the policy's actions
    finally:
        episode.close()
    print(f"infer latency of the tiny ACT (2 x {SIZE}² views): median {1e3 * float(np.median(latency)):.1f} ms")
