"""Bring your own robot and env: DreamTrajectory on ManiSkill 3's own ``PickCube-v1`` (Panda), which dt_gym did not
write, from a URDF and an env to a refined policy. The full-scale version of these steps is ``scripts/pick_cube.sh``
(docs/bring_your_own_robot.md walks through it).

1. Describe the robot: an :class:`~dt_gym.embodiment.Embodiment` from ManiSkill's URDF (fixed base, 7 joint
   deltas + gripper, the TCP frame, one camera) and check it against the URDF.
2. Adapt the env: :class:`~dt_gym.envs.foreign.ForeignEnvAdapter` maps ManiSkill's nested ``(1, ...)`` torch
   observations to one view + a state built from its own fields (the TCP pose by Pinocchio FK).
3. Record chunked rollouts of a noisy scripted expert into dt_gym's HDF5 format.
4. Train a trajectory world model on them and compare it with open-loop FK on held-out rollouts.
5. Refine any chunked policy's actions with ``DTRefineWrapper`` (the ``fk`` planner supplies the intended motion).

    python examples/05_bring_your_own_robot.py --episodes 2 --steps 20 --out runs/byo_example
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import dt_gym  # noqa: F401
from dt_gym.data.collect import record_episode
from dt_gym.data.hdf5 import EpisodeWriter
from dt_gym.embodiment import Embodiment
from dt_gym.envs.foreign import ForeignEnvAdapter
from dt_gym.envs.maniskill.pick_cube import PickCubeExpert
from dt_gym.experts import ExpertNoise
from dt_gym.refine import RefinerConfig
from dt_gym.training.loop import TrainConfig
from dt_gym.training.train_world_model import train_world_model
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper

JOINTS = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]


def my_robot() -> Embodiment:
    """Step 1: the Panda as ManiSkill's pd_joint_delta_pos controller drives it."""
    emb = Embodiment(
        name="my_panda", action_names=[f"d{j}" for j in JOINTS[:7]] + ["gripper"],
        action_scale=[0.1] * 7 + [0.025], action_offset=[0.0] * 7 + [0.015],  # rad per step; gripper -0.01..0.04 m
        base_model="fixed", base_action=[], joint_delta_action=[(j, i) for i, j in enumerate(JOINTS[:7])],
        gripper_action=[7], state_names=[f"q_{j}" for j in JOINTS] + [f"dq_{j}" for j in JOINTS]
        + ["tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz"],
        joint_state=[(j, i) for i, j in enumerate(JOINTS)], ee_state=list(range(18, 25)), control_dt=0.05,
        base_substeps=1, urdf="pkg:mani_skill/assets/robots/panda/panda_v2.urdf", ee_frame="panda_hand_tcp",
        base_frame="panda_link0", image_keys=["camera"])
    emb.check_urdf()  # a missing joint or frame fails here, naming it
    return emb


def my_env(emb: Embodiment, image_size: int = 32) -> ForeignEnvAdapter:
    """Step 2: ManiSkill's env, adapted (the TCP pose comes from the measured joints by Pinocchio FK)."""
    import mani_skill.envs  # noqa: F401  (registers PickCube-v1)

    raw = gym.make("PickCube-v1", obs_mode="rgb", control_mode="pd_joint_delta_pos", max_episode_steps=100,
                   sensor_configs={"width": image_size, "height": image_size})
    return ForeignEnvAdapter(raw, emb, views={"camera": "sensor_data/base_camera/rgb"},
                             state=["agent/qpos", "agent/qvel", "ee_pose_base"], success="success",
                             instruction="pick up the cube and move it to the goal",
                             make_expert=lambda env, noise, seed: PickCubeExpert(env, noise, seed))


def record(env, path: Path, seeds, noise: ExpertNoise) -> Path:
    """Step 3: expert rollouts (noisy ones succeed and fail, which the world model needs) in dt_gym's format."""
    with EpisodeWriter(path, {"env_id": "PickCube-v1 (adapted)", "env_kwargs": {}}, env.embodiment.to_json(),
                       overwrite=True) as writer:
        for seed in seeds:
            holder = {}

            def act(obs, info, seed=seed, holder=holder):
                holder.setdefault("expert", env.make_expert(noise=noise, seed=seed))
                return holder["expert"].act(obs, info)

            writer.add(record_episode(env, act, seed, done=lambda h=holder: "expert" in h and h["expert"].done,
                                      past_success=True))
    return path


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=20, help="rollouts to record (and held-out rollouts / 2)")
    p.add_argument("--steps", type=int, default=1500, help="world-model training steps")
    p.add_argument("--out", default="runs/byo_example")
    args = p.parse_args(argv)
    out = Path(args.out)
    emb = my_robot()
    env = my_env(emb)
    train = record(env, out / "trials.h5", range(args.episodes), ExpertNoise.preset("medium"))
    heldout = record(env, out / "heldout.h5", range(10_000, 10_000 + max(1, args.episodes // 2)),
                     ExpertNoise.preset("medium"))
    # Step 4: train the world model (the embodiment travels inside every file and checkpoint) and score it
    model, _, _ = train_world_model([str(train)], out / "world_model", train_config=TrainConfig(
        steps=args.steps, batch_size=16, val_every=max(1, args.steps // 2)), kinematic_prior=True, overwrite=True,
        progress=False)
    from dt_gym.evaluation.world_model_accuracy import evaluate_models, heldout_windows, load_predictor

    ds, idx, _ = heldout_windows([str(heldout)], max_windows=256)
    models = dict(load_predictor(spec, emb) for spec in ("fk", str(out / "world_model")))
    errors, _, _ = evaluate_models(models, ds, idx, progress=False)
    table = {name: float(e["xyz_ade"].mean()) for name, e in errors.items()}
    for name, ade in table.items():
        print(f"{name}: xyz ADE {1e3 * ade:.1f} mm on {len(idx)} held-out windows")
    # Step 5: refine a chunked policy (here: the expert's chunk with noise, any policy's chunk would do)
    refined = DTRefineWrapper(ChunkedActionWrapper(env, horizon=16, execute=8), model.eval(), planner="fk",
                              config=RefinerConfig.without_sampler(num_candidates=8))
    obs, info = refined.reset(seed=20_000)
    expert, rng = env.make_expert(seed=0), np.random.default_rng(0)
    for _ in range(3):
        chunk = np.stack([expert.act(obs, info)] * 16) + 0.1 * rng.standard_normal((16, emb.action_dim))
        obs, _, terminated, truncated, info = refined.step(np.clip(chunk, -1, 1).astype(np.float32))
        d = info["dt_refine"]
        print(f"refined chunk: chose candidate {d['index']}/{len(d['scores'])}, gain {d['gain']:.4f}")
        if terminated or truncated:
            break
    env.close()
    return table


if __name__ == "__main__":
    main()
