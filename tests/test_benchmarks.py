"""The refiner benchmark runs on the shipped checkpoints and reports every N and the batching comparison.

Timings are not asserted (they belong to the benchmark, not to a unit test); the structure is."""

import importlib
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_refiner_reports_each_n_and_batching(capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_refiner", None)
    res = importlib.import_module("bench_refiner").main(["--ns", "1", "8", "--batch-envs", "2", "--repeats", "1",
                                                         "--warmup", "0"])
    out = capsys.readouterr().out
    assert set(res["refine_ms"]) == {1, 8} and all(v > 0 for v in res["refine_ms"].values())
    assert res["policy_ms"] > 0 and res["world_model_ms"] > 0 and res["batched_ms"] > 0 and res["single_ms"] > 0
    assert "| 8 |" in out and "2 envs: one batched refine" in out
