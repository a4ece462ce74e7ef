"""The refiner benchmark runs on the shipped checkpoints and reports every source and N, one env and batched.

Timings are not asserted (they belong to the benchmark, not to a unit test); the structure is."""

import importlib
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_refiner_reports_each_source_and_n(capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("bench_refiner", None)
    res = importlib.import_module("bench_refiner").main(["--ns", "4", "8", "--batch-envs", "2", "--repeats", "1",
                                                         "--warmup", "0", "--sample-steps", "2"])
    out = capsys.readouterr().out
    labels = {k.rsplit(" N=", 1)[0] for k in res["rows"]}
    assert labels == {"perturb", "policy K=10", "policy K=2", "policy K=10 bf16", "policy K=2 bf16", "renoise s=0.5",
                      "renoise s=0.5 bf16", "cem x3"}
    assert {k.rsplit(" N=", 1)[1] for k in res["rows"]} == {"4", "8"}
    assert res["policy_ms"] > 0 and all(r["one_env_ms"] > 0 and r["batched_ms"] > 0 for r in res["rows"].values())
    assert "| policy K=2 | 8 |" in out and "2 envs in one call" in out
