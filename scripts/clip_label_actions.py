"""Copy a labelled episode file with its expert action labels clipped to mean +- K standard deviations of a
policy's action normalization (and to the action range [-1, 1]); executed actions, poses and images unchanged.

An exploratory control (docs/results.md, "What broke the candidate"): does a pure DAgger round break the policy
through the size of its labels in the standardized loss, or through what they say?

    .venv/bin/python scripts/clip_label_actions.py runs/dagger_pure/open_drawer/round_01/dagger_ArxLift-OpenDrawer.h5 \
        runs/clip/pure_clip3.h5 --policy dt_gym/assets/checkpoints/arx_lift/policy_traj --sd 3
"""

import argparse
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np

from dt_gym.checkpoint import read_stats
from dt_gym.data.hdf5 import sidecar_path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--policy", required=True, help="checkpoint whose action normalization sets the bound")
    p.add_argument("--sd", type=float, default=3.0, help="standard deviations kept (default 3)")
    args = p.parse_args(argv)
    src, dst = Path(args.src), Path(args.dst)
    if not src.is_file():
        p.error(f"{src} does not exist")
    if dst.exists():
        p.error(f"{dst} exists; choose another output")
    if not args.sd > 0:
        p.error(f"--sd must be > 0, got {args.sd}")
    stats = read_stats(args.policy)["actions"]
    mu, sd = np.asarray(stats["mean"]), np.asarray(stats["std"])
    lo, hi = np.maximum(mu - args.sd * sd, -1.0), np.minimum(mu + args.sd * sd, 1.0)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    clipped = total = 0
    with h5py.File(tmp, "r+") as f:
        for key in f:
            if "labels" not in f[key]:
                continue
            lab = f[key]["labels"]
            old = lab["actions"]
            a = old[:]
            c = np.clip(a, lo, hi).astype(np.float32)
            options = {"compression": old.compression, "fletcher32": old.fletcher32, "chunks": old.chunks}
            del lab["actions"]
            lab.create_dataset("actions", data=c, **{k: v for k, v in options.items() if v is not None})
            clipped += int(np.count_nonzero(c != a))
            total += a.size
    if sidecar_path(src).is_file():
        shutil.copyfile(sidecar_path(src), sidecar_path(dst))
    tmp.replace(dst)
    print(f"{dst}: clipped {clipped} of {total} label entries to mean +- {args.sd:g} sd")
    return 0


if __name__ == "__main__":
    sys.exit(main())
