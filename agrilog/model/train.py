"""`agrilog train`: fit the background model on a dataset's normal images and calibrate its rule.

Deep SVDD (Ruff et al., 2018, as used by Nehme et al.): minimise mean ||phi(x) - c||^2 over the
train split with Adam, lambda ||w||^2 as Adam's weight decay. The centre c comes from one pass of
the untrained network over the training images and stays fixed. That pass needs care with
BatchNorm: a first sweep in train mode (cumulative averages) sets the running statistics to those
of the training data, then c is the mean feature in eval mode, the mode in which the network
scores. Components of c closer to zero than `centre_eps` are pushed to +-eps, since a zero unit
is trivially matched by zero weights.

Training writes into `.<name>.partial/` beside the model directory, with a checkpoint after every
epoch; on success it is renamed into place, on interruption it stays for `--resume`. Shuffling is
seeded per epoch, so a resumed training equals an uninterrupted one.
"""

from __future__ import annotations

import csv
import logging
import pickle
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from sklearn.metrics import roc_auc_score

from agrilog.datasets.dataset import DATASET_MANIFEST, SAMPLE_FILES, Dataset, load_dataset
from agrilog.errors import ConfigError, EmptyResultError, OutputExistsError, TrainingError
from agrilog.labels.zones import ANOMALOUS, NORMAL
from agrilog.manifest import manifest_header, sha256_of, write_manifest
from agrilog.model.features import POOLED, pooled
from agrilog.model.network import BN_EPS, HEADS, BackgroundNet, ScoringModule, channel_plan
from agrilog.model.rule import DecisionRule, calibrate
from agrilog.model.store import (
    BASELINE_FILE,
    METHODS,
    MODEL_MANIFEST,
    SVDD_WEIGHTS,
    baseline_scores,
    save_baseline,
    save_svdd,
    svdd_scores,
)

ProgressFn = Callable[[int, int, str], None]
log = logging.getLogger(__name__)
CHECKPOINT = "checkpoint.pt"
HISTORY = "history.csv"
OCSVM_MAX_TRAIN = 4000  # kernel methods grow quadratically; a seeded subsample beyond this


@dataclass(frozen=True)
class TrainConfig:
    """Every training setting; the defaults are the paper's (Adam, lr 1e-5, 100 epochs)."""

    method: Literal["svdd", "ocsvm", "iforest"] = "svdd"
    epochs: int = 100
    lr: float = 1e-5
    weight_decay: float = 1e-6
    batch_size: int = 64
    width: int = 8
    head: Literal["conv", "block"] = "conv"
    centre_eps: float = 0.1
    keep: Literal["best", "last"] = "best"
    device: str = "auto"
    seed: int = 0
    nu: float = 0.05  # ocsvm
    trees: int = 200  # iforest

    def check(self) -> None:
        """Refuse settings that cannot train."""
        if self.method not in METHODS:
            raise ConfigError(f"--method {self.method!r}: expected svdd, ocsvm or iforest")
        if self.epochs < 1 or self.batch_size < 2:
            raise ConfigError(
                f"--epochs {self.epochs} / --batch-size {self.batch_size}: need >= 1 and >= 2"
            )
        if self.lr <= 0 or self.weight_decay < 0 or self.centre_eps < 0:
            raise ConfigError("--lr must be positive, --weight-decay and --centre-eps >= 0")
        if self.head not in HEADS:
            raise ConfigError(f"--head {self.head!r}: expected conv or block")
        if self.keep not in ("best", "last"):
            raise ConfigError(f"--keep {self.keep!r}: expected best or last")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"--device {self.device!r}: expected cpu, cuda or auto")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device is available here")
        if not 0 < self.nu <= 1:
            raise ConfigError(f"--nu {self.nu}: expected (0, 1]")


# `--quick`: a usable model in a few minutes on a laptop CPU. A 10x learning rate makes up for
# the fewer epochs; everything else stays the paper's.
QUICK = {"epochs": 12, "lr": 1e-4}


def quick(config: TrainConfig) -> TrainConfig:
    """The config with the `--quick` settings."""
    return replace(config, **QUICK)


@dataclass(frozen=True)
class EpochStats:
    """One line of history.csv."""

    epoch: int
    loss: float
    val_auc: float | None
    seconds: float


@dataclass(frozen=True)
class TrainResult:
    """What `train_model` wrote."""

    out_dir: Path
    manifest: dict[str, Any]
    history: list[EpochStats]
    val_scores: np.ndarray
    val_anomalous: np.ndarray


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _batchnorms(net: torch.nn.Module) -> list[torch.nn.BatchNorm2d]:
    return [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]


def initial_centre(
    net: BackgroundNet, images: torch.Tensor, batch_size: int, eps: float
) -> torch.Tensor:
    """c: the mean eval-mode feature after BatchNorm has seen the training data (module doc)."""
    norms = _batchnorms(net)
    for bn in norms:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the whole pass
    net.train()
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            batch = images[start : start + batch_size]
            if len(batch) > 1:
                net(batch)
    for bn in norms:
        bn.momentum = 0.1
    net.eval()
    with torch.no_grad():
        features = torch.cat(
            [net(images[s : s + batch_size]) for s in range(0, len(images), batch_size)]
        )
    if float(features.std(dim=0).max()) < 1e-7:
        raise TrainingError(
            "the untrained network maps every training image to the same features: "
            "are the training images all equal (check the dataset's Hough images)?"
        )
    centre = features.mean(dim=0)
    small = centre.abs() < eps
    centre[small & (centre >= 0)] = eps
    centre[small & (centre < 0)] = -eps
    return centre


def _val_auc(scores: np.ndarray, anomalous: np.ndarray) -> float | None:
    if anomalous.all() or not anomalous.any():
        return None
    return float(roc_auc_score(anomalous, scores))


def _check_not_collapsed(scores: np.ndarray, what: str) -> None:
    if scores.size >= 2:
        spread = float(np.ptp(scores))
        if not np.isfinite(spread) or spread <= 1e-9 * max(1.0, float(np.abs(scores).mean())):
            raise TrainingError(
                f"the model collapsed: every {what} score is {float(scores[0]):.6g}; "
                "try a lower --lr, more training data, or check the dataset"
            )


def _partial_dir(out_dir: Path) -> Path:
    return out_dir.parent / f".{out_dir.name}.partial"


def _prepare(out_dir: Path, *, force: bool, resume: bool) -> Path:
    """The partial directory training writes into (kept for --resume if interrupted)."""
    partial = _partial_dir(out_dir)
    if out_dir.exists() and not force:
        raise OutputExistsError(out_dir)
    if resume:
        if not (partial / CHECKPOINT).is_file():
            raise ConfigError(
                f"--resume: no interrupted training of {out_dir} to resume "
                f"({partial / CHECKPOINT} does not exist)"
            )
        return partial
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    return partial


def _finish(partial: Path, out_dir: Path) -> None:
    (partial / CHECKPOINT).unlink(missing_ok=True)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    partial.rename(out_dir)


def _train_svdd(
    data: Dataset,
    partial: Path,
    config: TrainConfig,
    *,
    resume: bool,
    progress: ProgressFn | None,
) -> tuple[BackgroundNet, torch.Tensor, list[EpochStats], dict[str, Any]]:
    device = _device(config.device)
    _, train_images = data.split("train")
    val, val_images = data.split("val")
    anomalous = (val["label"] == ANOMALOUS).to_numpy()
    size = data.hough.n_rho
    if data.hough.n_theta != size:
        raise ConfigError(f"Hough images {size}x{data.hough.n_theta}: the network needs squares")
    torch.manual_seed(config.seed)
    net = BackgroundNet(size=size, width=config.width, head=config.head).to(device)
    train_t = torch.from_numpy(train_images).unsqueeze(1).to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    history: list[EpochStats] = []
    best: dict[str, Any] = {"auc": None, "epoch": 0, "state": None}
    start_epoch = 1
    if resume:
        try:
            checkpoint = torch.load(partial / CHECKPOINT, map_location=device, weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
            raise TrainingError(
                f"{partial / CHECKPOINT}: not a checkpoint agrilog can load safely ({err})"
            ) from err
        if checkpoint["config"] != asdict(config):
            raise ConfigError(
                "--resume: the settings differ from those of the interrupted training; "
                "resume with the same options"
            )
        net.load_state_dict(checkpoint["net"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        centre = checkpoint["centre"].to(device)
        history = [EpochStats(**h) for h in checkpoint["history"]]
        best = checkpoint["best"]
        start_epoch = int(checkpoint["epoch"]) + 1
    else:
        centre = initial_centre(net, train_t, config.batch_size, config.centre_eps)
    scorer = ScoringModule(net, centre)
    batches = -(-len(train_t) // config.batch_size)
    total = config.epochs * batches
    for epoch in range(start_epoch, config.epochs + 1):
        t0 = time.perf_counter()
        net.train()
        order = torch.randperm(
            len(train_t), generator=torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        ).to(device)
        loss_sum, seen = 0.0, 0
        for b in range(batches):
            idx = order[b * config.batch_size : (b + 1) * config.batch_size]
            if len(idx) < 2:  # BatchNorm needs two samples in train mode
                continue
            loss = ((net(train_t[idx]) - centre) ** 2).sum(dim=1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            loss_sum += float(loss.detach()) * len(idx)
            seen += len(idx)
            if progress is not None and b % 8 == 0:
                progress(
                    (epoch - 1) * batches + b, total, _note(epoch, config, loss_sum / seen, history)
                )
        scores = svdd_scores(scorer, val_images) if len(val_images) else np.zeros(0)
        auc = _val_auc(scores, anomalous)
        history.append(EpochStats(epoch, loss_sum / max(seen, 1), auc, time.perf_counter() - t0))
        log.info(
            "epoch %d/%d: loss %.4g, validation AUC %s, %.1f s",
            epoch,
            config.epochs,
            history[-1].loss,
            "-" if auc is None else f"{auc:.4f}",
            history[-1].seconds,
        )
        if best["state"] is None or (
            auc is not None and (best["auc"] is None or auc > best["auc"])
        ):
            best = {
                "auc": auc,
                "epoch": epoch,
                "state": {k: v.detach().clone() for k, v in net.state_dict().items()},
            }
        torch.save(
            {
                "config": asdict(config),
                "net": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "centre": centre,
                "history": [asdict(h) for h in history],
                "best": best,
                "epoch": epoch,
            },
            partial / f"{CHECKPOINT}.tmp",
        )
        # Replaced in one rename: a kill while saving leaves the last finished epoch.
        (partial / f"{CHECKPOINT}.tmp").replace(partial / CHECKPOINT)
        _write_history(partial / HISTORY, history)
        if progress is not None:
            progress(epoch * batches, total, _note(epoch, config, history[-1].loss, history))
    if config.keep == "best" and best["state"] is not None:
        net.load_state_dict(best["state"])
        chosen = int(best["epoch"])
    else:
        chosen = config.epochs
    return net.eval(), centre, history, {"epoch": chosen, "keep": config.keep}


def _note(epoch: int, config: TrainConfig, loss: float, history: list[EpochStats]) -> str:
    auc = next((h.val_auc for h in reversed(history) if h.val_auc is not None), None)
    auc_text = f"{auc:.3f}" if auc is not None else "-"
    return f"epoch {epoch}/{config.epochs}  loss {loss:.4g}  val AUC {auc_text}"


def _write_history(path: Path, history: list[EpochStats]) -> None:
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["epoch", "loss", "val_auc", "seconds"])
        for h in history:
            auc = "" if h.val_auc is None else f"{h.val_auc:.6f}"
            writer.writerow([h.epoch, f"{h.loss:.8g}", auc, f"{h.seconds:.3f}"])


def _fit_baseline(data: Dataset, config: TrainConfig) -> Any:
    from sklearn.ensemble import IsolationForest
    from sklearn.svm import OneClassSVM

    _, train_images = data.split("train")
    features = pooled(train_images)
    if config.method == "ocsvm":
        if len(features) > OCSVM_MAX_TRAIN:
            rng = np.random.default_rng(config.seed)
            features = features[np.sort(rng.choice(len(features), OCSVM_MAX_TRAIN, replace=False))]
        return OneClassSVM(kernel="rbf", gamma="scale", nu=config.nu).fit(features)
    return IsolationForest(n_estimators=config.trees, random_state=config.seed).fit(features)


def train_model(
    dataset_path: Path,
    out_dir: Path,
    *,
    config: TrainConfig | None = None,
    resume: bool = False,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> TrainResult:
    """Train, calibrate the decision rule on the val split, and write the model directory."""
    config = config or TrainConfig()
    config.check()
    out_dir = Path(out_dir)
    data = load_dataset(dataset_path)
    train_rows = np.flatnonzero((data.samples["split"] == "train").to_numpy())
    if len(train_rows) < 2:
        raise EmptyResultError(
            f"{dataset_path}: {len(train_rows)} training sample(s); at least 2 normal samples "
            "are needed"
        )
    some_train = data.images[train_rows[:512]]  # for the collapse check, without a full copy
    partial = _prepare(out_dir, force=force, resume=resume)
    log.info(
        "training %s on %d samples of %s into %s",
        config.method,
        len(train_rows),
        dataset_path,
        partial,
    )
    t0 = time.perf_counter()
    history: list[EpochStats] = []
    chosen: dict[str, Any] = {}
    val, val_images = data.split("val")
    anomalous = (val["label"] == ANOMALOUS).to_numpy()
    if config.method == "svdd":
        net, centre, history, chosen = _train_svdd(
            data, partial, config, resume=resume, progress=progress
        )
        scorer = ScoringModule(net, centre).cpu().eval()
        save_svdd(partial / SVDD_WEIGHTS, net, centre)
        val_scores = svdd_scores(scorer, val_images)
        train_scores = svdd_scores(scorer, some_train)
        weights = SVDD_WEIGHTS
    else:
        estimator = _fit_baseline(data, config)
        save_baseline(partial / BASELINE_FILE, estimator)
        val_scores = baseline_scores(estimator, val_images)
        train_scores = baseline_scores(estimator, some_train)
        weights = BASELINE_FILE
        centre = None
    _check_not_collapsed(train_scores, "training")
    _check_not_collapsed(val_scores, "validation")
    if len(val):
        rule, warnings = calibrate(val_scores, anomalous)
    else:
        rule, _ = calibrate(train_scores, np.zeros(len(train_scores), bool))
        warnings = [
            "the dataset has no validation split: the rule is calibrated on training scores"
        ]
    seconds = time.perf_counter() - t0

    from agrilog.reports.training import write_score_plot, write_training_plot

    if history:
        write_training_plot(partial / "training.png", history, chosen.get("epoch"))
    write_score_plot(partial / "scores.png", val_scores, anomalous, rule, config.method)
    manifest = _manifest(
        data,
        config,
        rule=rule,
        centre=centre,
        history=history,
        chosen=chosen,
        warnings=warnings,
        seconds=seconds,
        weights=weights,
    )
    write_manifest(partial / MODEL_MANIFEST, manifest, "model")
    _finish(partial, out_dir)
    return TrainResult(out_dir, manifest, history, val_scores, anomalous)


def _manifest(
    data: Dataset,
    config: TrainConfig,
    *,
    rule: DecisionRule,
    centre: torch.Tensor | None,
    history: list[EpochStats],
    chosen: dict[str, Any],
    warnings: list[str],
    seconds: float,
    weights: str,
) -> dict[str, Any]:
    size = data.hough.n_rho
    if config.method == "svdd":
        architecture: dict[str, Any] = {
            "name": "nehme2021-fcn",
            "input_size": size,
            "width": config.width,
            "features": 128,
            "channels": channel_plan(size, config.width),
            "head": config.head,
            "block": f"conv4x4/s2 (no bias) + BatchNorm (affine=False, eps={BN_EPS:g}) + LeakyReLU(0.2); "
            + ("the last block its conv alone" if config.head == "conv" else "every block whole"),
        }
    else:
        architecture = {
            "name": config.method,
            "input_size": size,
            "features": POOLED * POOLED,
            "input": f"images average-pooled to {POOLED}x{POOLED}",
        }
    counts = data.manifest["counts"]
    return {
        **manifest_header("model", asdict(config)),
        "method": config.method,
        "architecture": architecture,
        "hough": data.manifest["hough"],
        "centre": None if centre is None else [float(v) for v in centre.cpu()],
        "rule": rule.as_dict(),
        "validation": {
            "auc": rule.validation_auc,
            "normal": int(counts["val"][NORMAL]),
            "anomalous": int(counts["val"][ANOMALOUS]),
        },
        "training": {
            "samples": int(counts["train"][NORMAL]),
            "epochs_run": len(history),
            "chosen_epoch": chosen.get("epoch"),
            "seconds": round(seconds, 2),
        },
        "inputs": {
            "dataset": {
                "path": str(data.path),
                "sha256": sha256_of(data.path / DATASET_MANIFEST),
                "samples_sha256": sha256_of(data.path / SAMPLE_FILES[data.manifest["format"]]),
            }
        },
        "files": {
            "weights": weights,
            "history": HISTORY if history else None,
            "plots": ["training.png", "scores.png"] if history else ["scores.png"],
        },
        "warnings": warnings,
    }
