"""A LeRobot policy (`lerobot.policies.pretrained.PreTrainedPolicy`) behind the WAM protocol.

`LeRobotWAM(policy, preprocessor, postprocessor)` turns our Observation into the batch LeRobot's own rollout builds
(`lerobot.policies.utils.prepare_observation_for_inference`): each camera view under the image key the policy's
config names, CHW float32 in [0, 1]; the state ``[q, u]`` as float32; a batch dimension of 1; the prompt under
``task``. It then runs the policy's preprocessor (normalization with the dataset statistics), the policy, and the
postprocessor on each action (as LeRobot's policy server does), and validates the result like every remote reply
(`harnesswam.wam.mapping`): a NaN or an out-of-limit action is an error, never an action.

Two ways to ask a policy for actions (`mode`):

- ``"chunk"``: one `predict_action_chunk` per `infer`, cut to the policy's ``n_action_steps``: the actions its own
  `select_action` queue would execute before it looks again. For policies whose chunk depends only on the current
  observation (ACT without temporal ensembling, pi0, pi0.5, SmolVLA, ...; `CHUNK_POLICIES`).
- ``"select"``: one `select_action` per `infer`, so a chunk of one action and one `infer` per control step, exactly
  LeRobot's rollout loop. For policies that keep a history of observations (diffusion, VQ-BeT, TD-MPC), ensemble
  over steps (ACT with ``temporal_ensemble_coeff``) or have no chunks (SAC). Calling `select_action` several times
  on one observation to fill a longer chunk would feed that stale observation into their history in place of the
  ones the env produces in between, so it is not done.

lerobot and torch are imported only when a `LeRobotWAM` is built (the `lerobot` extra, in a virtualenv of its own:
docs/wam.md "LeRobot policies").
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError, WAMError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam.mapping import KeyMapping, resize, state_vector

MODES = ("chunk", "select")
# Policy types whose `predict_action_chunk` reads only the batch it is given (no observation history filled by
# `select_action`): "auto" chooses "chunk" for them, "select" for every other type.
CHUNK_POLICIES = ("act", "pi0", "pi05", "pi0_fast", "smolvla", "groot", "xvla", "wall_x")


def lerobot_keys(**overrides: Any) -> KeyMapping:
    """Our LeRobot datasets' feature names (docs/datasets.md): ``observation.images.agent`` / ``.wrist``,
    ``observation.state`` ``[q (7), u]``, ``task`` for the prompt, ``action`` (8 channels); views resized to the
    policy's image shape."""
    base = dict(image_key="observation.images.agent", wrist_image_key="observation.images.wrist",
                state_key="observation.state", prompt_key="task", image_size=None, action_key="action")  # fmt: skip
    return KeyMapping(**(base | overrides))


class LeRobotWAM:
    """A LeRobot `PreTrainedPolicy` as a WAM: `reset(prompt)` resets the policy, `infer(obs)` runs it.

    `keys` maps our Observation onto the policy's feature names (`lerobot_keys()` by default; a `KeyMapping`
    whose `channels`, `action_dim`, `action_low` and `action_high` also apply to the output). `mode` is "chunk",
    "select" or "auto" (see the module docstring). `preprocessor` / `postprocessor` are the policy's pipelines
    (`lerobot.policies.factory.make_pre_post_processors`); they may be left out only for a policy that normalizes
    nothing."""

    def __init__(
        self,
        policy: Any,
        preprocessor: Any = None,
        postprocessor: Any = None,
        keys: KeyMapping | None = None,
        mode: str = "auto",
    ) -> None:
        pretrained = require("lerobot.policies.pretrained", "lerobot")
        torch = require("torch", "lerobot")
        if not isinstance(policy, pretrained.PreTrainedPolicy):
            raise UserError(f"LeRobotWAM needs a lerobot PreTrainedPolicy, got {type(policy).__name__}")
        self._torch, self.policy, self.config = torch, policy, policy.config
        self.keys = lerobot_keys() if keys is None else keys
        if not isinstance(self.keys, KeyMapping):
            raise UserError(f"LeRobotWAM: keys must be a KeyMapping (see lerobot_keys()), got {self.keys!r}")
        if mode not in (*MODES, "auto"):
            raise UserError(f"LeRobotWAM: mode must be one of {(*MODES, 'auto')}, got {mode!r}")
        self.mode = auto_mode(self.config) if mode == "auto" else mode
        self.policy_type = str(self.config.type)
        self._views = self._check_inputs()
        self._check_output()
        self.preprocessor = _check_pipeline(preprocessor, self.config, "preprocessor", ("VISUAL", "STATE", "ENV"))
        self.postprocessor = _check_pipeline(postprocessor, self.config, "postprocessor", ("ACTION",))
        steps = getattr(self.config, "n_action_steps", None) or getattr(self.config, "chunk_size", None) or 1
        self.horizon = int(steps) if self.mode == "chunk" else 1
        self.prompt: str | None = None
        self.policy.eval()

    @classmethod
    def from_pretrained(
        cls, path: str | Path, keys: KeyMapping | None = None, mode: str = "auto", device: str | None = None
    ) -> LeRobotWAM:
        """The policy saved in the LOCAL directory `path` (`policy.save_pretrained(path)` and its two pipelines'
        `save_pretrained(path)`), loaded with nothing downloaded: a hub id or any other non-directory is refused,
        the hub is offline while loading, and a pretrained vision backbone named in the config is not fetched
        (its trained weights are in the checkpoint). `device` overrides the config's."""
        root = Path(path)
        if not root.is_dir():
            raise UserError(
                f"LeRobotWAM.from_pretrained: {str(path)!r} is not an existing directory; only a local checkpoint "
                "is loaded (download a hub checkpoint yourself, e.g. `hf download ID --local-dir DIR`, then pass DIR)"
            )
        for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
            if not (root / name).is_file():
                raise UserError(
                    f"LeRobotWAM.from_pretrained: {root} has no {name} (save the policy and both of its "
                    "processor pipelines there with save_pretrained)"
                )
        with _hub_offline():
            configs = require("lerobot.configs.policies", "lerobot")
            factory = require("lerobot.policies.factory", "lerobot")
            config = configs.PreTrainedConfig.from_pretrained(root, local_files_only=True)
            if getattr(config, "pretrained_backbone_weights", None) is not None:
                config.pretrained_backbone_weights = None  # the checkpoint holds the trained backbone
            if device is not None:
                config.device = device
            policy = factory.get_policy_class(config.type).from_pretrained(root, config=config, local_files_only=True)
            overrides = {"device_processor": {"device": str(config.device)}}
            pre, post = factory.make_pre_post_processors(
                config, pretrained_path=str(root), preprocessor_overrides=overrides, postprocessor_overrides=overrides
            )
        return cls(policy, pre, post, keys=keys, mode=mode)

    @property
    def metadata(self) -> dict[str, Any]:
        """Backend facts: policy type, mode, horizon, the policy's chunk size, device and feature keys."""
        k = self.keys
        return {
            "name": f"lerobot-{self.policy_type}",
            "policy_type": self.policy_type,
            "mode": self.mode,
            "action_horizon": self.horizon,
            "chunk_size": getattr(self.config, "chunk_size", None),
            "n_action_steps": getattr(self.config, "n_action_steps", None),
            "action_dim": k.action_dim,
            "camera_keys": tuple(view for view, _ in self._views),
            "keys": {
                "agent": k.image_key,
                "wrist": k.wrist_image_key,
                "state": k.state_key,
                "prompt": k.prompt_key,
                "action": k.action_key,
            },
            "device": str(self.config.device),
        }

    def reset(self, prompt: str) -> None:
        """Clear the policy's action queue and observation history (`policy.reset()`) and keep `prompt`."""
        if not isinstance(prompt, str):
            raise UserError(f"LeRobotWAM.reset: prompt must be a string, got {prompt!r}")
        self.policy.reset()
        self.prompt = prompt

    def infer(self, obs: Observation) -> ActionChunk:
        """The next actions for `obs`: (n_action_steps, action_dim) in "chunk" mode, (1, action_dim) in "select"."""
        if self.prompt is None:
            raise WAMError(f"LeRobotWAM ({self.policy_type}): infer before the first reset(prompt)")
        torch = self._torch
        with torch.inference_mode():
            batch = self.batch(obs)
            if self.preprocessor is not None:
                batch = self.preprocessor(batch)
            if self.mode == "chunk":
                chunk = self.policy.predict_action_chunk(batch)
                if chunk.ndim != 3 or chunk.shape[0] != 1:
                    raise WAMError(f"LeRobot {self.policy_type} policy: predict_action_chunk gave {tuple(chunk.shape)}")
                steps = [chunk[:, i] for i in range(min(self.horizon, chunk.shape[1]))]
            else:
                steps = [self.policy.select_action(batch)]
            if self.postprocessor is not None:
                steps = [self.postprocessor(step) for step in steps]
            actions = torch.cat([step.reshape(1, -1) for step in steps]).to("cpu", torch.float64).numpy()
        try:
            return self.keys.chunk(actions, {"policy_type": self.policy_type, "mode": self.mode}, {})
        except WAMProtocolError as exc:
            raise WAMError(f"LeRobot {self.policy_type} policy output: {str(exc).removeprefix('reply: ')}") from None

    def batch(self, obs: Observation) -> dict[str, Any]:
        """The batch LeRobot's rollout gives a policy for `obs`, before the preprocessor (batch dimension 1)."""
        torch = self._torch
        batch: dict[str, Any] = {}
        for (_, key), image in zip(self._views, _views_of(obs, self._views), strict=True):
            _, h, w = self.config.image_features[key].shape
            if image.shape[:2] != (h, w):
                image = resize(image, h, self.keys.resize)  # a square target: checked at construction
            batch[key] = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0).float() / 255
        state_feature = self.config.robot_state_feature
        if state_feature is not None:
            state = state_vector(obs)
            if state.shape != tuple(state_feature.shape):
                raise UserError(
                    f"LeRobotWAM: the policy's {self.keys.state_key!r} has shape {tuple(state_feature.shape)}, "
                    f"the observation's [q, u] has {state.shape}"
                )
            batch[self.keys.state_key] = torch.from_numpy(state.astype(np.float32)).unsqueeze(0)
        if self.keys.prompt_key is not None:
            batch[self.keys.prompt_key] = [self.prompt or ""]
        if self.preprocessor is None:
            device = torch.device(str(self.config.device))
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        return batch

    # ----- construction checks ---------------------------------------------------------------------------------
    def _check_inputs(self) -> tuple[tuple[str, str], ...]:
        """(our view, the policy's image key) for each image the policy takes; every other input checked."""
        k, cfg = self.keys, self.config
        if k.obs_key is not None or k.layout != "horizon_dim" or k.reset_key is not None or k.skip_first_frame:
            raise UserError("LeRobotWAM: keys must not set obs_key, layout, reset_key or skip_first_frame")
        ours = {k.image_key: "agent", k.wrist_image_key: "wrist"}
        views = []
        for key, feature in cfg.image_features.items():
            if key not in ours or key is None:
                raise UserError(
                    f"LeRobotWAM: the policy takes the image {key!r}, which no view of ours is mapped to "
                    f"(agent -> {k.image_key!r}, wrist -> {k.wrist_image_key!r}); set keys=lerobot_keys(...)"
                )
            c, h, w = feature.shape
            if c != 3 or (h != w and k.image_size is None) or (k.image_size is not None and k.image_size != h):
                raise UserError(
                    f"LeRobotWAM: the policy's image {key!r} has shape {tuple(feature.shape)}; the views are RGB and "
                    f"resized to a square{'' if k.image_size is None else f' of {k.image_size}'}"
                )
            views.append((ours[key], key))
        state = cfg.robot_state_feature
        if state is not None and k.state_key != "observation.state":
            raise UserError(f"LeRobotWAM: the policy reads 'observation.state', keys say {k.state_key!r}")
        if cfg.env_state_feature is not None:
            raise UserError("LeRobotWAM: the policy takes 'observation.environment_state', which a WAM never sees")
        known = {key for _, key in views} | ({"observation.state"} if state is not None else set())
        unknown = sorted(set(cfg.input_features) - known)
        if unknown:
            raise UserError(f"LeRobotWAM: the policy takes inputs no observation of ours provides: {unknown}")
        if not views and state is None:
            raise UserError("LeRobotWAM: the policy takes neither an image nor the state")
        return tuple(views)

    def _check_output(self) -> None:
        action = self.config.action_feature
        if action is None or self.keys.action_key != "action":
            raise UserError(f"LeRobotWAM: the policy must output 'action' (keys say {self.keys.action_key!r})")
        dim, need = action.shape[0], self.keys.action_dim
        channels = self.keys.channels
        if (channels is None and dim != need) or (channels is not None and max(channels) >= dim):
            raise UserError(
                f"LeRobotWAM: the policy's action has {dim} channels; keys ask for "
                f"{need if channels is None else f'channels {channels}'} (action_dim={need})"
            )


def auto_mode(config: Any) -> str:
    """ "chunk" for the `CHUNK_POLICIES` (ACT only without temporal ensembling), "select" for any other policy."""
    ensembles = getattr(config, "temporal_ensemble_coeff", None) is not None
    return "chunk" if str(config.type) in CHUNK_POLICIES and not ensembles else "select"


def _views_of(obs: Observation, views: tuple[tuple[str, str], ...]) -> list[np.ndarray]:
    if not views:
        return []
    agent, wrist = obs.views()
    out = []
    for view, key in views:
        image = agent if view == "agent" else wrist
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            got = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
            raise UserError(f"LeRobotWAM: the {view} view (for {key!r}) must be HxWx3 uint8, got {got}")
        out.append(image)
    return out


def _check_pipeline(pipeline: Any, config: Any, name: str, types: tuple[str, ...]) -> Any:
    """`pipeline`, after checking that it normalizes every feature the config normalizes with statistics for it
    (LeRobot's normalizer passes a feature through unchanged when its statistics are missing)."""
    modes = {str(getattr(t, "value", t)): str(getattr(m, "value", m)) for t, m in config.normalization_mapping.items()}
    normalized = {t for t in types if modes.get(t, "IDENTITY") != "IDENTITY"}
    features = {**config.input_features, **config.output_features}
    needed = sorted(key for key, f in features.items() if str(getattr(f.type, "value", f.type)) in normalized)
    if pipeline is None:
        if needed:
            raise UserError(
                f"LeRobotWAM: the {config.type} policy normalizes {needed} ({modes}); pass its {name} "
                "(lerobot.policies.factory.make_pre_post_processors(config, dataset_stats=...))"
            )
        return None
    if not callable(pipeline) or not hasattr(pipeline, "steps"):
        raise UserError(f"LeRobotWAM: {name} must be a lerobot PolicyProcessorPipeline, got {type(pipeline).__name__}")
    stats: dict[str, Any] = {}
    for step in pipeline.steps:
        if hasattr(step, "norm_map") and hasattr(step, "stats"):
            stats |= {key: value for key, value in (step.stats or {}).items() if value}
    missing = [key for key in needed if key not in stats]
    if missing:
        raise UserError(
            f"LeRobotWAM: the {name} has no normalization statistics for {missing}: LeRobot would pass them through "
            "unnormalized (build it with dataset_stats=, e.g. a dataset's meta/stats.json)"
        )
    return pipeline


@contextmanager
def _hub_offline() -> Iterator[None]:
    """HF_HUB_OFFLINE=1 for the duration of a load, also for a huggingface_hub imported before it."""
    previous = os.environ.get("HF_HUB_OFFLINE")
    os.environ["HF_HUB_OFFLINE"] = "1"
    constants = require("huggingface_hub.constants", "lerobot")
    was = constants.HF_HUB_OFFLINE
    constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        constants.HF_HUB_OFFLINE = was
        if previous is None:
            os.environ.pop("HF_HUB_OFFLINE", None)
        else:
            os.environ["HF_HUB_OFFLINE"] = previous
