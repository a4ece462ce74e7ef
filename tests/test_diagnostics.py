"""The refinement diagnostics compute what they claim: offline re-scoring, the headroom table, label consistency."""

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("one_thread")


def _decisions(tmp_path):
    """Two decisions of 3 candidates (H=4, A=2): predictions on a line at x = 0, 0.01, 0.03 m (candidate 1 is the
    medoid), the plan on candidate 2's prediction, and only candidate 1 succeeding."""
    H, A, N = 4, 2, 3
    pred = np.zeros((N, H, 7), np.float32)
    pred[..., 3] = 1.0
    for i, x in enumerate((0.0, 0.01, 0.03)):
        pred[i, :, 0] = x
    one = {"candidates": np.stack([np.full((H, A), 0.1 * i, np.float32) for i in range(N)]), "predicted": pred,
           "plan": pred[2].copy(), "outcomes": np.array([False, True, False]), "prev": np.zeros(A, np.float32),
           "prev_valid": np.array(False), "remainder": np.zeros((H, A), np.float32),
           "remainder_mask": np.zeros(H, bool), "value": np.array([0.9, 0.1, 0.2], np.float32)}
    np.savez(tmp_path / "decisions.npz", **{k: np.stack([v, v]) for k, v in one.items()})
    return str(tmp_path)


def test_rescore_scores_saved_decisions_like_the_refiner(tmp_path):
    from dt_gym.experiments.rescore import rescore

    run = _decisions(tmp_path)
    configs = [{"name": "proposal"}, {"name": "consensus", "w_consensus": 1.0}, {"name": "plan", "lam": 1.0},
               {"name": "value", "w_value": 1.0},
               {"name": "consensus_margin", "w_consensus": 1.0, "rule": "margin", "margin": 0.05}]
    rows = {r["name"]: r for r in rescore([run], configs)}
    assert rows["proposal"]["picked_success_rate"] == 0.0 and rows["proposal"]["left_proposal"] == 0.0
    assert rows["consensus"]["picked_success_rate"] == 1.0  # the medoid is candidate 1, the one that succeeds
    assert rows["plan"]["picked_success_rate"] == 0.0 and rows["plan"]["left_proposal"] == 1.0  # candidate 2
    assert rows["value"]["picked_success_rate"] == 0.0 and rows["value"]["left_proposal"] == 0.0  # 0.9 on cand 0
    # the medoid wins by 0.01 m of mean distance, less than the 0.05 margin: the proposal is kept
    assert rows["consensus_margin"]["left_proposal"] == 0.0
    assert {r["best_rate"] for r in rows.values()} == {1.0} and {r["decisions"] for r in rows.values()} == {2}


def test_rescore_names_a_missing_run(tmp_path):
    from dt_gym.experiments.rescore import rescore

    with pytest.raises(FileNotFoundError, match="decisions.npz"):
        rescore([str(tmp_path)])


def test_headroom_table_counts_proposal_any_and_picks():
    from dt_gym.experiments.headroom import summarize

    records = [{"t": 0, "proposal": True, "any": True, "random": 0.5, "pick_consensus": False},
               {"t": 0, "proposal": False, "any": True, "random": 0.25, "pick_consensus": True},
               {"t": 8, "proposal": False, "any": False, "random": 0.0, "pick_consensus": False}]
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in summarize(records).splitlines()[2:]}
    assert rows["0"][0] == "2" and rows["0"][1].endswith("(1/2)") and rows["0"][2].endswith("(2/2)")
    assert rows["0"][3] == "37.5%" and rows["0"][4].endswith("(1/2)")
    assert rows["all"][0] == "3" and rows["all"][2].endswith("(2/3)") and rows["8"][2].endswith("(0/1)")


def test_padded_action_labels_that_keep_moving_disagree_with_the_frozen_trajectory_label():
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.data.episode import Episode
    from dt_gym.experiments.label_consistency import padded_window_gaps

    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
    base, A = env.unwrapped, env.action_space.shape[0]

    def record(stop_at_end: bool):
        obs, info = env.reset(seed=0)
        snaps, acts, ee, bp = [], [], [info["ee_pose_base"]], [info["base_pose"]]
        for t in range(8):
            snaps.append(base.save_state())
            a = np.zeros(A, np.float32)
            if not (stop_at_end and t >= 4):
                a[3] = 0.5  # d_lift: the lift keeps moving
            _, _, _, _, info = env.step(a)
            acts.append(a)
            ee.append(info["ee_pose_base"])
            bp.append(info["base_pose"])
        ep = Episode(state=np.zeros((9, 1), np.float32), actions=np.stack(acts), ee_pose_base=np.asarray(ee),
                     base_pose=np.asarray(bp), success=np.zeros(8, bool))
        return padded_window_gaps(env, ep, snaps, horizon=4)

    moving, stopped = record(False), record(True)
    env.close()
    assert moving["padded"].tolist() == [1, 2, 3]
    assert np.all(np.diff(moving["gap_m"]) > 0)  # the more steps padded, the further the labels part
    assert np.all(moving["gap_m"] > 1.8 * stopped["gap_m"])


def test_headroom_branches_every_candidate_from_the_same_saved_state():
    from dt_gym.experiments.headroom import run_headroom

    def run():
        return run_headroom("dt_gym/ArxLift-CloseDrawer-v0", episodes=1, seed=300_000, decisions=[0, 8],
                            source="perturb", num_candidates=3, scorers=("consensus", "plan"), progress=False,
                            max_steps=20)

    records, arrays = run()
    assert [r["t"] for r in records] == [0, 8]
    assert arrays["candidates"].shape[:2] == (2, 3) and arrays["outcomes"].shape == (2, 3)
    for r, out in zip(records, arrays["outcomes"]):
        assert r["proposal"] == out[0] and r["any"] == out.any() and r["random"] == out[1:].mean()
        assert set(r["picks"]) == {"consensus", "plan"} and all(0 <= i < 3 for i in r["picks"].values())
        assert r["pick_consensus"] == out[r["picks"]["consensus"]]
    # candidates are AR(1) perturbations of the proposal, not copies; a rerun reproduces everything
    assert not np.allclose(arrays["candidates"][:, 0], arrays["candidates"][:, 1])
    records2, arrays2 = run()
    assert records2 == records and all(np.array_equal(arrays[k], arrays2[k], equal_nan=True) for k in arrays)


def test_the_plan_tracking_controller_reaches_a_nearby_waypoint():
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.geometry import base_to_world

    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
    _, info = env.reset(seed=0)
    expert = env.unwrapped.make_expert()
    goal = base_to_world(np.asarray(info["ee_pose_base"])[None], np.asarray(info["base_pose"])[None])[0]
    goal[:3] += [0.04, 0.0, 0.03]  # 5 cm forward and up, orientation kept
    start = np.linalg.norm(goal[:3] - base_to_world(np.asarray(info["ee_pose_base"])[None],
                                                     np.asarray(info["base_pose"])[None])[0, :3])
    for _ in range(30):
        _, _, _, _, info = env.step(expert.track(info, goal, np.zeros(3), 0.0))
    end = np.linalg.norm(goal[:3] - base_to_world(np.asarray(info["ee_pose_base"])[None],
                                                   np.asarray(info["base_pose"])[None])[0, :3])
    env.close()
    assert start > 0.049 and end < 0.005


def test_plan_execution_runs_both_controllers_on_the_same_seeds():
    from dt_gym.experiments.plan_execution import run_controller

    res = {c: run_controller("dt_gym/ArxLift-OpenDrawer-v0", c, episodes=1, seed=300_000, progress=False,
                             max_steps=16) for c in ("chunk", "plan")}
    for r in res.values():
        assert r["episodes"][0] == {"seed": 300_000, "success": False, "steps": 16}  # too short to open it
        assert r["plan_error"]["count"] == 16  # 2 replans x 8 executed waypoints
    # same plans (same sampling noise), different executions: the errors to the plan differ
    assert res["plan"]["plan_error"]["mean_mm"] != res["chunk"]["plan_error"]["mean_mm"]
    with pytest.raises(ValueError, match="controller"):
        run_controller("dt_gym/ArxLift-OpenDrawer-v0", "ik", 1, 0)


def test_refiner_sweep_pairs_each_configuration_with_the_unrefined_policy_by_seed():
    from dt_gym.experiments.refiner_sweep import refiner_for, sweep_markdown
    from dt_gym.refine import RefinerConfig

    assert refiner_for("unrefined").selection == "original"
    assert refiner_for("default") == RefinerConfig()
    c = refiner_for("policy16_consensus_margin")
    assert (c.source, c.num_candidates, c.w_consensus, c.lam, c.rule) == ("policy", 16, 1.0, 0.0, "margin")
    with pytest.raises(ValueError, match="unknown refiner configuration"):
        refiner_for("nope")

    def cell(config, successes):
        eps = [{"seed": 100 + i, "success": s} for i, s in enumerate(successes)]
        return {"env_id": "dt_gym/ArxLift-OpenDrawer-v0", "config": config, "per_episode": eps[::-1],
                "successes": sum(successes), "episodes": len(successes),
                "success_rate": sum(successes) / len(successes), "timing_ms_per_replan": {"policy": 10.0}}

    # 10 wins and no losses (stored in another order than the baseline): exact McNemar p = 2 / 2**10
    md = sweep_markdown([cell("unrefined", [False] * 10 + [True] * 2), cell("paper", [True] * 12)])
    row = next(line for line in md.splitlines() if "| paper |" in line)
    assert "+10 / -0" in row and "0.002" in row and "(12/12)" in row
    assert "| paper | 100.0% | 1 |" in md


def test_value_ranking_auc_of_a_head_that_separates_successes_from_failures():
    import torch

    from dt_gym.evaluation.world_model_accuracy import ranking_auc, value_ranking

    assert ranking_auc([0.9, 0.8, 0.3, 0.1], [1, 0, 1, 0]) == 0.75
    assert ranking_auc([0.5, 0.5], [1, 0]) == 0.5 and np.isnan(ranking_auc([0.2, 0.4], [1, 1]))
    with pytest.raises(ValueError, match="matching 1-D"):
        ranking_auc([0.1, 0.2], [1])

    class Windows:  # 6 windows; the 3 whose chunk pushes channel 0 forward come from episodes that succeed
        views = ("head",)

        def __getitem__(self, i):
            return {"head": torch.zeros(3, 4, 4), "state": torch.zeros(5), "actions": torch.full((4, 2), i - 2.5),
                    "steps_to_success": 7 if i >= 3 else -1}

    class Head:
        def encode(self, batch):
            assert set(batch) == {"head", "state", "actions"}
            return batch

        def value(self, ctx, cand):  # (B, 1, H, A) -> (B, 1)
            return torch.sigmoid(cand[..., 0].mean(-1) * sign)

    sign = 1.0
    r = value_ranking(Head(), Windows(), np.arange(6), batch_size=4)
    assert r["auc"] == 1.0 and r["windows"] == 6 and r["positive_rate"] == 0.5
    assert r["mean_value_success"] > 0.5 > r["mean_value_failure"]
    sign = -1.0  # a head that ranks backwards
    assert value_ranking(Head(), Windows(), np.arange(6))["auc"] == 0.0


def test_ship_copies_only_the_named_checkpoints(tmp_path, monkeypatch):
    import dt_gym.experiments.reproduce as reproduce

    run = tmp_path / "run"
    for ck in ("policy_traj", "world_model"):
        (run / ck).mkdir(parents=True)
        for f in ("config.json", "model.safetensors", "train_state.pt"):
            (run / ck / f).write_text(ck)
    assets = tmp_path / "assets"
    monkeypatch.setattr(reproduce.resources, "files", lambda package: assets)
    dest = reproduce.ship(run, "arx_lift", ("world_model",))
    assert sorted(p.name for p in (dest / "world_model").iterdir()) == ["config.json", "model.safetensors"]
    assert not (dest / "policy_traj").exists()  # the shipped policies are left alone
    with pytest.raises(FileNotFoundError, match="policy_action_only has no trained checkpoint"):
        reproduce.ship(run, "arx_lift", ("policy_action_only",))
    with pytest.raises(ValueError, match="non-empty subset"):
        reproduce.ship(run, "arx_lift", ("wm",))


def test_the_default_refiner_is_the_configuration_chosen_on_validation_seeds():
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.embodiment import ARX_LIFT
    from dt_gym.experiments.refiner_sweep import refiner_for
    from dt_gym.models.world_models.fk import AnalyticalFKModel
    from dt_gym.refine import RefinerConfig
    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper

    # docs/results.md "Making refinement help": policy8_consensus won the OpenDrawer validation sweep, with its
    # extra samples in bf16 where bf16 is native ("auto": as good on validation, cheaper)
    assert RefinerConfig() == refiner_for("policy8_consensus_bf16").replace(sample_precision="auto")
    assert RefinerConfig().needs_sampler and refiner_for("policy8_consensus").sample_precision == "fp32"
    assert not RefinerConfig().needs_plan and RefinerConfig.paper().needs_plan
    free = RefinerConfig.without_sampler()
    assert (free.source, free.num_candidates, free.w_consensus, free.lam) == ("perturb", 30, 1.0, 0.0)
    wm = AnalyticalFKModel(embodiment=ARX_LIFT)
    base = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)
    assert DTRefineWrapper(base, wm, planner="fk").config == free  # a policy that cannot be sampled again
    sampled = DTRefineWrapper(base, wm, planner="fk", sampler=lambda obs, n: np.zeros((n, 16, 11), np.float32))
    assert sampled.config == RefinerConfig()


def test_sweep_cells_over_disjoint_seed_ranges_pool_and_a_repeated_seed_is_refused():
    from dt_gym.experiments.refiner_sweep import merge_cells

    def cell(seed0, successes):
        return {"env_id": "T", "config": "paper", "successes": sum(successes), "episodes": len(successes),
                "success_rate": 0.0,
                "per_episode": [{"seed": seed0 + i, "success": s} for i, s in enumerate(successes)]}

    (m,) = merge_cells([cell(0, [True, False]), cell(2, [True, True, False])])
    assert (m["successes"], m["episodes"], m["success_rate"]) == (3, 5, 0.6) and len(m["per_episode"]) == 5
    with pytest.raises(ValueError, match="run twice"):
        merge_cells([cell(0, [True, False]), cell(1, [True])])
    other = {**cell(2, [True]), "refiner": {"num_candidates": 30}}
    with pytest.raises(ValueError, match="different RefinerConfigs"):
        merge_cells([cell(0, [True, False]), other])


@pytest.mark.parametrize("name", ["unrefined", "paper", "random_policy8", "policy8_consensus", "oracle_policy8"])
def test_every_sweep_configuration_runs_exactly_as_named(name, tmp_path):
    from tiny_models import tiny_policy_model, tiny_world_model

    from dt_gym.experiments.refiner_sweep import refiner_for
    from dt_gym.policy import DreamTrajectoryPolicy

    tiny_policy_model().save_pretrained(tmp_path / "policy_traj")
    tiny_world_model().save_pretrained(tmp_path / "world_model")
    rc = refiner_for(name)
    policy = DreamTrajectoryPolicy.from_bundle(tmp_path, policy="traj", refiner=name)
    assert policy.refiner_config == rc  # e.g. "random" is not turned into world-model scoring


def test_a_variant_refuses_a_flag_it_would_replace_and_from_bundle_takes_one_form(tmp_path):
    from tiny_models import tiny_policy_model

    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig
    from dt_gym.variants import register_variant, variant_refiner

    base = RefinerConfig(source="policy", num_candidates=8)
    assert variant_refiner("dt_paper", base).source == "perturb"  # the paper's rule has its own source ...
    with pytest.raises(ValueError, match=r"sets source='policy' -> 'perturb'"):
        variant_refiner("dt_paper", base, given=["source"])  # ... so a user's --source is refused, not dropped
    assert variant_refiner("random", base, given=["source", "num_candidates"]).source == "policy"  # kept
    with pytest.raises(ValueError, match="registered already"):
        register_variant("dt", "policy_traj", lambda b: b, "x")
    tiny_policy_model().save_pretrained(tmp_path / "policy_traj")
    with pytest.raises(ValueError, match="not both"):
        DreamTrajectoryPolicy.from_bundle(tmp_path, "traj", policy="traj", refiner=base)
    with pytest.raises(ValueError, match="needs policy="):
        DreamTrajectoryPolicy.from_bundle(tmp_path, "traj", refiner="paper")
    exact = RefinerConfig(source="policy", num_candidates=4, selection="random")
    assert DreamTrajectoryPolicy.from_bundle(tmp_path, policy="traj", refiner=exact).refiner_config == exact


def test_ablation_table_pairs_every_variant_with_the_unrefined_one_by_seed():
    from dt_gym.evaluation.closed_loop import ablation_markdown

    def result(variant, successes, seeds):
        per = [{"seed": s, "success": bool(x), "steps": 1} for s, x in zip(seeds, successes)]
        k = sum(successes)
        return {"env_id": "dt_gym/X-v0", "variant": variant, "episodes": len(per), "successes": k,
                "success_rate": k / len(per), "per_episode": per}

    seeds = list(range(100, 112))
    base = result("traj", [0] * 12, seeds)
    better = result("dt", [1] * 10 + [0] * 2, seeds[::-1])  # stored in another order: paired by seed, not position
    same = result("random", [0] * 12, seeds)
    md = ablation_markdown([base, better, same])
    rows = {line.split(" | ")[0].lstrip("| "): line for line in md.splitlines() if line.startswith("| ")}
    assert "p =" not in rows["DT w/o refiner (trajectory-guided)"]
    assert "(10/12), p = 0.002" in rows["DT (trajectory-guided + world-model refiner)"]  # 10 wins: 2 / 2**10
    assert "(0/12), p = 1 |" in md
    assert "McNemar" in md and "paired by seed" in md
    assert "p =" not in ablation_markdown([better])  # no baseline run: no test
