"""Write tests/data/lerobot_v3_tiny/ with LeRobot's own dataset writer (lerobot-dataset 0.4.4, format v3.0).

The test suite reads this committed fixture; it does not need LeRobot. To regenerate it (a separate venv: the
writer's dependencies do not install beside dt_gym's torch):

    python3 -m venv /tmp/lrvenv && /tmp/lrvenv/bin/pip install torch==2.13.0 lerobot-dataset==0.4.4
    /tmp/lrvenv/bin/python tests/data/make_lerobot_fixture.py

lerobot-dataset imports torchvision at module level for transforms and a decoding backend its writer does not use,
and PyPI's torchvision does not load beside the CPU torch wheel; a stand-in module is installed before the import
(below), used by nothing the writer runs.

Contents: 3 episodes of an ARX-LIFT-shaped robot (11-D action, 25-D state) at 10 fps, 9/7/8 frames, two 16x16
camera videos (observation.images.head_rgb, observation.images.wrist_rgb), the EE pose in the base frame and the
base pose as extra features (what dt_gym's world model needs), two tasks. Frame values are deterministic functions
of (episode, frame), so the tests can check every number.
"""

import shutil
import sys
import types
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "lerobot_v3_tiny"
LENGTHS = (9, 7, 8)
TASKS = ("open the drawer", "close the drawer", "open the drawer")


def _torchvision_stand_in() -> None:
    tv = types.ModuleType("torchvision")
    transforms = types.ModuleType("torchvision.transforms")
    v2 = types.ModuleType("torchvision.transforms.v2")
    functional = types.ModuleType("torchvision.transforms.v2.functional")

    class Transform:  # the base class transforms.py subclasses at import
        pass

    v2.Transform, v2.functional = Transform, functional
    transforms.v2, transforms.ToTensor = v2, None
    tv.transforms = transforms
    import importlib.machinery

    for name, mod in (("torchvision", tv), ("torchvision.transforms", transforms),
                      ("torchvision.transforms.v2", v2), ("torchvision.transforms.v2.functional", functional)):
        mod.__spec__ = importlib.machinery.ModuleSpec(name, None)  # find_spec() callers see a module
        sys.modules[name] = mod


def frame(ep: int, t: int) -> dict:
    """The deterministic content of frame ``t`` of episode ``ep`` (tests/test_lerobot.py recomputes it)."""
    state = (np.arange(25, dtype=np.float32) * 0.01 + ep + 0.1 * t).astype(np.float32)
    action = (np.linspace(-0.5, 0.5, 11, dtype=np.float32) * ((-1) ** ep) + 0.01 * t).astype(np.float32)
    ee = np.array([0.4 + 0.01 * t, 0.0, 0.7 - 0.005 * t, 1.0, 0.0, 0.0, 0.0], np.float32)
    base = np.array([0.02 * t, 0.0, 0.01 * ep], np.float32)
    head = np.full((16, 16, 3), (40 * ep + 10 * t) % 256, np.uint8)
    head[:, :8] = 200
    wrist = np.full((16, 16, 3), (255 - 30 * t) % 256, np.uint8)
    return {"observation.state": state, "action": action, "observation.ee_pose_base": ee,
            "observation.base_pose": base, "observation.images.head_rgb": head,
            "observation.images.wrist_rgb": wrist}


FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (25,), "names": None},
    "action": {"dtype": "float32", "shape": (11,), "names": None},
    "observation.ee_pose_base": {"dtype": "float32", "shape": (7,), "names": ["x", "y", "z", "qw", "qx", "qy",
                                                                              "qz"]},
    "observation.base_pose": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "yaw"]},
    "observation.images.head_rgb": {"dtype": "video", "shape": (16, 16, 3), "names": ["height", "width", "channels"]},
    "observation.images.wrist_rgb": {"dtype": "video", "shape": (16, 16, 3),
                                     "names": ["height", "width", "channels"]},
}


def main() -> None:
    _torchvision_stand_in()
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    if OUT.exists():
        shutil.rmtree(OUT)
    ds = LeRobotDataset.create("dt_gym/tiny", fps=10, features=FEATURES, root=OUT, robot_type="arx_lift_analogue",
                               use_videos=True, vcodec="h264")
    for ep, (n, task) in enumerate(zip(LENGTHS, TASKS)):
        for t in range(n):
            ds.add_frame({**frame(ep, t), "task": task})
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    print(f"wrote {OUT}: {sum(LENGTHS)} frames in {len(LENGTHS)} episodes")


if __name__ == "__main__":
    main()
