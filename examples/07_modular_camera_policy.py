"""Run the shipped modular camera policy (cameras -> object estimate -> state policy) on an ARX LIFT task.

Not DreamTrajectory: the policy that the vision-or-data study led to (docs/results.md, "A camera policy from these
findings"). It reads only what the image policy reads (both camera views + proprioception); the estimator says
where the object is, the state policy acts on it.

    python examples/07_modular_camera_policy.py --task pick_place --episodes 2
"""

import argparse

import gymnasium as gym

import dt_gym  # noqa: F401  (registers the dt_gym/* ids)
from dt_gym.modular_policy import ModularCameraPolicy

ENVS = {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
        "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"}


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="pick_place", choices=sorted(ENVS))
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--checkpoint", default=None, help="a ModularCameraPolicy directory (default: shipped)")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--video", default=None, help="write the first episode as DIR/modular_<task>_0.mp4")
    args = p.parse_args(argv)

    policy = ModularCameraPolicy.from_pretrained(args.checkpoint, task=args.task)
    if args.task not in policy.estimators:
        p.error(f"--task {args.task}: this checkpoint has estimators for {sorted(policy.estimators)} only")
    kwargs = {"image_size": policy.encoder_model.config.image_size[0]}
    env = gym.make(ENVS[args.task], **kwargs, **({"max_episode_steps": args.max_steps} if args.max_steps else {}))
    recorder = None
    if args.video:
        from dt_gym.evaluation.video import EpisodeVideoRecorder

        recorder = EpisodeVideoRecorder(f"{args.video}/modular_{args.task}")  # cameras + the executed EE path
    successes = 0
    for ep in range(args.episodes):
        obs, info = env.reset(seed=100_000 + ep)
        policy.reset()
        done, step = False, 0
        while not done:
            replan = policy.needs_replan()
            action = policy.select_action(obs)  # replans every `execute` steps
            if replan:
                where = ", ".join(f"{k} {v:+.3f}" for k, v in list(policy.last_estimate.items())[:3])
                print(f"  step {step}: estimated {where}")
            obs, reward, terminated, truncated, info = env.step(action)
            step += 1
            done = terminated or truncated
            if recorder is not None:
                recorder.step(obs, info, policy, replan, done)
        successes += bool(info["is_success"])
        print(f"episode {ep}: success={info['is_success']}")
    if recorder is not None and recorder.written:
        print(f"wrote {', '.join(map(str, recorder.written))}")
    print(f"{successes}/{args.episodes} successes on {ENVS[args.task]}")
    env.close()
    return successes


if __name__ == "__main__":
    main()
