"""Tabletop simulator speed and memory, measured in one run: physics steps/s, dual-view renders/s, peak RSS.

    .venv/bin/python benchmarks/sim_bench.py [--task tabletop/occlusion-search-v0] [--size 256] [--seconds 3]

- physics: raw ``mj_step`` calls per second while the scripted executor's (safety-clipped) actions move the arm
  through a pick and back home, with object and finger contacts; the executor's IK is not counted;
- control: env control steps per second with render=False, executor included (each step = 25 physics steps);
- renders: agent + wrist frames (one pair = one render) per second at --size, default settings (no shadows,
  no multisampling);
- memory: peak resident set size of this process (one env with its renderer), from getrusage.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time


def main() -> int:
    """Print the figures; return the exit code: 1 if any target is missed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="tabletop/occlusion-search-v0", help="task id whose scene is measured")
    parser.add_argument("--size", type=int, default=256, help="camera image size in pixels")
    parser.add_argument("--seconds", type=float, default=3.0, help="wall time per figure")
    args = parser.parse_args()

    from harnesswam.envs.tabletop.env import make_tabletop
    from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
    from harnesswam.envs.tabletop.scene import FINGER_TRAVEL

    episode = make_tabletop(args.task, image_size=args.size, render=True)
    episode.env.reset(seed=0)
    import mujoco

    sim = episode.privileged
    model, data = sim.physics
    ex = ScriptedExecutor(sim, failures=FailureConfig.off())
    obj = sim.instance.scene.objects[0].id
    prompts = [f"pick up the {obj.replace('_', ' ')}", "go to the home pose"]

    # physics: time only mj_step, with the executor's actions applied in between
    obs = episode.env.observe()  # the executor reads simulator state, not the observation
    physics_steps, physics_time, control_steps = 0, 0.0, 0
    wall0 = time.perf_counter()
    while time.perf_counter() - wall0 < args.seconds:
        ex.reset(prompts[control_steps % 2])
        for _ in range(12):
            for a in ex.infer(obs).actions:
                safe = sim.safe_action(a)
                data.ctrl[:7], data.ctrl[7:] = safe[:7], safe[7] * FINGER_TRAVEL
                t = time.perf_counter()
                mujoco.mj_step(model, data, nstep=25)
                physics_time += time.perf_counter() - t
                physics_steps += 25
        control_steps += 1

    headless_episode = make_tabletop(args.task, image_size=args.size, render=False)
    headless = headless_episode.env
    headless.reset(seed=0)
    hx = ScriptedExecutor(headless_episode.privileged, failures=FailureConfig.off())
    hobs = headless.observe()
    n_ctrl, n_skills, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < args.seconds:
        hx.reset(prompts[n_skills % 2])
        n_skills += 1
        for _ in range(12):
            for a in hx.infer(hobs).actions:
                headless.step(a)
                n_ctrl += 1
    ctrl_rate = n_ctrl / (time.perf_counter() - t0)

    renderer = sim.renderer
    renderer.render_pair(data)
    n_pairs, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < args.seconds:
        renderer.render_pair(data)
        n_pairs += 1
    render_rate = n_pairs / (time.perf_counter() - t0)

    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    episode.close()
    print(f"task {args.task}, {args.size}x{args.size}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print(f"physics steps/s        {physics_steps / physics_time:10.0f}   (target >= 20000)")
    print(f"control steps/s        {ctrl_rate:10.0f}   (render=False, executor included; 25 physics steps each)")
    print(f"dual-view renders/s    {render_rate:10.1f}   (target >= 100)")
    print(f"peak RSS (MB)          {peak_mb:10.0f}   (target <= 500)")
    met = {
        "physics steps/s": physics_steps / physics_time >= 20000,
        "dual-view renders/s": render_rate >= 100,
        "peak RSS": peak_mb <= 500,
    }
    missed = [name for name, ok in met.items() if not ok]
    print(f"MISSES: {', '.join(missed)}" if missed else "meets every target")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
