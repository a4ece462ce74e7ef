"""The budget curve's bookkeeping: snapshot discovery, its tables, and the rule that picks the shipped snapshot."""

import pytest

from dt_gym.experiments.budget_curve import select_snapshot, selection_table, snapshots, tables

TASKS = ("dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


def cell(policy, step, task, wins, n=30, seed=300_000):
    per = [{"seed": seed + i, "success": i < wins, "failure": "" if i < wins else "missed handle"} for i in range(n)]
    return {"policy": policy, "step": step, "env_id": task, "episodes": n, "successes": wins, "samples": step * 64,
            "failures": {"missed handle": n - wins} if wins < n else {}, "per_episode": per}


def test_snapshots_lists_the_saved_steps_in_order_and_names_missing_ones(tmp_path):
    for step in (3000, 12000, 6000):
        (tmp_path / f"step_{step}").mkdir()
        (tmp_path / f"step_{step}" / "config.json").write_text("{}")
    (tmp_path / "step_9000").mkdir()  # an interrupted save without a config is not a snapshot
    assert list(snapshots(tmp_path)) == [3000, 6000, 12000]
    assert list(snapshots(tmp_path, [6000])) == [6000]
    with pytest.raises(FileNotFoundError, match=r"9000"):
        snapshots(tmp_path, [9000])


def test_the_last_snapshot_is_kept_when_an_earlier_one_is_better_only_by_noise():
    # 2 more successes on one task of 30 episodes: not significant, the last (most trained) one ships
    cells = [cell("p", 3000, TASKS[0], 14), cell("p", 3000, TASKS[1], 27),
             cell("p", 6000, TASKS[0], 12), cell("p", 6000, TASKS[1], 27)]
    chosen, report = select_snapshot(cells, "p")
    assert chosen == 6000
    assert report[3000]["successes"] == 41 and report[3000]["better"] == [] and report[6000]["p"][TASKS[0]] == 1.0
    assert "| p | 6000 | 39 |" in selection_table(cells) and "**yes**" in selection_table(cells).splitlines()[-1]


def test_an_earlier_snapshot_wins_when_significantly_better_and_never_worse():
    cells = [cell("p", 3000, TASKS[0], 20), cell("p", 3000, TASKS[1], 27),
             cell("p", 6000, TASKS[0], 5), cell("p", 6000, TASKS[1], 27)]
    chosen, report = select_snapshot(cells, "p")
    assert chosen == 3000 and report[3000]["better"] == [TASKS[0]] and report[3000]["p"][TASKS[0]] < 0.05
    # better on one task but significantly worse on the other: the last one stays
    cells[1] = cell("p", 3000, TASKS[1], 10)
    chosen, report = select_snapshot(cells, "p")
    assert chosen == 6000 and report[3000]["worse"] == [TASKS[1]]


def test_snapshots_on_other_seeds_or_tasks_do_not_compete_and_tables_list_every_cell():
    cells = [cell("p", 3000, TASKS[0], 25, seed=100_000), cell("p", 3000, TASKS[1], 30),
             cell("p", 6000, TASKS[0], 5), cell("p", 6000, TASKS[1], 20)]
    chosen, report = select_snapshot(cells, "p")
    assert chosen == 6000 and list(report) == [6000]
    with pytest.raises(ValueError, match="policy 'q'"):
        select_snapshot(cells, "q")
    md = tables(cells)
    assert "| p | ArxLift-OpenDrawer-v0 | 6000 | 384,000 | 16.7% [7.3, 33.6] (5/30) | missed handle 25 |" in md
    assert len(md.splitlines()) == 2 + len(cells)


def test_the_cli_resumes_through_its_cell_store_and_refuses_a_retrained_snapshot(tmp_path, monkeypatch):
    import dt_gym.experiments.budget_curve as bc

    snap = tmp_path / "run" / "policy_traj" / "step_100"
    snap.mkdir(parents=True)
    (snap / "config.json").write_text('{"v": 1}')
    calls = []

    def fake_eval(sdir, task, episodes, seed):
        calls.append((task, episodes, seed))
        return cell("policy_traj", 100, task, 1, n=episodes, seed=seed)

    monkeypatch.setattr(bc, "evaluate_cell", fake_eval)
    argv = ["--run", str(tmp_path / "run"), "--policies", "policy_traj", "--tasks", *TASKS, "--episodes", "3",
            "--out", str(tmp_path / "out")]
    assert bc.main(argv) == 0
    assert calls == [(TASKS[0], 3, 300_000), (TASKS[1], 3, 300_000)]
    assert (tmp_path / "out" / "budget_curve.md").is_file() and (tmp_path / "out" / "budget_curve.png").is_file()
    assert bc.main(argv) == 0 and len(calls) == 2  # resumed: nothing evaluated twice
    (snap / "config.json").write_text('{"v": 2}')  # retrained into the same folder
    with pytest.raises(ValueError, match="use another --out"):
        bc.main(argv)
    with pytest.raises(ValueError, match="seed"):
        bc.main(argv + ["--seed", "300100"])
