"""A Gymnasium wrapper stack around DreamTrajectory: RecordEpisodeStatistics and RecordVideo outside the
chunk + refine wrappers, driven by the trajectory-guided policy.

    python examples/04_gymnasium_wrapper_stack.py --video-dir runs/example_videos
"""

import argparse

import gymnasium as gym

import dt_gym  # noqa: F401
from dt_gym.bundle import resolve_bundle
from dt_gym.models.world_models import load_world_model
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="dt_gym/ArxLift-PickPlace-v0")
    p.add_argument("--checkpoints", default=None)
    p.add_argument("--video-dir", default="runs/example_videos")
    p.add_argument("--max-chunks", type=int, default=30)
    args = p.parse_args(argv)
    ckpt = resolve_bundle(args.checkpoints)
    policy = DreamTrajectoryPolicy.from_bundle(ckpt, "traj")  # plans (actions, trajectory); the wrapper refines
    wm = load_world_model(ckpt.world_model).eval()

    env = gym.make(args.env, render_mode="rgb_array")
    env = gym.wrappers.RecordVideo(env, args.video_dir, episode_trigger=lambda i: True, disable_logger=True)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    env = ChunkedActionWrapper(env, horizon=16, execute=8)
    env = DTRefineWrapper(env, wm, config=RefinerConfig.without_sampler())  # Dict actions: planned trajectory included

    obs, info = env.reset(seed=300_000)
    instruction = info["instruction"]  # e.g. "put the pear in the bowl"
    for _ in range(args.max_chunks):
        actions, trajectory = policy.predict_chunk(obs, instruction=instruction)
        obs, reward, terminated, truncated, info = env.step({"actions": actions, "trajectory": trajectory})
        if terminated or truncated:
            break
    env.close()
    print("episode statistics:", info.get("episode"), "success:", info["is_success"])
    return info


if __name__ == "__main__":
    main()
