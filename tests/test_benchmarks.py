"""The refiner benchmark runs on the shipped checkpoints and reports every source and N, one env and batched.

Timings are not asserted (they belong to the benchmark, not to a unit test); the structure is."""

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_refiner_reports_each_source_and_n(capsys, monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_refiner", None)
    res = importlib.import_module("bench_refiner").main(["--ns", "4", "8", "--batch-envs", "2", "--repeats", "2",
                                                         "--warmup", "0", "--sample-steps", "2",
                                                         "--out", str(tmp_path)])
    out = capsys.readouterr().out
    labels = {k.rsplit(" N=", 1)[0] for k in res["rows"]}
    assert labels == {"perturb", "policy K=10", "policy K=2", "policy K=10 bf16", "policy K=2 bf16", "renoise s=0.5",
                      "renoise s=0.5 bf16", "cem x3", "policy K=10 + reference", "policy K=10 bf16 + reference"}
    # the raw pairs are written and are what the medians come from
    stored = json.loads((tmp_path / "bench_refiner.json").read_text())["rows"]
    for name, r in res["rows"].items():
        assert len(stored[name]["pairs_ms"]) == 2
        assert r["per_policy_call"] == pytest.approx(float(np.median([b / a for a, b in stored[name]["pairs_ms"]])))
    assert "| policy K=10 + reference | 8 |" in (tmp_path / "bench_refiner.md").read_text()
    assert {k.rsplit(" N=", 1)[1] for k in res["rows"]} == {"4", "8"}
    assert res["policy_ms"] > 0 and all(r["one_env_ms"] > 0 and r["batched_ms"] > 0 for r in res["rows"].values())
    assert "| policy K=2 | 8 |" in out and "2 envs in one call" in out
    assert 0 < res["bf16_change"]["plan_xyz_mean_mm"] <= res["bf16_change"]["plan_xyz_max_mm"]
    for r in res["rows"].values():  # the paired ratio sits inside its own interquartile range
        assert r["per_policy_call_iqr"][0] <= r["per_policy_call"] <= r["per_policy_call_iqr"][1]


def test_paired_ratio_divides_each_call_by_the_reference_made_just_before(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_refiner", None)
    bench = importlib.import_module("bench_refiner")
    clock = {"t": 0.0, "load": iter([1.0, 1.0, 3.0, 3.0, 2.0])}  # the machine slows down and recovers

    class FakeTime:  # a deterministic clock: each call "takes" its cost times the load of its pair
        @staticmethod
        def perf_counter():
            return clock["t"]

    def work(cost):
        def call():
            clock["t"] += cost * clock["factor"]
        return call

    def reference():
        clock["factor"] = next(clock["load"], 1.0)
        work(0.002)()

    monkeypatch.setattr(bench, "time", FakeTime)
    ms, ratio, q1, q3 = bench.paired_ratio(work(0.006), reference, repeats=5, warmup=0)
    # every pair says 3x although the absolute times tripled under load; the median time sees the load
    assert ratio == pytest.approx(3.0) and q1 == pytest.approx(3.0) and q3 == pytest.approx(3.0)
    assert ms == pytest.approx(12.0)


def test_bench_training_table_gives_the_whole_gain_and_bf16s_share(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_training", None)
    bench = importlib.import_module("bench_training")
    row = lambda ms: {"median_ms": ms, "iqr_ms": [ms - 1, ms + 1]}  # noqa: E731
    results = [{"threads": 1, "rows": {"train policy before": row(600.0), "train policy fp32": row(500.0),
                                       "train policy bf16": row(250.0), "train world_model fp32": row(90.0),
                                       "train world_model bf16": row(60.0)},
                "bf16_drift": {"actions_max_abs": 0.01, "plan_xyz_max_mm": 1.0, "prediction_xyz_max_mm": 1.0,
                               "prediction_xyz_mean_mm": 0.5}}]
    md = bench.markdown(results)
    assert "| 1 | train policy | 600.0 (599-601) | 500.0 (499-501) | 250.0 (249-251) | 2.40x | 2.00x |" in md
    assert "| 1 | train world_model | - | 90.0 (89-91) | 60.0 (59-61) | - | 1.50x |" in md
    # "before" times the tanh GELU and the other policy rows the exact one, whatever the shipped checkpoint has
    from dt_gym.assets import shipped_bundle
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

    shipped = TrajectoryGuidedPolicyModel.from_pretrained(shipped_bundle() / "policy_traj")
    for approximate in ("tanh", "none"):
        model = bench._with_gelu(shipped, approximate)
        assert model.config.gelu == approximate
        assert {m.approximate for m in model.modules() if m.__class__.__name__ == "GELU"} == {approximate}


def test_benchmarks_name_the_bf16_flags_they_ran_under(monkeypatch, tmp_path):
    """A bf16 row is fast on an AMX CPU and 11x slower where bf16 is emulated: every benchmark's machine line says
    which flags the CPU had and what ``auto`` resolved to."""
    import dt_gym.models.precision as precision

    monkeypatch.syspath_prepend(str(BENCH))
    bench = importlib.import_module("bench_world_model")
    info = tmp_path / "cpuinfo"
    try:
        for flags, expect in (("fpu avx2", "none of amx_bf16, avx512_bf16 (precision auto -> fp32)"),
                              ("fpu avx2 amx_bf16", "amx_bf16 (precision auto -> bf16)")):
            info.write_text(f"model name\t: test\nflags\t\t: {flags}\n")
            monkeypatch.setattr(precision, "CPUINFO", str(info))
            precision._native_bf16.cache_clear()
            assert bench.machine_description(torch.device("cpu")).endswith(f"bf16 CPU flags: {expect}")
    finally:
        precision._native_bf16.cache_clear()


def test_the_reproducibility_table_is_what_its_committed_episodes_give(monkeypatch):
    """docs/results/reproducibility: the table in docs/cluster.md comes from these per-episode records."""
    monkeypatch.syspath_prepend(str(BENCH))
    bench = importlib.import_module("reproducibility")
    data = Path(__file__).resolve().parents[1] / "docs" / "results" / "reproducibility"
    res = bench.main(["--runs", str(data)])
    rows = res["rows"]
    assert rows["ray vs serial"]["identical"] == rows["ray vs serial"]["episodes"] == 20
    assert rows["--num-envs 3 vs serial"]["identical"] == 20
    table = (data / "reproducibility.md").read_text()
    for name, r in rows.items():
        assert f"| {name} | {r['episodes']} | {r['identical']} | {r['same_outcome']} |" in table
    speed = res["speed"]
    assert f"{speed['serial_s'] / speed['ray_s']:.2f}x" in table


def test_bench_modular_pairs_every_part_with_an_image_policy_replan(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_modular", None)
    bench = importlib.import_module("bench_modular")
    res = bench.main(["--tasks", "open_drawer", "--repeats", "2", "--warmup", "0", "--out", str(tmp_path / "b.json")])
    assert set(res["rows"]) == {f"open_drawer {p}" for p in bench.PARTS}
    for key, r in res["rows"].items():
        assert len(res["raw_pairs_ms"][key]) == 2 and r["ratio_iqr"][0] <= r["ratio"] <= r["ratio_iqr"][1]
        assert r["ms"] > 0 and r["image_policy_ms"] > 0
    assert json.loads((tmp_path / "b.json").read_text())["raw_pairs_ms"] == res["raw_pairs_ms"]
