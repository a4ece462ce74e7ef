"""Per-episode randomness: an episode's record (outcome, steps, the digest of every action it executed) is the same
whether it ran alone, beside other episodes in a vector env, in another shard of the seeds or in another order."""

import numpy as np
import pytest
import torch
from tiny_models import ENV, IMG, tiny_policy_model

import dt_gym  # noqa: F401
from dt_gym.embodiment import ARX_LIFT
from dt_gym.evaluation.closed_loop import evaluate_variant
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig
from dt_gym.seeding import derive_seed, randn, replan_generator

pytestmark = pytest.mark.usefixtures("one_thread")
KWARGS = {"image_size": IMG, "max_episode_steps": 24}


def _records(results):
    return [(e.seed, e.success, e.steps, e.replans, e.actions_digest) for r in results for e in r.episodes]


@pytest.fixture(scope="module")
def policy():
    # policy samples scored by consensus over FK predictions: both the policy stream and the refiner's draw
    return DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT),
                                 RefinerConfig(num_candidates=4, seed=3), execute=8)


def test_an_episode_is_the_same_alone_in_a_vector_env_in_shards_and_in_any_order(policy):
    serial = _records([evaluate_variant(policy, ENV, 5, 100, 1, KWARGS, progress=False)])
    assert len({r[-1] for r in serial}) == 5  # five different episodes (the digests are not trivially equal)
    vector = _records([evaluate_variant(policy, ENV, 5, 100, 3, KWARGS, progress=False)])
    later_first = [evaluate_variant(policy, ENV, 3, 102, 2, KWARGS, progress=False),
                   evaluate_variant(policy, ENV, 2, 100, 1, KWARGS, progress=False)]
    shards = sorted(_records(later_first))
    assert vector == serial
    assert shards == serial


def test_the_run_seed_and_the_episode_seed_both_change_the_noise(policy):
    a = _records([evaluate_variant(policy, ENV, 2, 100, 1, KWARGS, progress=False)])
    other = DreamTrajectoryPolicy(policy.model, policy.world_model, RefinerConfig(num_candidates=4, seed=3),
                                  seed=1)
    b = _records([evaluate_variant(other, ENV, 2, 100, 1, KWARGS, progress=False)])
    assert [r[-1] for r in a] != [r[-1] for r in b]  # another run seed: other policy noise
    assert a[0][-1] != a[1][-1]


def test_derived_seeds_are_stable_and_separate_their_parts():
    # pinned: every documented per-episode result depends on this derivation staying the same
    assert derive_seed(0, 100000, 0, "policy") == 5867741557737133738
    assert derive_seed(1, 23) != derive_seed(12, 3) and derive_seed(2**40, "x") != derive_seed(0, "x")
    with pytest.raises(ValueError, match=">= 0"):
        derive_seed(-1)
    with pytest.raises(TypeError):
        derive_seed(1.5)


def test_per_row_draws_do_not_depend_on_the_other_rows():
    gens = lambda seeds: [replan_generator(0, s, 0, "policy") for s in seeds]  # noqa: E731
    together = randn((3 * 2, 4), gens([7, 8, 9]))
    alone = randn((2, 4), gens([8]))
    torch.testing.assert_close(together[2:4], alone, rtol=0, atol=0)
    with pytest.raises(ValueError, match="multiple of 3"):
        randn((4, 2), gens([1, 2, 3]))


def test_batched_and_row_by_row_planning_agree_to_rounding(policy):
    """``batch_inference=False`` (eval's default) plans row by row; both give the same chunks up to float
    rounding, with the same diagnostics shapes."""
    import gymnasium as gym

    env = gym.make(ENV, image_size=IMG)
    obs, info = env.reset(seed=0)
    env.close()
    batch = {k: np.stack([v, v, v]) for k, v in obs.items()}
    outs = {}
    for batched in (True, False):
        policy.batch_inference = batched
        policy.reset(seed=5)
        outs[batched] = policy.predict_chunk(batch, instruction=info["instruction"])[0]
        assert policy.last_diagnostics["scores"].shape == (3, 4)
        assert policy.last_diagnostics["proposal"].shape == (3, 16, 11)
    policy.batch_inference = True
    np.testing.assert_allclose(outs[True], outs[False], atol=1e-4)
    # three envs, same observation, three episode streams: three different chunks
    assert not np.allclose(outs[False][0], outs[False][1])
