"""The experiment harness: flags from an Args dataclass, one cell store per output directory (resume, refuse
another configuration, merge), atomic outputs; the ablation runs on it."""

import json
from dataclasses import dataclass

import numpy as np
import pytest
from tiny_models import ENV, IMG, tiny_policy_model

import dt_gym.evaluation.closed_loop as closed_loop
from dt_gym.experiments import ablation
from dt_gym.experiments.cell_store import StoreMismatch
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

pytestmark = pytest.mark.usefixtures("one_thread")


@dataclass
class _Args(ExperimentArgs):
    out: str = "runs/x"  # where it goes
    variants: tuple[str, ...] = ("traj", "dt")  # the variants
    strict: bool = False  # a switch


def test_flags_come_from_the_args_dataclass_with_its_defaults_and_checks(capsys):
    args = parse_experiment_args(_Args, ["--episodes", "3", "--variants", "dt", "--strict"], prog="t")
    assert (args.episodes, args.variants, args.strict, args.seed, args.out) == (3, ("dt",), True, 300_000, "runs/x")
    assert parse_experiment_args(_Args, [], prog="t") == _Args()
    with pytest.raises(SystemExit) as e:
        parse_experiment_args(_Args, ["--episodes", "0"], prog="t")
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "episodes must be >= 1, got 0" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(TypeError, match="not an ExperimentArgs"):
        parse_experiment_args(dict, [], prog="t")


def test_a_list_flag_with_a_default_stays_non_empty_one_defaulting_to_empty_may_be_empty():
    @dataclass
    class _Lists(ExperimentArgs):
        tasks: tuple[str, ...] = ("a", "b")  # needs at least one
        only: tuple[int, ...] = ()  # empty: all

    assert _Lists(only=()).only == ()
    with pytest.raises(ValueError, match=r"tasks must not be empty \(default: a b\)"):
        _Lists(tasks=())


def test_help_reads_each_fields_comment_including_the_base_class_ones(capsys):
    with pytest.raises(SystemExit):
        parse_experiment_args(_Args, ["--help"], prog="t")
    out = capsys.readouterr().out
    assert "where it goes" in out and "torch CPU threads" in out and "episodes (seeds) per cell" in out


def test_outputs_are_written_whole_and_the_figure_gets_a_png_path(tmp_path):
    output = ExperimentOutput(tmp_path / "o", "study")

    def draw(path):
        assert path.suffix == ".png"
        path.write_bytes(b"png")

    written = output.write({"a": 1}, "| x |", draw)
    assert [p.name for p in written] == ["study.json", "study.md", "study.png"]
    assert json.loads(output.path(".json").read_text()) == {"a": 1}
    assert output.path(".md").read_text() == "| x |\n" and output.path(".png").read_bytes() == b"png"

    def broken(path):
        path.write_bytes(b"half")
        raise RuntimeError("drawing failed")

    with pytest.raises(RuntimeError):
        output.write(figure=broken)
    assert output.path(".png").read_bytes() == b"png"  # the old figure stays, no temporary file is left
    assert sorted(p.name for p in output.out.iterdir()) == ["study.json", "study.md", "study.png"]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    root = tmp_path_factory.mktemp("bundle")
    tiny_policy_model().save_pretrained(root / "policy_traj")
    return root


def _run(bundle, out, seed=100, episodes=2):
    return ablation.run_ablation(str(bundle), {ENV: "Open drawer"}, ["traj"], episodes, 1, out, seed=seed,
                                 num_envs=1, env_kwargs={"max_episode_steps": 16, "image_size": IMG})


def test_ablation_resumes_from_its_cells_and_refuses_another_configuration(bundle, tmp_path, monkeypatch):
    out = tmp_path / "abl"
    first = _run(bundle, out)
    assert [(r["env_id"], r["variant"], r["episodes"]) for r in first] == [(ENV, "traj", 2)]
    assert (out / "cells" / "ArxLift-OpenDrawer-v0_traj.json").is_file()
    assert json.loads((out / "ablation.json").read_text())["results"] == first
    assert (out / "ablation.md").is_file() and (out / "ablation.png").is_file()

    def no_work(*a, **k):
        raise AssertionError("a finished cell was evaluated again")

    monkeypatch.setattr(closed_loop, "evaluate_variant", no_work)
    assert _run(bundle, out) == first  # resumed: nothing re-run
    with pytest.raises(StoreMismatch, match="seed"):
        _run(bundle, out, seed=200)  # other seeds never pool with these cells
    with pytest.raises(ValueError, match="holds 2 episodes, this run asks 3"):
        _run(bundle, out, episodes=3)


def test_ablation_takes_over_a_directory_from_before_the_cell_store_and_merges_parts(bundle, tmp_path):
    a = tmp_path / "a"
    rec = _run(bundle, a)[0]
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    other = dict(rec, variant="dt", successes=0)
    (legacy / "ablation.json").write_text(json.dumps({"results": [other]}))
    merged = ablation.merge(tmp_path / "m", [str(a), str(legacy)], {ENV: "Open drawer"})
    assert sorted(r["variant"] for r in merged) == ["dt", "traj"]
    assert "Open drawer" in (tmp_path / "m" / "ablation.md").read_text()
    with pytest.raises(FileNotFoundError, match="no cells"):
        ablation.merge(tmp_path / "m2", [str(tmp_path / "nothing")], {})


def test_sensitivity_runs_the_papers_rule_at_each_setting_once_and_resumes(bundle, tmp_path, monkeypatch):
    from tiny_models import tiny_world_model

    from dt_gym.evaluation.closed_loop import EpisodeResult, VariantResult
    from dt_gym.experiments import sensitivity

    tiny_world_model().save_pretrained(bundle / "world_model")
    seen = []

    def fake_eval(policy, task, episodes, seed, num_envs, env_kwargs):
        rc = policy.refiner_config
        seen.append((rc.num_candidates, rc.sigma, rc.source, rc.lam))
        eps = [EpisodeResult(seed + i, i == 0, 10, 2) for i in range(episodes)]
        return VariantResult(task, "x", eps, {"policy": 1.0, "world_model": 2.0, "refiner": 0.5})

    monkeypatch.setattr(closed_loop, "evaluate_variant", fake_eval)
    argv = ["--bundle", str(bundle), "--task", ENV, "--episodes", "2", "--candidates", "1", "30", "--sigmas", "0.02",
            "--out", str(tmp_path / "s")]
    assert sensitivity.main(argv) == 0
    assert [s[:2] for s in seen] == [(1, 0.05), (30, 0.05), (30, 0.02)]
    # each with the paper's rule (AR(1) perturbations, plan weight 0.5), not dt_gym's default policy samples
    assert all(s[2] == "perturb" and s[3] == 0.5 for s in seen)
    rows = json.loads((tmp_path / "s" / "sensitivity.json").read_text())["rows"]
    assert [len(r["per_episode"]) for r in rows] == [2, 2, 2]
    assert sensitivity.main(argv) == 0 and len(seen) == 3  # resumed from its cells


def test_plan_execution_keeps_one_cell_per_task_and_controller_and_resumes_from_them(bundle, tmp_path, monkeypatch):
    from dt_gym.experiments import plan_execution

    out = tmp_path / "pe"
    argv = ["--tasks", ENV, "--episodes", "1", "--seed", "300000", "--bundle", str(bundle), "--max-steps", "16",
            "--out", str(out)]
    assert plan_execution.main(argv) == 0
    cells = sorted(p.name for p in (out / "cells").glob("*.json"))
    task = ENV.split("/")[-1]
    assert cells == [f"{task}__chunk.json", f"{task}__plan.json"]
    first = json.loads((out / "plan_execution.json").read_text())["results"]
    assert [r["controller"] for r in first] == ["chunk", "plan"] and all(len(r["episodes"]) == 1 for r in first)

    def must_not_run(*a, **kw):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(plan_execution, "run_controller", must_not_run)
    assert plan_execution.main(argv) == 0  # resumed from the cells
    assert json.loads((out / "plan_execution.json").read_text())["results"] == first
    with pytest.raises(StoreMismatch, match="max_steps"):
        plan_execution.main([*argv[:-4], "--max-steps", "8", "--out", str(out)])


def test_label_noise_stores_each_tasks_errors_as_arrays_and_resumes(tmp_path, monkeypatch):
    from dt_gym.experiments import label_noise

    out = tmp_path / "ln"
    argv = ["--tasks", ENV, "--episodes", "1", "--out", str(out)]
    assert label_noise.main(argv) == 0
    (row,) = json.loads((out / "label_noise.json").read_text())["rows"]
    errors = np.load(out / "cells" / f"{ENV.split('/')[-1]}.npz")["errors_m"]
    assert errors.ndim == 2 and errors.shape == (row["chunks"], 16) and np.isfinite(errors).all()
    assert row["ade_mm"] == pytest.approx(1e3 * errors.mean(), abs=1e-3) and row["ade_mm"] > 0
    monkeypatch.setattr(label_noise, "label_noise", lambda *a, **kw: pytest.fail("a finished task was run again"))
    assert label_noise.main(argv) == 0
    assert json.loads((out / "label_noise.json").read_text())["rows"] == [row]


def test_label_consistency_keeps_one_cell_per_task_with_both_recording_modes(tmp_path, monkeypatch):
    from dt_gym.experiments import label_consistency

    out = tmp_path / "lc"
    argv = ["--tasks", ENV, "--episodes", "1", "--out", str(out)]
    assert label_consistency.main(argv) == 0
    rows = json.loads((out / "label_consistency.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["cut", "past_success"] and all(r["windows"] > 0 for r in rows)
    assert (out / "cells" / f"{ENV.split('/')[-1]}.json").is_file()
    monkeypatch.setattr(label_consistency, "run", lambda *a, **kw: pytest.fail("a finished task was run again"))
    assert label_consistency.main(argv) == 0
    assert json.loads((out / "label_consistency.json").read_text())["rows"] == rows
    assert label_consistency.to_markdown(rows) == (out / "label_consistency.md").read_text()


def test_headroom_runs_one_cell_per_episode_and_more_episodes_extend_the_store(bundle, tmp_path, monkeypatch):
    from tiny_models import tiny_world_model

    from dt_gym.experiments import headroom

    tiny_world_model().save_pretrained(bundle / "world_model")
    out = tmp_path / "h"
    argv = ["--task", ENV, "--bundle", str(bundle), "--decisions", "0", "8", "--candidates", "2", "--max-steps", "16",
            "--seed", "300000", "--out", str(out)]
    assert headroom.main([*argv, "--episodes", "2"]) == 0
    records = json.loads((out / "headroom.json").read_text())["records"]
    assert sorted({(r["seed"], r["t"]) for r in records}) == [(s, t) for s in (300000, 300001) for t in (0, 8)]
    with np.load(out / "decisions.npz") as d:
        assert d["outcomes"].shape == (4, 2) and d["candidates"].shape[:2] == (4, 2)
    ran, real = [], headroom.run_headroom

    def spy(task, episodes, seed, *a, **kw):
        ran.append(seed)
        return real(task, episodes, seed, *a, **kw)

    monkeypatch.setattr(headroom, "run_headroom", spy)
    assert headroom.main([*argv, "--episodes", "3"]) == 0
    assert ran == [300002]  # the two finished episodes come from their cells
    with np.load(out / "decisions.npz") as d:
        assert d["outcomes"].shape == (6, 2)
    with pytest.raises(StoreMismatch, match="decisions"):
        headroom.main([*argv, "--episodes", "1", "--decisions", "0"])
    # rescoring the saved decisions offline: one cell per input file, redone only when the file changes
    from dt_gym.experiments import rescore

    rs = ["--runs", str(out), "--out", str(tmp_path / "r")]
    assert rescore.main(rs) == 0
    rows = json.loads((tmp_path / "r" / "rescore.json").read_text())["rows"]
    assert {r["decisions"] for r in rows} == {6} and rows[0]["name"] == "proposal"
    assert rows[0]["picked_success_rate"] == rows[0]["proposal_rate"]
    monkeypatch.setattr(rescore, "rescore", lambda *a, **kw: pytest.fail("an unchanged input was rescored"))
    assert rescore.main(rs) == 0
    assert json.loads((tmp_path / "r" / "rescore.json").read_text())["rows"] == rows


def test_relabel_check_keeps_one_cell_per_env_id_and_resumes(tmp_path, monkeypatch):
    from dt_gym.experiments import relabel_check

    out = tmp_path / "rc"
    argv = ["--ids", ENV, "--episodes", "1", "--out", str(out)]
    assert relabel_check.main(argv) == 0
    report = json.loads((out / "relabel_check.json").read_text())
    (ag,) = report["agreement"]
    assert ag["steps"] > 0 and 0.0 <= ag["grip"] <= 1.0
    assert len(report["recovery"][ENV]["episodes_detail"]) == 1
    monkeypatch.setattr(relabel_check, "agreement", lambda *a, **kw: pytest.fail("a finished env id was run again"))
    assert relabel_check.main(argv) == 0
    assert json.loads((out / "relabel_check.json").read_text())["recovery"] == report["recovery"]
    with pytest.raises(SystemExit):  # k_max below k_min: one usage line
        relabel_check.main([*argv, "--k-min", "60"])


def test_relabel_check_waits_for_an_env_id_another_process_is_running(tmp_path, monkeypatch):
    from dt_gym.experiments import relabel_check
    from dt_gym.experiments.cell_store import CellStore

    busy, real_run = {"dt_gym_ArxLift-CloseDrawer-v0"}, CellStore.run

    def run(self, key, work):  # the first call finds the cell claimed by another process
        if key in busy:
            busy.discard(key)
            return None
        return real_run(self, key, work)

    monkeypatch.setattr(CellStore, "run", run)
    out = tmp_path / "rc"
    ids = [ENV, "dt_gym/ArxLift-CloseDrawer-v0"]
    assert relabel_check.main(["--ids", *ids, "--episodes", "1", "--out", str(out)]) == 0
    report = json.loads((out / "relabel_check.json").read_text())
    assert [a["env_id"] for a in report["agreement"]] == ids and set(report["recovery"]) == set(ids)


def test_efficiency_measures_every_row_in_one_run(tmp_path):
    from dt_gym.experiments import efficiency

    out = tmp_path / "e"
    argv = ["--presets", "small", "--repeats", "1", "--candidates", "2", "--image-size", "32", "--out", str(out)]
    assert efficiency.main(argv) == 0
    data = json.loads((out / "efficiency.json").read_text())
    assert data["rows"] and all(r["preset"] == "small" for r in data["rows"])
    assert not (out / "cells").exists()  # timings are never resumed from another run's load
    assert (out / "efficiency.md").read_text().startswith("|")


def test_precision_curves_keeps_one_cell_per_training_run_and_plots_from_the_cells(tmp_path, monkeypatch):
    from dt_gym.experiments import precision_curves

    (tmp_path / "rep" / "data").mkdir(parents=True)
    (tmp_path / "rep" / "data" / "demos_x.h5").write_bytes(b"")
    trained = []

    def fake_train(kind, data, out, precision, steps, val_every, threads, gelu="none"):
        # stands in for a real training run: writes the validation history a run writes
        trained.append((kind, precision, gelu))
        out.mkdir(parents=True)
        loss = {"fp32": 1.0, "bf16": 1.1}[precision]
        (out / "metrics.jsonl").write_text("\n".join(json.dumps(
            {"step": s, "val_loss": loss / s, "train_loss": loss / s, "seconds": float(s)}) for s in (1, 2)))

    monkeypatch.setattr(precision_curves, "_train", fake_train)
    argv = ["--run", str(tmp_path / "rep"), "--steps", "2", "--val-every", "1", "--out", str(tmp_path / "pc")]
    assert precision_curves.main(argv) == 0
    assert sorted(trained) == [("policy", "bf16", "none"), ("policy", "fp32", "none"), ("policy", "fp32", "tanh"),
                               ("world_model", "bf16", "none"), ("world_model", "fp32", "none")]
    summary = json.loads((tmp_path / "pc" / "precision_curves.json").read_text())
    assert summary["policy"]["bf16"]["final_val_loss"] == pytest.approx(0.55)
    assert set(summary["world_model"]) == {"fp32", "bf16"} and (tmp_path / "pc" / "precision_curves.png").is_file()
    trained.clear()
    assert precision_curves.main(argv) == 0 and trained == []  # every run comes from its cell
    with pytest.raises(FileNotFoundError, match="demos_"):
        precision_curves.main(["--run", str(tmp_path / "none"), "--out", str(tmp_path / "pc2")])


def test_world_models_trains_each_architecture_once_and_resumes_from_the_cells(tmp_path, monkeypatch):
    import dt_gym.training.train_world_model as twm
    from dt_gym.experiments import world_models

    run = tmp_path / "rep"
    run.mkdir()
    (run / "reproduce_summary.json").write_text(json.dumps(
        {"wm_data": ["wm.h5"], "demos": ["d.h5"], "heldout": ["h.h5"],
         "scale": {"wm_steps": 3, "wm_batch": 4, "val_every": 1}}))
    trained, evaluated = [], []

    def fake_train(files, out, arch, preset, cfg, overwrite=False, **kw):
        # stands in for a training run: leaves the summary a finished run leaves
        trained.append((arch, cfg.steps))
        out.mkdir(parents=True)
        (out / "train_summary.json").write_text(json.dumps({"arch": arch}))

    def fake_eval(models, heldout, windows, out):
        evaluated.append((tuple(models), tuple(heldout), windows))
        return {"summary": {m: {"xyz_ade": 0.01} for m in models}}

    monkeypatch.setattr(twm, "train_world_model", fake_train)
    monkeypatch.setattr(world_models, "_evaluate", fake_eval)
    argv = ["architectures", "--run", str(run), "--windows", "8", "--out", str(tmp_path / "wm")]
    assert world_models.main(argv) == 0
    assert [a for a, _ in trained] == ["diffusion", "transformer", "cross_attention", "gru"]
    assert {s for _, s in trained} == {3}  # the run's own world-model budget
    assert evaluated[0][0][0] == "fk" and len(evaluated[0][0]) == 5 and evaluated[0][1:] == (("h.h5",), 8)
    trained.clear()
    evaluated.clear()
    assert world_models.main(argv) == 0 and trained == [] and evaluated == []
    with pytest.raises(StoreMismatch, match="windows"):
        world_models.main([*argv[:-4], "--windows", "16", "--out", str(tmp_path / "wm")])


def test_eval_renders_at_the_policys_camera_size_unless_told_otherwise(bundle, tmp_path):
    from dt_gym.bundle import resolve_bundle
    from dt_gym.cli_args import UsageError
    from dt_gym.evaluation.eval_cli import camera_kwargs

    b = resolve_bundle(str(bundle))
    assert camera_kwargs(b, ENV, {}, ["traj"]) == {"image_size": IMG}  # the env's default (96) is not the policy's
    assert camera_kwargs(b, ENV, {"max_episode_steps": 5}, ["traj"]) == {"max_episode_steps": 5, "image_size": IMG}
    assert camera_kwargs(b, ENV, {"image_size": 48}, ["traj"]) == {"image_size": 48}  # the user's wins
    other = tiny_policy_model()
    other.config.image_size = (48, 48)
    other.save_pretrained(tmp_path / "ao")
    two = resolve_bundle(str(bundle), action_only=str(tmp_path / "ao"))
    with pytest.raises(UsageError, match="the policies see"):
        camera_kwargs(two, ENV, {}, ["traj", "action_only"])
