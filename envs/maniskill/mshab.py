"""The real MS-HAB ``set_table`` subtasks behind ``dt_gym/MSHAB-SetTable-<Task>-v0``: data checks, the one clear
error, and the factory.

MS-HAB (``mshab``, GitHub only) builds its subtask envs on ManiSkill 3's ReplicaCAD scenes and needs data from
HuggingFace: YCB objects, ReplicaCAD and ReplicaCADRearrange (task plans + spawn data). Before anything is
imported or touched, :func:`check_mshab_available` checks that both packages are importable and that the real
*files* exist (a failed ManiSkill download leaves empty folders behind, which ManiSkill then takes for data), and
raises one :class:`MSHABUnavailableError` listing every missing item and the commands to get it. It never reaches
ManiSkill's interactive download prompt (which reads stdin and may ``exit()``) and creates nothing on disk.

Data lives under ``$MS_ASSET_DIR/data`` (default ``~/.maniskill/data``), read when an env is made; set
``MS_ASSET_DIR`` before ``mani_skill`` is first imported (ManiSkill reads it once).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from dt_gym.envs.errors import EnvError
from dt_gym.envs.maniskill.tasks import SetTableSubtask, get_subtask

__all__ = ["MSHABUnavailableError", "mshab_data_dir", "required_files", "missing_requirements",
           "check_mshab_available", "make_mshab_env", "SPLITS"]

SPLITS = ("train", "val")
# the first line is a summary on its own (the command line prints only that line), the rest is the recipe
_INSTALL_HINT = """\
MS-HAB set_table {subtask} is not available here (missing: {summary}); dt_gym/FetchSetTable-* runs offline
On a machine with internet access:
  pip install 'mani-skill==3.0.1'
  pip install git+https://github.com/arth-shukla/mshab  # MS-HAB is not on PyPI
  export MS_ASSET_DIR={root}  # where the data goes (ManiSkill's default: ~/.maniskill)
  for d in ycb ReplicaCAD ReplicaCADRearrange; do python -m mani_skill.utils.download_asset $d -y; done
then copy $MS_ASSET_DIR to this machine (offline machines cannot download). Missing:
{items}"""


class MSHABUnavailableError(EnvError):
    """MS-HAB's packages or data are missing; the message lists every missing item and how to get it."""


def mshab_data_dir() -> Path:
    """``$MS_ASSET_DIR/data`` (ManiSkill's ``ASSET_DIR``), resolved now (nothing is created)."""
    root = os.environ.get("MS_ASSET_DIR", os.path.join(os.path.expanduser("~"), ".maniskill"))
    return Path(root) / "data"


def required_files(subtask: SetTableSubtask | str, split: str = "train") -> list[tuple[str, Path]]:
    """``(what, path)`` of the files (not folders) MS-HAB's ``subtask`` needs, under :func:`mshab_data_dir`."""
    st = get_subtask(subtask) if isinstance(subtask, str) else subtask
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    data = mshab_data_dir()
    rcad = data / "scene_datasets" / "replica_cad_dataset"
    rr = rcad / "rearrange"
    return [
        ("YCB objects (download_asset ycb)", data / "assets" / "mani_skill2_ycb" / "info_pick_v0.json"),
        ("ReplicaCAD scenes (download_asset ReplicaCAD)", rcad / "configs" / "scenes" / "apt_0.scene_instance.json"),
        ("ReplicaCAD fridge (download_asset ReplicaCAD)", rcad / "urdf" / "fridge" / "fridge.urdf"),
        ("ReplicaCAD kitchen counter (download_asset ReplicaCAD)",
         rcad / "urdf" / "kitchen_counter" / "kitchen_counter.urdf"),
        (f"set_table {st.kind} task plan (download_asset ReplicaCADRearrange)",
         rr / "task_plans" / "set_table" / st.kind / split / f"{st.target}.json"),
        (f"set_table {st.kind} spawn data (download_asset ReplicaCADRearrange)",
         rr / "spawn_data" / "set_table" / st.kind / split / "spawn_data.pt"),
    ]


def missing_requirements(subtask: SetTableSubtask | str, split: str = "train") -> list[str]:
    """Human-readable list of what is missing (packages first, then files); empty when MS-HAB can run."""
    missing = []
    if importlib.util.find_spec("mani_skill") is None:
        missing.append("python package mani_skill (pip install 'mani-skill==3.0.1')")
    if importlib.util.find_spec("mshab") is None:
        missing.append("python package mshab (GitHub only: pip install git+https://github.com/arth-shukla/mshab)")
    for what, path in required_files(subtask, split):
        if not path.is_file():  # a folder left by a failed download does not count
            missing.append(f"{what}: {path}")
    episodes = mshab_data_dir() / "scene_datasets" / "replica_cad_dataset" / "rearrange" / split / "set_table"
    if not (episodes.is_dir() and any(episodes.glob("*.json"))):
        missing.append(f"set_table {split} scene configs, *.json (download_asset ReplicaCADRearrange): {episodes}")
    return missing


def check_mshab_available(subtask: SetTableSubtask | str, split: str = "train") -> None:
    """Raise :class:`MSHABUnavailableError` naming every missing package / file, with the commands to get them."""
    missing = missing_requirements(subtask, split)
    if missing:
        packages = [m.split()[2] for m in missing if m.startswith("python package")]
        files = len(missing) - len(packages)
        summary = ", ".join(packages + ([f"{files} data items under {mshab_data_dir()}"] if files else []))
        name = subtask if isinstance(subtask, str) else subtask.name
        raise MSHABUnavailableError(_INSTALL_HINT.format(subtask=name, summary=summary,
                                                         root=mshab_data_dir().parent,
                                                         items="\n".join(f"  - {m}" for m in missing)))


def make_mshab_env(subtask: str, split: str = "train", obs_mode: str = "rgb", num_envs: int = 1,
                   sim_backend: str = "physx_cpu", render_mode: str | None = None, shader: str = "minimal"):
    """The ``dt_gym/MSHAB-SetTable-<Task>-v0`` entry point: MS-HAB's own subtask env, Fetch, ``pd_joint_delta_pos``.

    Args:
        subtask: ``"pick_apple"``, ``"pick_bowl"``, ``"open_fridge"``, ``"close_fridge"``, ``"open_drawer"`` or
            ``"close_drawer"`` (MS-HAB targets ``013_apple``, ``024_bowl``, ``fridge``, ``kitchen_counter``).
        split: ``"train"`` or ``"val"`` task plans and spawn data.
        obs_mode: ``"rgb"`` (``fetch_head`` / ``fetch_hand`` images + state) or ``"state"``.
        num_envs: parallel envs; 1 gives the numpy single-env adapter (:class:`FetchGymAdapter`), more returns
            MS-HAB's batched ManiSkill env unchanged (torch tensors, GPU sim recommended).
        sim_backend: ManiSkill's ``sim_backend`` (``"physx_cpu"``, ``"physx_cuda"``, ``"auto"``).
        render_mode: ``None`` or ``"rgb_array"``.
        shader: SAPIEN shader pack for the cameras.

    Raises:
        MSHABUnavailableError: ``mani_skill``, ``mshab`` or MS-HAB's data files are missing (all listed at once).
    """
    st = get_subtask(subtask)
    from dt_gym.envs.maniskill.adapter import check_obs_mode, check_render_mode

    check_obs_mode(obs_mode)
    check_render_mode(render_mode)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    check_mshab_available(st, split)
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")  # never block on ManiSkill's stdin prompt

    import gymnasium as gym
    import mshab.envs  # noqa: F401  (registers PickSubtaskTrain-v0, OpenSubtaskTrain-v0, CloseSubtaskTrain-v0)
    from mshab.envs.planner import plan_data_from_file

    from dt_gym.envs.maniskill.adapter import FetchGymAdapter

    rr = mshab_data_dir() / "scene_datasets" / "replica_cad_dataset" / "rearrange"
    plan = plan_data_from_file(rr / "task_plans" / "set_table" / st.kind / split / f"{st.target}.json")
    env = gym.make(
        st.mshab_env_id, num_envs=num_envs, obs_mode="rgb" if obs_mode == "rgb" else "state_dict",
        sim_backend=sim_backend, robot_uids="fetch", control_mode="pd_joint_delta_pos",
        reward_mode="normalized_dense", render_mode=render_mode, shader_dir=shader,
        max_episode_steps=st.horizon, task_plans=plan.plans, scene_builder_cls=plan.dataset,
        spawn_data_fp=str(rr / "spawn_data" / "set_table" / st.kind / split / "spawn_data.pt"),
    )
    if num_envs > 1:
        return env
    return FetchGymAdapter(env.unwrapped, task=st.name, instruction=st.instruction, obs_mode=obs_mode,
                           horizon=st.horizon, expert_factory=None, source=f"MS-HAB {st.mshab_env_id} ({split})")
