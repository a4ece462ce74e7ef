"""A toy model and dataset for tests of the training loop (imported by those tests; pytest puts tests/ on the
path, see pyproject's ``pythonpath``)."""

import torch
from torch import nn

from dt_gym.training.loop import TrainConfig, train


class DictDataset(torch.utils.data.Dataset):
    def __init__(self, n=256, seed=0):
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, 4, generator=g)
        self.y = self.x @ torch.tensor([1.0, -2.0, 0.5, 3.0]) + 0.01 * torch.randn(n, generator=g)

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return {"state": self.x[i], "target": self.y[i]}


class Linear(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(4, 1)

    def compute_loss(self, batch):
        loss = (self.lin(batch["state"]).squeeze(-1) - batch["target"]).pow(2).mean()
        return {"loss": loss}

    def save_pretrained(self, d):
        torch.save(self.state_dict(), f"{d}/w.pt")


class _Killed(Exception):
    pass


def train_killed_at(step: int, cfg: TrainConfig, out) -> None:
    """Train ``Linear`` into ``out`` and stop right after the validation (and state save) at ``step``, like a job
    killed there."""
    def stop(at, rec):
        if at == step:
            raise _Killed

    try:
        train(Linear(), DictDataset(), None, cfg, out, progress=False, on_validate=stop)
    except _Killed:
        return
    raise AssertionError(f"training never validated at step {step}")


