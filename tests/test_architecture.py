"""The package's structure: no import cycles (module-level or lazy), the layering the README describes, small
files, every module importable in a fresh interpreter, and the core usable without Gymnasium."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"dt_gym": ROOT / "dt_gym", "dt_gym.wrappers": ROOT / "wrappers", "dt_gym.envs": ROOT / "envs"}
# Layers, bottom to top: a module may import its own layer and the ones below, never above. Lazy (function-level)
# imports count too. Collection drives envs, experts and policies, so it sits at the top with the CLI.
LAYERS = [
    ("foundation", ("geometry", "geometry_torch", "embodiment", "kinematics", "normalize", "checkpoint",
                    "config_cli", "cli_args", "assets", "experts", "bundle", "safe_io", "seeding",
                    "config_checks", "child_process")),
    ("models and data formats", ("models", "data")),
    ("refiner", ("refine",)),
    ("policy, wrappers, training", ("policy", "modular_policy", "variants", "wrappers", "training")),
    ("evaluation and experiments", ("evaluation", "experiments", "cli", "data.collect", "data.collect_cli",
                                    "backends", "contract")),
]
ENVS_MAY_IMPORT = ("foundation", "models and data formats")


def modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in FOLDERS.items():
        for f in folder.rglob("*.py"):
            rel = f.relative_to(folder).with_suffix("").parts
            if pkg == "dt_gym" and rel[0] in ("wrappers", "envs"):
                continue
            out[".".join((pkg, *rel)).removesuffix(".__init__")] = f
    return out


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def import_graph() -> dict[str, set[str]]:
    """Module -> the dt_gym modules it imports anywhere in its file (``TYPE_CHECKING`` blocks excluded)."""
    mods = modules()
    graph = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        skip = _type_checking_lines(tree)
        deps = set()
        for node in ast.walk(tree):
            if getattr(node, "lineno", None) in skip:
                continue
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in mods]
                deps.update(subs if len(subs) == len(node.names) else [node.module, *subs])
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def layer_of(module: str) -> str | None:
    rest = module.removeprefix("dt_gym.")
    best = None
    for layer, prefixes in LAYERS:
        for p in prefixes:
            if (rest == p or rest.startswith(p + ".")) and (best is None or len(p) > len(best[1])):
                best = (layer, p)
    return None if best is None else best[0]


def test_no_import_cycles():
    graph = import_graph()
    state, cycles = {}, []

    def visit(u, stack):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                cycles.append(" -> ".join(stack[stack.index(v):] + [v]))
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert cycles == []


def test_layering():
    names = [name for name, _ in LAYERS]
    graph = import_graph()
    upward, env_violations, core_imports_envs = [], [], []
    for m, deps in graph.items():
        if m == "dt_gym":
            continue
        lm = layer_of(m)
        for d in deps:
            ld = layer_of(d)
            if m.startswith("dt_gym.envs"):
                if ld is not None and ld not in ENVS_MAY_IMPORT:
                    env_violations.append(f"{m} -> {d} ({ld})")
            elif d.startswith("dt_gym.envs"):
                if lm != "evaluation and experiments":
                    core_imports_envs.append(f"{m} -> {d}")
            elif lm is not None and ld is not None and names.index(ld) > names.index(lm):
                upward.append(f"{m} ({lm}) -> {d} ({ld})")
    assert upward == [] and env_violations == [] and core_imports_envs == []
    assert layer_of("dt_gym.models.world_models.gru") == "models and data formats"
    assert layer_of("dt_gym.data.collect") == "evaluation and experiments"


def test_every_module_is_small():
    sizes = {m: len(p.read_text().splitlines()) for m, p in modules().items()}
    assert {m: n for m, n in sizes.items() if n > 420} == {}


@pytest.mark.slow
def test_every_module_imports_in_a_fresh_interpreter():
    """All modules, in one fresh interpreter, dependencies first (a module that only works after another one was
    imported by chance fails here)."""
    graph = import_graph()
    order, seen = [], set()

    def add(m):
        if m in seen:
            return
        seen.add(m)
        for d in sorted(graph[m]):
            add(d)
        order.append(m)

    for m in sorted(graph):
        add(m)
    code = ("import importlib, warnings\nwarnings.simplefilter('ignore', DeprecationWarning)\n"
            f"for m in {order!r}:\n    importlib.import_module(m)\nprint(len({order!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.split()[-1]) == len(graph)


def test_core_runs_without_gymnasium():
    """``import dt_gym`` and the policy + refiner on a plain numpy observation, with gymnasium unimportable."""
    code = """
import sys
sys.modules["gymnasium"] = None  # import gymnasium now raises ImportError
import numpy as np, torch
import dt_gym
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.models.policy_config import PolicyModelConfig
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig
from dt_gym.refine import RefinerConfig
torch.manual_seed(0)
cfg = PolicyModelConfig(image_size=16, d_model=16, num_layers=1, num_heads=2, num_inference_steps=2,
                        image_encoder={"channels": [4], "out_dim": 8, "token_grid": 1, "num_keypoints": 2},
                        text=TextConfig(vocabulary=("open",)))
S, A = ARX_LIFT.state_dim, ARX_LIFT.action_dim
stats = {"state": {"mean": [0.0] * S, "std": [1.0] * S}, "actions": {"mean": [0.0] * A, "std": [1.0] * A},
         "trajectory": {"mean": [0.0] * 7, "std": [1.0] * 7}}
policy = dt_gym.DreamTrajectoryPolicy(TrajectoryGuidedPolicyModel(cfg, stats), AnalyticalFKModel(embodiment=ARX_LIFT),
                                      RefinerConfig(num_candidates=4), instruction="open")
obs = {"head_rgb": np.zeros((16, 16, 3), np.uint8), "wrist_rgb": np.zeros((16, 16, 3), np.uint8),
       "state": np.zeros(S, np.float32)}
obs["state"][21] = 1.0  # unit quaternion of the EE pose
action, _ = policy.predict(obs)
assert action.shape == (A,) and "gymnasium" not in [m.split(".")[0] for m in sys.modules if sys.modules[m]]
print(len(dt_gym.ENV_IDS) > 10, policy.last_diagnostics["scores"].shape)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "(1,", "4)"]
