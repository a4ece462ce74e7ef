"""Packaging: every package folder is declared, and a built wheel holds every subpackage and the package data
(URDFs, shipped checkpoints) under dt_gym/, never top-level wrappers/ or envs/."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parent.parent
MAPPING = {"dt_gym": "dt_gym", "wrappers": "dt_gym.wrappers", "envs": "dt_gym.envs"}


def declared():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return set(cfg["tool"]["setuptools"]["packages"]), cfg


def test_every_package_folder_is_declared():
    packages, cfg = declared()
    assert cfg["tool"]["setuptools"]["package-dir"] == {"dt_gym": "dt_gym", "dt_gym.wrappers": "wrappers",
                                                        "dt_gym.envs": "envs"}
    found = set()
    for top, name in MAPPING.items():
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / top).parts
            found.add(".".join((name, *rel)))
    assert found == packages


def test_console_script_and_dependencies():
    _, cfg = declared()
    assert cfg["project"]["scripts"]["dt-gym"] == "dt_gym.cli:main"
    deps = " ".join(cfg["project"]["dependencies"] + cfg["project"]["optional-dependencies"]["maniskill"])
    for name in ("gymnasium", "mani-skill==3.0.1", "torch", "stable-baselines3", "numpy", "pybullet", "pin",
                 "filterpy"):
        assert name in deps, name


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out),
                           str(ROOT)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (whl,) = out.glob("*.whl")
    return {i.filename: i for i in zipfile.ZipFile(whl).infolist()}


def test_wheel_contains_subpackages_and_data(wheel):
    names = set(wheel)
    packages, _ = declared()
    for pkg in packages:
        assert pkg.replace(".", "/") + "/__init__.py" in names, pkg
    for f in ("dt_gym/wrappers/dt_refine.py", "dt_gym/wrappers/vector/dt_refine.py", "dt_gym/envs/pybullet/env.py",
              "dt_gym/assets/arx_lift/arx_lift.urdf", "dt_gym/assets/arx_lift/drawer_cabinet.urdf",
              "dt_gym/assets/checkpoints/arx_lift/policy_traj/model.safetensors",
              "dt_gym/assets/checkpoints/arx_lift/policy_action_only/config.json",
              "dt_gym/assets/checkpoints/arx_lift/world_model/model.safetensors",
              "dt_gym/assets/checkpoints/modular/modular.json",
              "dt_gym/assets/checkpoints/modular/state_policy/model.safetensors",
              "dt_gym/assets/checkpoints/modular/estimator_pick_place/model.safetensors"):
        assert f in names, f
    assert not any(n.startswith(("wrappers/", "envs/")) for n in names)
    # the size budget of the shipped checkpoints in the wheel (issue 26): under 30 MB, compressed as shipped
    size = sum(i.compress_size for i in wheel.values())
    assert size < 30e6, f"the wheel is {size / 1e6:.1f} MB"


def test_the_wheel_ships_the_checkpoints_of_this_checkout_byte_for_byte(wheel):
    """Every shipped asset in the wheel is the file in the tree, by CRC: an in-tree build can reuse a stale build/
    directory (seen once: a wheel with the previous modular checkpoint, and a size measured on it)."""
    import zlib

    assets = [p for p in (ROOT / "dt_gym" / "assets").rglob("*") if p.suffix in (".urdf", ".json", ".safetensors",
                                                                                    ".md")]
    assert any("checkpoints/modular" in str(p) for p in assets)
    for path in assets:
        name = path.relative_to(ROOT).as_posix()
        assert name in wheel, f"{name} is not in the wheel"
        assert wheel[name].CRC == zlib.crc32(path.read_bytes()), f"{name} in the wheel is not this checkout's"
