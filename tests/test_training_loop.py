"""The shared training loop: loss falls, EMA/best weights saved, resume continues, early stopping, augmentation."""

import json

import pytest
import torch
from torch.utils.data import TensorDataset
from training_toys import DictDataset, Linear  # noqa: I001  (tests/ helper)
from training_toys import train_killed_at as _train_killed_at

from dt_gym.training.loop import TrainConfig, random_shift, train


def test_loss_falls_and_best_is_saved(tmp_path):
    cfg = TrainConfig(steps=150, batch_size=32, lr=0.05, warmup_steps=5, val_every=50, image_shift=0, ema_decay=0.9)
    res = train(Linear(), DictDataset(), DictDataset(64, seed=1), cfg, tmp_path, progress=False)
    hist = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert len(hist) == 3 and hist[-1]["val_loss"] < 0.05 * hist[0]["val_loss"] + 1e-3
    assert (tmp_path / "w.pt").is_file() and (tmp_path / "train_state.pt").is_file()
    assert res.best_val_loss == min(h["val_loss"] for h in hist)


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path):
    # 256 windows / batch 32 = 8 steps an epoch; interrupt mid-epoch (step 44) like a killed job
    cfg = TrainConfig(steps=96, batch_size=32, lr=0.02, warmup_steps=5, val_every=44, image_shift=0)
    torch.manual_seed(0)
    a = train(Linear(), DictDataset(), None, cfg, tmp_path / "a", progress=False)

    torch.manual_seed(0)
    _train_killed_at(44, cfg, tmp_path / "b")
    b = train(Linear(), DictDataset(), None, cfg, tmp_path / "b", resume=True, progress=False)
    assert b.steps == 96 and [h["step"] for h in b.history] == [44, 88, 96]
    assert abs(a.final_train_loss - b.final_train_loss) < 1e-6


def test_a_resumed_run_logs_its_training_time_across_the_pieces(tmp_path, monkeypatch):
    import dt_gym.training.loop as loop

    class Clock:  # every call to time() advances 1 s: the logged times count calls, not this machine's speed
        now = 0.0

        def time(self):
            self.now += 1.0
            return self.now

    monkeypatch.setattr(loop, "time", Clock())

    cfg = TrainConfig(steps=60, batch_size=32, val_every=20, image_shift=0)
    _train_killed_at(40, cfg, tmp_path)
    first = [json.loads(line)["seconds"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert first == [1.0, 2.0]  # t0 is the first call; each validation reads the clock once
    res = train(Linear(), DictDataset(), None, cfg, tmp_path, resume=True, progress=False)
    seconds = [json.loads(line)["seconds"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    # the piece after the resume continues from the 2 s of the saved state at step 40, not from 0
    assert seconds == [1.0, 2.0, 3.0] and res.seconds == 4.0


def test_early_stopping(tmp_path):
    class Const(Linear):
        def compute_loss(self, batch):
            return {"loss": (self.lin.weight * 0).sum() + 1.0}

    cfg = TrainConfig(steps=1000, batch_size=32, val_every=10, patience=2, image_shift=0)
    res = train(Const(), DictDataset(), DictDataset(64), cfg, tmp_path, progress=False)
    assert res.stopped_early and res.steps == 30


def test_checkpoints_are_chosen_on_the_selection_loss_when_a_model_names_one(tmp_path):
    """A value-head world model's summed loss can bottom out early while its trajectory loss still falls: the best
    checkpoint follows ``selection_loss`` (here: the fit, falling) and not ``loss`` (the fit plus a term that
    grows with training time), and early stopping waits on it too."""
    torch.manual_seed(0)
    events = []

    class FitPlusGrowingTerm(Linear):
        def __init__(self):
            super().__init__()
            self.register_buffer("calls", torch.zeros(()))

        def compute_loss(self, batch):
            if self.training:
                self.calls += 1
            fit = (self.lin(batch["state"]).squeeze(-1) - batch["target"]).pow(2).mean()
            return {"loss": fit + 0.2 * self.calls, "selection_loss": fit.detach()}

        def save_pretrained(self, d):
            events.append("save")
            super().save_pretrained(d)

    cfg = TrainConfig(steps=150, batch_size=32, lr=0.05, warmup_steps=5, val_every=25, image_shift=0, ema_decay=0.9,
                      patience=2)
    res = train(FitPlusGrowingTerm(), DictDataset(), DictDataset(64, seed=1), cfg, tmp_path, progress=False,
                on_validate=lambda step, rec: events.append(step))
    hist = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    by_loss = min(hist, key=lambda h: h["val_loss"])["step"]
    by_selection = min(hist, key=lambda h: h["val_selection_loss"])["step"]
    assert by_selection > by_loss  # the criteria disagree on this model ...
    assert res.best_val_loss == min(h["val_selection_loss"] for h in hist)  # ... and selection follows the fit
    last_save = len(events) - 1 - events[::-1].index("save")
    assert events[last_save + 1] == by_selection  # the weights on disk are the best-fit step's
    # with patience 2, the summed loss would have stopped the run two validations after its minimum
    assert res.steps == cfg.steps > by_loss + 2 * cfg.val_every


def test_random_shift_moves_content_within_bounds():
    img = torch.zeros(3, 16, 16, 3, dtype=torch.uint8)
    img[:, 8, 8] = 255
    out = random_shift(img, 4, torch.Generator().manual_seed(0))
    assert out.shape == img.shape and out.dtype == torch.uint8
    for b in range(3):
        ys, xs = torch.nonzero(out[b, :, :, 0], as_tuple=True)
        assert len(ys) == 1 and abs(int(ys[0]) - 8) <= 4 and abs(int(xs[0]) - 8) <= 4
    assert torch.equal(random_shift(img, 0), img)


def test_random_shift_equals_replicate_pad_and_crop():
    """The index-gather shift is the DrQ pad + crop, bit for bit, with the same random offsets."""
    from torch.nn import functional as F

    g = torch.Generator().manual_seed(3)
    img = torch.randint(0, 256, (5, 12, 10, 3), generator=g, dtype=torch.uint8)
    pad = 3
    out = random_shift(img, pad, torch.Generator().manual_seed(11))
    ref_gen = torch.Generator().manual_seed(11)
    dx = torch.randint(0, 2 * pad + 1, (5,), generator=ref_gen)
    dy = torch.randint(0, 2 * pad + 1, (5,), generator=ref_gen)
    padded = F.pad(img.permute(0, 3, 1, 2).float(), (pad,) * 4, mode="replicate").permute(0, 2, 3, 1)
    ref = torch.stack([padded[b, dy[b]:dy[b] + 12, dx[b]:dx[b] + 10] for b in range(5)]).to(torch.uint8)
    assert torch.equal(out, ref)
    assert not torch.equal(out, img)  # some image moved


def test_tensor_dataset_of_wrong_kind_is_rejected_clearly(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="fewer than one batch"):
        train(Linear(), DictDataset(8), None, TrainConfig(steps=5, batch_size=32, image_shift=0), tmp_path,
              progress=False)
    assert TensorDataset  # imported for symmetry with users' datasets


def test_training_flags_are_generated_from_train_config_with_each_stages_defaults():
    import argparse
    import dataclasses

    from dt_gym.training.loop import TrainConfig, add_train_arguments, train_config_from_args

    def parse(argv, **stage):
        p = argparse.ArgumentParser()
        add_train_arguments(p, **stage)
        return p, train_config_from_args(p.parse_args(["--out", "x", *argv]))

    p, tc = parse([], steps=6000, lr=3e-4, val_every=500)
    assert (tc.steps, tc.lr, tc.val_every, tc.patience, tc.weight_decay) == (6000, 3e-4, 500, 0, 1e-4)
    flags = {a.dest for a in p._actions}
    assert {f.name for f in dataclasses.fields(TrainConfig)} <= flags  # every field is a flag
    _, tc = parse(["--weight-decay", "0.01", "--steps", "7", "--no-compile", "--precision", "fp32"], steps=4000,
                  lr=1e-3, val_every=500, patience=4)
    assert (tc.weight_decay, tc.steps, tc.patience, tc.compile, tc.precision) == (0.01, 7, 4, False, "fp32")
    with pytest.raises(SystemExit):
        parse(["--precision", "fp16"], steps=1, lr=1e-3, val_every=1)
