"""A blind planner: an ego-status-only MLP in the style of AD-MLP (Zhai et al., 2023).

It sees exactly what a record's ``inputs`` block holds about the ego - its 1.5 s history
(16 x [x, y, yaw, speed] in the ego frame at t) and its speed at t - and none of the images, actors
or labels, and regresses the 6 waypoints. It trains in seconds on CPU (full-batch Adam, L1 loss as
AD-MLP, seeded), on the training split's records. Its open-loop L2 next to a model's shows how much
of the model's L2 the ego's own motion already explains.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ccot.constants import NUM_WAYPOINTS
from ccot.labels.inputs import record_window_input


class EgoMLPConfig(BaseModel):
    """``baselines.ego_mlp`` (configs/baselines.yaml)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hidden: tuple[int, ...] = (64, 64)  # hidden layer widths
    epochs: int = Field(400, gt=0)  # full-batch steps
    lr: float = Field(3e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    seed: int = 0
    target: Literal["target", "expert"] = "target"  # regress the record's target trajectory or the recorded future


def features(records: Sequence[dict[str, Any]]) -> np.ndarray:
    """(S, 16 x 5 + 1) ego-status features from each record's ``inputs``: history x, y, cos yaw, sin
    yaw, speed per sample, and the speed at t."""
    rows = []
    for rec in records:
        w = record_window_input(rec)
        hist = np.column_stack([w.ego_xy, np.cos(w.ego_yaw), np.sin(w.ego_yaw), w.ego_speed])
        rows.append(np.concatenate([hist.ravel(), [w.ego_speed_mps]]))
    return np.asarray(rows, dtype=np.float64)


def targets(records: Sequence[dict[str, Any]], which: str = "target") -> np.ndarray:
    """(S, 12) the waypoints to regress."""
    if which == "target":
        traj = [r["target"]["action_planning"]["trajectory"] for r in records]
    else:
        traj = [r["labels"]["expert_future"] for r in records]
    return np.asarray(traj, dtype=np.float64).reshape(len(records), 2 * NUM_WAYPOINTS)


class EgoMLP:
    """The trained MLP with its input normalisation."""

    def __init__(self, net, mean: np.ndarray, std: np.ndarray, cfg: EgoMLPConfig, train_loss: float, n_train: int):
        self.net, self.mean, self.std, self.cfg = net, mean, std, cfg
        self.train_loss, self.n_train = train_loss, n_train

    def predict(self, records: Sequence[dict[str, Any]]) -> np.ndarray:
        """(S, 6, 2) predicted waypoints."""
        import torch

        if not records:
            return np.zeros((0, NUM_WAYPOINTS, 2))
        x = torch.as_tensor((features(records) - self.mean) / self.std, dtype=torch.float32)
        with torch.no_grad():
            y = self.net(x).double().numpy()
        return y.reshape(-1, NUM_WAYPOINTS, 2)

    def describe(self) -> dict[str, Any]:
        return {"config": self.cfg.model_dump(mode="json"), "n_train": self.n_train, "train_l1_m": self.train_loss}


def train_ego_mlp(train_records: Sequence[dict[str, Any]], cfg: EgoMLPConfig | None = None) -> EgoMLP:
    """Fit the MLP on ``train_records`` (seeded, CPU, deterministic).

    Raises:
        ValueError: no training records.
    """
    import torch

    cfg = cfg or EgoMLPConfig()
    if not train_records:
        raise ValueError("ego_mlp: no training records (it trains on the dataset's train split)")
    x_np, y_np = features(train_records), targets(train_records, cfg.target)
    mean = x_np.mean(axis=0)
    std = np.where(x_np.std(axis=0) > 1e-6, x_np.std(axis=0), 1.0)
    gen = torch.Generator().manual_seed(cfg.seed)
    layers: list[Any] = []
    width = x_np.shape[1]
    for h in cfg.hidden:
        lin = torch.nn.Linear(width, h)
        torch.nn.init.kaiming_uniform_(lin.weight, a=5 ** 0.5, generator=gen)
        torch.nn.init.zeros_(lin.bias)
        layers += [lin, torch.nn.ReLU()]
        width = h
    head = torch.nn.Linear(width, y_np.shape[1])
    torch.nn.init.kaiming_uniform_(head.weight, a=5 ** 0.5, generator=gen)
    torch.nn.init.zeros_(head.bias)
    net = torch.nn.Sequential(*layers, head)
    x = torch.as_tensor((x_np - mean) / std, dtype=torch.float32)
    y = torch.as_tensor(y_np, dtype=torch.float32)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    loss = torch.tensor(0.0)
    for _ in range(cfg.epochs):
        opt.zero_grad()
        loss = torch.nn.functional.l1_loss(net(x), y)
        loss.backward()
        opt.step()
    net.eval()
    return EgoMLP(net, mean, std, cfg, float(loss.detach()), len(train_records))
