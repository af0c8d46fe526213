"""A tiny LightningModule and DataModule for CLI tests (the BoringModel idea)."""

import torch
from lightning.pytorch import LightningDataModule, LightningModule
from torch.utils.data import DataLoader, TensorDataset

from vipr.core.errors import DataError


class TinyRegressor(LightningModule):
    def __init__(self, width: int = 4, learning_rate: float = 0.1):
        super().__init__()
        self.save_hyperparameters()
        self.net = torch.nn.Linear(3, width)

    def training_step(self, batch, batch_index):
        (x,) = batch
        loss = self.net(x).pow(2).mean()
        self.log("train/loss", loss)
        return loss

    def test_step(self, batch, batch_index):
        (x,) = batch
        self.log("test/loss", self.net(x).pow(2).mean())

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=self.hparams.learning_rate)


class TinyRegressorWithoutHyperparameters(TinyRegressor):
    """A module of one's own that saves no hyperparameters (its width must come from the config)."""

    def __init__(self, width: int, learning_rate: float = 0.1):
        LightningModule.__init__(self)
        self.learning_rate = learning_rate
        self.net = torch.nn.Linear(3, width)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=self.learning_rate)


class TinyData(LightningDataModule):
    def __init__(self, size: int = 16, root: str | None = None):
        super().__init__()
        self.size = size
        self.root = root

    def setup(self, stage: str) -> None:
        if self.root is not None:
            raise DataError(f"{self.root}: no such dataset root")

    def train_dataloader(self):
        return DataLoader(TensorDataset(torch.randn(self.size, 3)), batch_size=4)

    def test_dataloader(self):
        return DataLoader(TensorDataset(torch.randn(self.size, 3)), batch_size=4)
