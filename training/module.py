"""The LightningModule around the plain policy network (:class:`~keyshot_torch.policy.model.KeyframePolicyNet`).

It owns the feature normalisation (buffers ``mean``, ``std``), the loss and the metrics; the network itself stays a
plain ``nn.Module`` (what is exported). Loss: binary cross-entropy on the per-frame key-frame logits of padded
segments, positives weighted by ``pos_weight`` (key-frames are a few percent of the frames), averaged over the
valid frames. Metrics: ``train/loss``, ``val/loss``, and the per-frame ``val/precision``, ``val/recall`` and
``val/f1`` at ``threshold`` on teacher-forced validation segments (the roll-out scores ``val/keyframe_f1`` are
logged by the DAgger callback in :mod:`training.run`).
"""
from __future__ import annotations

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F

from keyshot_torch.evaluation.selection import precision_recall_f1
from keyshot_torch.policy.model import KeyframePolicyNet
from keyshot_torch.policy.runtime import PolicyBundle, TorchPolicy

from .config import EvaluationConfig, OptimConfig


class PolicyModule(L.LightningModule):
    """Trains ``model`` on padded segments ``{"features" (B, T, F), "labels" (B, T), "mask" (B, T)}``.

    Args:
        model: the plain network (injected).
        mean, std: ``(F,)`` feature normalisation.
        pos_weight: weight of the key-frame class in the BCE.
        lr, weight_decay: AdamW settings.
        threshold: decision threshold of the validation metrics.
        config_hash: the training config's hash, stored with the exported policy.
    """

    def __init__(self, model: KeyframePolicyNet, mean, std, pos_weight: float = 1.0, lr: float = OptimConfig.lr,
                 weight_decay: float = OptimConfig.weight_decay, threshold: float = EvaluationConfig.threshold,
                 config_hash: str = ""):
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32).clamp_min(1e-6))
        self.pos_weight = float(pos_weight)
        self.lr, self.weight_decay, self.threshold = lr, weight_decay, threshold
        self.config_hash = config_hash
        self.save_hyperparameters(ignore=["model", "mean", "std"])
        self._counts = torch.zeros(3)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Logits of segments that start right after a key-frame. Shape: ``(B, T, F)`` -> ``(B, T)``."""
        logits, _ = self.model.forward_sequence((features - self.mean) / self.std)
        return logits

    def _loss(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self(batch["features"])
        labels, mask = batch["labels"], batch["mask"]
        weight = torch.where(labels > 0.5, self.pos_weight, 1.0) * mask
        loss = F.binary_cross_entropy_with_logits(logits, labels, weight=weight, reduction="sum") / mask.sum()
        return loss, logits

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        loss, _ = self._loss(batch)
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True, batch_size=len(batch["mask"]))
        return loss

    def on_validation_epoch_start(self) -> None:
        self._counts = torch.zeros(3)

    def validation_step(self, batch: dict, batch_index: int) -> None:
        loss, logits = self._loss(batch)
        self.log("val/loss", loss, on_epoch=True, prog_bar=True, batch_size=len(batch["mask"]))
        predicted = (torch.sigmoid(logits) > self.threshold) & batch["mask"]
        truth = (batch["labels"] > 0.5) & batch["mask"]
        self._counts += torch.tensor([(predicted & truth).sum(), (predicted & ~truth).sum(),
                                      (~predicted & truth).sum()], dtype=torch.float32)

    def on_validation_epoch_end(self) -> None:
        tp, fp, fn = self._counts.tolist()
        precision, recall, f1 = precision_recall_f1(tp, tp + fp, tp + fn)
        self.log_dict({"val/precision": precision, "val/recall": recall, "val/f1": f1})

    def configure_optimizers(self):
        return torch.optim.AdamW(self.model.parameters(), lr=self.lr, weight_decay=self.weight_decay)

    def bundle(self) -> PolicyBundle:
        """The plain network, its normalisation and the config hash, as a policy file's content."""
        return PolicyBundle.from_model(self.model, self.mean.cpu().numpy(), self.std.cpu().numpy(), self.config_hash)

    def policy(self) -> TorchPolicy:
        """A frozen copy of the current network as a streaming :class:`TorchPolicy`."""
        return TorchPolicy(self.bundle().build())

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["policy"] = self.bundle().to_dict()
