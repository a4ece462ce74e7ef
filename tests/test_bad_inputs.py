"""Bad values at construction and bad sampler output at run time: each is one error naming the field or the
sampler, never NaN scores, a silent clip or a raw torch/numpy error."""

import math
import warnings

import numpy as np
import pytest
import torch

from dt_gym.cli import main
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.sampler import CallableSampler
from dt_gym.training.loop import TrainConfig

NAN, INF = math.nan, math.inf
H, A = 16, 11


@pytest.mark.parametrize("field,value", [
    ("eta", NAN), ("rot_weight", INF), ("margin", NAN), ("margin", -INF), ("sigma", NAN), ("quat_tolerance", NAN),
    ("rho", 1.0), ("lam", NAN), ("w_consensus", -1.0), ("w_value", INF), ("temperature", 0.0),
    ("renoise_time", NAN), ("trust_region", NAN), ("num_candidates", True), ("num_candidates", 2.5),
    ("seed", -1), ("score_steps", -1), ("quat_tolerance", 1.0), ("perturb_dims", "abc"), ("perturb_dims", (1.5,)),
])
def test_refiner_config_refuses_non_finite_and_out_of_range_values(field, value):
    with pytest.raises(ValueError, match=rf"RefinerConfig\.{field}"):
        RefinerConfig(**{field: value})


@pytest.mark.parametrize("field,value", [("lr", NAN), ("weight_decay", INF), ("ema_decay", NAN), ("grad_clip", NAN),
                                         ("min_lr_ratio", NAN), ("steps", 2.5)])
def test_train_config_refuses_non_finite_values(field, value):
    with pytest.raises(ValueError, match=rf"TrainConfig\.{field}"):
        TrainConfig(**{field: value})


@pytest.mark.parametrize("flag,value", [("--eta", "nan"), ("--rot-weight", "inf"), ("--margin", "nan"),
                                        ("--refiner-seed", "-1")])
def test_bad_refiner_flags_are_one_line_before_any_work(capsys, tmp_path, flag, value):
    code = main(["eval", "--env", "dt_gym/ArxLift-OpenDrawer-v0", "--episodes", "1", "--out", str(tmp_path / "e"),
                 flag, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "RefinerConfig" in err[0] and "Traceback" not in err[0], err
    assert not (tmp_path / "e" / "results.json").exists()


def _refiner(**changes):
    cfg = RefinerConfig(num_candidates=4, **changes)
    return TrajectoryRefiner(AnalyticalFKModel(embodiment=ARX_LIFT), cfg)


def _obs(B=1):
    return {"state": torch.zeros(B, ARX_LIFT.state_dim)}


def my_policy_samples(obs, n):  # the name errors should quote
    return np.zeros((n, H, A), np.float32)


def _sampler(fn, B=1):
    return CallableSampler(fn, [{"state": np.zeros(ARX_LIFT.state_dim)}] * B)


@pytest.mark.parametrize("bad,match", [
    (lambda obs, n: np.zeros((n, H, A + 1)), r"shape \(1, 3, 16, 12\), expected \(1, 3, 16, 11\)"),
    (lambda obs, n: np.zeros((n + 1, H, A)), r"must return \(3, H, A\) chunks, got \(4, 16, 11\)"),
    (lambda obs, n: np.full((n, H, A), "x"), r"returned <U1 values"),
    (lambda obs, n: np.full((n, H, A), 2.0), r"outside the action bounds \(by up to 1\)"),
    (lambda obs, n: np.full((n, H, A), INF), r"NaN/inf in 3 of 3 samples"),
    (lambda obs, n: np.full((n, H, A), NAN), r"NaN/inf"),
])
def test_a_bad_sample_is_one_error_naming_the_sampler(bad, match):
    bad.__qualname__ = "my_policy_samples"
    with pytest.raises(ValueError, match=match) as e:
        _refiner().refine(_obs(), torch.zeros(1, H, A), sampler=_sampler(bad))
    assert "my_policy_samples" in str(e.value)


def test_nonfinite_fallback_drops_bad_samples_and_never_chooses_them():
    def half_nan(obs, n):
        out = np.full((n, H, A), 0.1, np.float32)
        out[0] = NAN
        return out

    ref = _refiner(nonfinite="fallback")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = ref.refine(_obs(), torch.zeros(1, H, A), sampler=_sampler(half_nan))
    assert torch.isfinite(res.candidates).all() and torch.isfinite(res.actions).all()
    assert ref.nonfinite_count == 1 and any("non-finite samples" in str(w.message) for w in caught)
    all_nan = ref.refine(_obs(), torch.zeros(1, H, A), sampler=_sampler(lambda obs, n: np.full((n, H, A), NAN)))
    torch.testing.assert_close(all_nan.candidates[0, 1:], torch.zeros(3, H, A))  # the proposal fills in


def test_a_sampler_that_is_not_a_function_is_refused_at_construction():
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper

    env = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)
    with pytest.raises(TypeError, match="sampler must be a function"):
        DTRefineWrapper(env, AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk", sampler=42)
    env.close()
    with pytest.raises(TypeError, match="sampler must be a function"):
        CallableSampler(42, [{}])
