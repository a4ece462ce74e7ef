"""What training assumes about the machine and its files: precision chosen from the CPU's flags, a state file that
cannot run code, and saves that a kill or a full disk cannot half-write."""

import errno
import json
import pickle

import pytest
import torch
from training_toys import DictDataset, Linear  # noqa: I001  (tests/ helper)
from training_toys import train_killed_at as _train_killed_at

import dt_gym.models.precision as precision
from dt_gym.checkpoint import read_stats, save_checkpoint
from dt_gym.training.loop import TrainConfig, TrainStateError, load_train_state, save_train_state, train

FLAGS = "fpu vme de pse tsc msr pae mce cx8 apic sep avx avx2 fma avx512f avx512bw"


@pytest.fixture
def cpu_flags(tmp_path, monkeypatch):
    """Pretend the CPU reports the given /proc/cpuinfo flags (the cached hardware answer is cleared around it)."""
    def use(flags: str):
        info = tmp_path / "cpuinfo"
        info.write_text(f"processor\t: 0\nmodel name\t: test CPU\nflags\t\t: {flags}\n\n")
        monkeypatch.setattr(precision, "CPUINFO", str(info))
        precision._native_bf16.cache_clear()

    yield use
    precision._native_bf16.cache_clear()


def test_auto_resolves_to_fp32_on_a_cpu_without_native_bf16(cpu_flags, tmp_path):
    cpu_flags(FLAGS)  # AVX-512 but neither AVX-512 BF16 nor AMX: bf16 would be emulated (11x slower training)
    assert precision.cpu_bf16_flags() == ()
    assert precision.resolve_precision("auto", "cpu") == "fp32"
    assert "none of amx_bf16, avx512_bf16" in precision.describe_precision("auto", "fp32")
    assert TrainConfig().precision == "auto"  # the default asks, it does not assume
    cfg = TrainConfig(steps=4, batch_size=32, val_every=2, image_shift=0)
    res = train(Linear(), DictDataset(), None, cfg, tmp_path, progress=False)
    logged = [json.loads(line)["precision"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert res.precision == "fp32" and logged == ["fp32", "fp32"]
    assert load_train_state(tmp_path / "train_state.pt")["precision"] == "fp32"


@pytest.mark.parametrize("flag", ["amx_bf16", "avx512_bf16"])
def test_auto_resolves_to_bf16_where_the_cpu_computes_it(cpu_flags, flag):
    cpu_flags(f"{FLAGS} {flag}")
    assert precision.cpu_bf16_flags() == (flag,)
    assert precision.resolve_precision("auto", "cpu") == "bf16"
    assert precision.resolve_precision("fp32", "cpu") == "fp32"  # an explicit choice is kept
    assert flag in precision.describe_precision("auto", "bf16")


def test_unreadable_cpuinfo_means_fp32(monkeypatch, tmp_path):
    monkeypatch.setattr(precision, "CPUINFO", str(tmp_path / "absent"))
    precision._native_bf16.cache_clear()
    try:
        assert precision.resolve_precision("auto") == "fp32"
    finally:
        precision._native_bf16.cache_clear()


def test_the_command_line_default_is_auto():
    import argparse

    from dt_gym.training.loop import add_train_arguments, train_config_from_args

    p = argparse.ArgumentParser()
    add_train_arguments(p, steps=10, lr=1e-3, val_every=5)
    assert train_config_from_args(p.parse_args(["--out", "x"])).precision == "auto"
    with pytest.raises(ValueError, match="TrainConfig.precision"):
        TrainConfig(precision="fp16")


class _Payload:
    """Unpickling this runs code: it writes a marker file (what a crafted train_state.pt could do instead)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def test_a_state_file_that_would_run_code_is_refused(tmp_path, capsys):
    cfg = TrainConfig(steps=4, batch_size=32, val_every=2, image_shift=0)
    train(Linear(), DictDataset(), None, cfg, tmp_path, progress=False)
    real = load_train_state(tmp_path / "train_state.pt")  # a real state loads with weights_only=True
    assert real["step"] == 4
    marker = tmp_path / "pwned"
    with open(tmp_path / "train_state.pt", "wb") as f:
        pickle.dump({"model": _Payload(marker)}, f)
    (tmp_path / "train_state.prev.pt").unlink()
    with pytest.raises(TrainStateError, match="no readable training state"):
        train(Linear(), DictDataset(), None, TrainConfig(steps=6, batch_size=32, val_every=2, image_shift=0),
              tmp_path, resume=True, progress=False)
    assert not marker.exists()  # the payload never ran
    assert "could run code" in capsys.readouterr().err
    # torch.save'd payloads are refused the same way
    torch.save({"model": _Payload(marker)}, tmp_path / "train_state.pt")
    with pytest.raises(TrainStateError):
        load_train_state(tmp_path / "train_state.pt")
    assert not marker.exists()


def test_a_kill_during_the_state_save_keeps_the_previous_state(tmp_path, monkeypatch):
    import dt_gym.training.loop as loop

    cfg = TrainConfig(steps=8, batch_size=32, val_every=2, image_shift=0)
    _train_killed_at(4, cfg, tmp_path)
    before = (tmp_path / "train_state.pt").read_bytes()

    real_save = torch.save

    def killed_mid_write(obj, path):  # half a file, then the process "dies"
        real_save(obj, path)
        with open(path, "r+b") as f:
            f.truncate(100)
        raise KeyboardInterrupt

    monkeypatch.setattr(loop.torch, "save", killed_mid_write)
    with pytest.raises(KeyboardInterrupt):
        train(Linear(), DictDataset(), None, cfg, tmp_path, resume=True, progress=False)
    monkeypatch.setattr(loop.torch, "save", real_save)
    assert (tmp_path / "train_state.pt").read_bytes() == before  # untouched, not truncated
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
    res = train(Linear(), DictDataset(), None, cfg, tmp_path, resume=True, progress=False)
    assert res.steps == 8 and [h["step"] for h in res.history] == [2, 4, 6, 8]


def test_a_damaged_state_is_reported_and_the_previous_one_is_used(tmp_path, capsys):
    cfg = TrainConfig(steps=8, batch_size=32, val_every=2, image_shift=0)
    _train_killed_at(6, cfg, tmp_path)
    assert load_train_state(tmp_path / "train_state.prev.pt")["step"] == 4  # one validation older
    data = (tmp_path / "train_state.pt").read_bytes()
    (tmp_path / "train_state.pt").write_bytes(data[: len(data) // 2])  # damaged (e.g. by an older dt_gym's write)
    capsys.readouterr()
    res = train(Linear(), DictDataset(), None, cfg, tmp_path, resume=True, progress=False)
    err = capsys.readouterr().err.splitlines()
    assert any("train_state.pt cannot be read" in line for line in err)
    assert any("resuming from the previous state" in line and "step 4" in line for line in err)
    assert res.steps == 8 and [h["step"] for h in res.history] == [2, 4, 6, 8]


def test_save_train_state_keeps_the_previous_state_beside_it(tmp_path):
    path = tmp_path / "train_state.pt"
    state = lambda step: {"model": {}, "ema": {}, "opt": {}, "step": step, "best": 1.0, "bad_vals": 0,  # noqa: E731
                          "history": [], "torch_rng": torch.get_rng_state()}
    save_train_state(path, state(1))
    assert not (tmp_path / "train_state.prev.pt").exists()
    save_train_state(path, state(2))
    assert load_train_state(path)["step"] == 2
    assert load_train_state(tmp_path / "train_state.prev.pt")["step"] == 1


def test_a_full_disk_during_a_checkpoint_save_keeps_the_previous_weights(tmp_path, monkeypatch):
    import dt_gym.checkpoint as checkpoint

    sd = {"w": torch.arange(6.0).reshape(2, 3), "normalizer.x_mean": torch.zeros(2), "normalizer.x_std": torch.ones(2)}
    save_checkpoint(tmp_path, "test", {"a": 1}, {"name": "e"}, sd)
    before = {f: (tmp_path / f).read_bytes() for f in ("config.json", "model.safetensors", "stats.json")}
    real = checkpoint.save_file

    def disk_full(tensors, path, metadata=None):
        real(tensors, path, metadata=metadata)
        with open(path, "r+b") as f:
            f.truncate(50)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(checkpoint, "save_file", disk_full)
    with pytest.raises(OSError, match="No space"):
        save_checkpoint(tmp_path, "test", {"a": 1}, {"name": "e"}, {**sd, "w": sd["w"] * 0})
    assert (tmp_path / "model.safetensors").read_bytes() == before["model.safetensors"]
    assert read_stats(tmp_path) == {"x": {"mean": [0.0, 0.0], "std": [1.0, 1.0]}}
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_full_disk_is_one_line_on_the_command_line(tmp_path, monkeypatch, capsys):
    import dt_gym.cli as cli

    def full(args):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x"))

    monkeypatch.setattr("dt_gym.envs.listing.run", full)
    assert cli.main(["envs"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dt-gym envs: error: no space left to write")
