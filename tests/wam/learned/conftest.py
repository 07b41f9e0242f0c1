"""A tiny LeRobot v3 dataset written by the project's writer, and small learned-WAM checkpoints trained on it."""

import numpy as np
import pytest

SIZE = 32
FIRST_SEED = 500  # env seeds recorded for the episodes: 500, 501, 502
EPISODES = 3
INSTRUCTION = "press the button, then pick up the green cube"
PROMPTS = ("press the button", "pick up the green cube")
FAILED_LENGTH = 12  # the failed pick of episode 1 (frames masked under task conditioning)


def write_dataset(root):
    """Episodes of a successful press (20 frames) and a pick (16 frames) that fails in episode 1 and is then
    retried successfully; the arm's q drifts and each action is the next q, so chunks have something to learn."""
    from harnesswam.data.lerobot import SEED_COLUMN, LeRobotWriter, Segment

    rng = np.random.default_rng(0)
    with LeRobotWriter(root, image_size=(SIZE, SIZE)) as writer:
        for ep in range(EPISODES):
            writer.begin_episode(INSTRUCTION)
            plan = [(PROMPTS[0], 20, "success"), (PROMPTS[1], FAILED_LENGTH, "missed_grasp")] if ep == 1 else []
            plan = plan or [(PROMPTS[0], 20, "success")]
            plan.append((PROMPTS[1], 16, "success"))
            segments, t, q = [], 0, np.zeros(7, np.float32)
            for k, (prompt, n, outcome) in enumerate(plan):
                for i in range(n):
                    img = np.full((SIZE, SIZE, 3), 40 * k, np.uint8)
                    img[:, (i * 2) % SIZE] = 255
                    step = rng.normal(0.0, 0.01, 7).astype(np.float32)
                    state = np.append(q, 1.0).astype(np.float32)
                    q = q + step
                    writer.add_frame(img, img[::-1].copy(), state, np.append(q, 1.0 - k).astype(np.float32))
                segments.append(Segment(prompt, t, t + n - 1, outcome))
                t += n
            writer.end_episode(segments, {SEED_COLUMN: FIRST_SEED + ep})
    return root


def small_config(**overrides):
    """A training config for the suite: a few steps of a narrow network (seconds on two cores)."""
    from harnesswam.envs.tabletop.scene import JOINT_LIMITS
    from harnesswam.wam.learned.model import LearnedWAMConfig
    from harnesswam.wam.learned.train import WAMTrainConfig

    model = LearnedWAMConfig(
        context=3,
        horizon=5,
        image_size=32,
        cnn_width=8,
        image_dim=32,
        d_model=32,
        n_layers=1,
        n_heads=2,
        dropout=0.0,
        joint_limits=tuple(JOINT_LIMITS),
    )
    base = {"epochs": 1, "steps_per_epoch": 2, "batch_size": 8, "val_fraction": 0.34, "model": model}
    return WAMTrainConfig(**{**base, **overrides})


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("lerobot") / "tiny")


@pytest.fixture(scope="session")
def skill_ckpt(dataset, tmp_path_factory):
    from harnesswam.wam.learned.train import train_wam

    out = tmp_path_factory.mktemp("ckpt") / "skill.pt"
    return train_wam(dataset, out, small_config(), show_progress=False)
