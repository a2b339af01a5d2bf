"""`agrilog train`: fit the background model on a dataset's normal images and calibrate its rule.

Deep SVDD (Ruff et al., 2018, as used by Nehme et al.): minimise mean ||phi(x) - c||^2 over the
train split with Adam, the paper's lambda ||w||^2 as Adam's weight decay wd = 2 lambda (Adam adds
wd w to each gradient: the gradient of (wd / 2) ||w||^2). The centre c comes from one pass of
the untrained network over the training images and stays fixed. That pass needs care with
BatchNorm: a first sweep in train mode (cumulative averages) sets the running statistics to those
of the training data, then c is the mean feature in eval mode, the mode in which the network
scores. Components of c closer to zero than `centre_eps` are pushed to +-eps, since a zero unit
is trivially matched by zero weights.

Training writes into its own `.<name>.partial-<pid>-*/` beside the model directory, with a
checkpoint after every epoch; on success it is renamed into place (refused if another process
finished first), on interruption it stays for `--resume` when an epoch finished, and a later
`--resume` adopts the newest one a dead process left. Shuffling is seeded per epoch, so a resumed
training equals an uninterrupted one.
"""

from __future__ import annotations

import io
import logging
import pickle
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from sklearn.metrics import roc_auc_score

from agrilog.datasets.cache import Images
from agrilog.datasets.dataset import DATASET_MANIFEST, SAMPLE_FILES
from agrilog.errors import ConfigError, EmptyResultError, TrainingError
from agrilog.labels.config import LabelConfig
from agrilog.labels.splits import roles_by_field, rows_seen
from agrilog.labels.zones import ANOMALOUS, NORMAL
from agrilog.manifest import check_output_dir, manifest_header, sha256_of, write_manifest
from agrilog.model.centre import initial_centre
from agrilog.model.data import (
    TrainingData,
    batch_tensor,
    open_training_data,
    pooled_features,
    stream_scores,
)
from agrilog.model.features import POOLED, fit_baseline
from agrilog.model.health import fit_health
from agrilog.model.history import EpochStats, write_history
from agrilog.model.network import BN_EPS, HEADS, BackgroundNet, ScoringModule, channel_plan
from agrilog.model.rule import DecisionRule, calibrate
from agrilog.model.staging import CHECKPOINT, failed, finish, interrupted, prepare
from agrilog.model.store import (
    BASELINE_FILE,
    METHODS,
    MODEL_MANIFEST,
    SCORE_PLOT,
    SVDD_WEIGHTS,
    baseline_scores,
    save_baseline,
    save_svdd,
    svdd_scores,
)
from agrilog.model.summary import TrainSummary
from agrilog.progress import ProgressFn

log = logging.getLogger(__name__)
HISTORY = "history.csv"
COLLAPSE_SAMPLE = 512  # training images the collapse check scores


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
        if self.epochs < 1:
            raise ConfigError(f"--epochs {self.epochs}: expected at least 1")
        if self.batch_size < 2:
            raise ConfigError(f"--batch-size {self.batch_size}: expected at least 2")
        if self.lr <= 0:
            raise ConfigError(f"--lr {self.lr:g}: expected a positive learning rate")
        for option, value in (
            ("--weight-decay", self.weight_decay),
            ("--centre-eps", self.centre_eps),
        ):
            if value < 0:
                raise ConfigError(f"{option} {value:g}: expected 0 or more")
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
class TrainResult:
    """What `train_model` wrote."""

    out_dir: Path
    manifest: dict[str, Any]
    history: list[EpochStats]
    val_scores: np.ndarray
    val_anomalous: np.ndarray

    @property
    def summary(self) -> TrainSummary:
        """The model's typed summary, what the CLI reports."""
        return TrainSummary.from_manifest(self.out_dir, self.manifest)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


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


def replaces_best(auc: float | None, best_auc: float | None) -> bool:
    """Whether an epoch's validation AUC makes it the one `--keep best` keeps.

    Ties go to the later epoch: once the AUC saturates (1.0 from the first epoch on an easy
    field) it cannot tell epochs apart, and the first of them is barely trained. Without any
    AUC (a validation split with no anomalous sample) every epoch ties, so the last is kept.
    """
    if auc is None:
        return best_auc is None
    return best_auc is None or auc >= best_auc


def _train_svdd(
    data: TrainingData,
    partial: Path,
    config: TrainConfig,
    *,
    resume: bool,
    progress: ProgressFn | None,
) -> tuple[BackgroundNet, torch.Tensor, list[EpochStats], dict[str, Any]]:
    device = _device(config.device)
    train_images, val_images, anomalous = data.train, data.val, data.val_anomalous
    size = data.hough.n_rho
    if data.hough.n_theta != size:
        raise ConfigError(f"Hough images {size}x{data.hough.n_theta}: the network needs squares")
    torch.manual_seed(config.seed)
    net = BackgroundNet(size=size, width=config.width, head=config.head).to(device)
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
                "its checkpoint is kept: resume with the same options"
            )
        net.load_state_dict(checkpoint["net"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        centre = checkpoint["centre"].to(device)
        history = [EpochStats(**h) for h in checkpoint["history"]]
        best = checkpoint["best"]
        start_epoch = int(checkpoint["epoch"]) + 1
    else:
        centre = initial_centre(net, train_images, config.batch_size, config.centre_eps, device)
    scorer = ScoringModule(net, centre)
    batches = -(-len(train_images) // config.batch_size)
    log.debug(
        "network: %d parameters on %s; centre c: %d components, |c| %.4g; %d training images "
        "in %d batches an epoch, %d validation images",
        sum(p.numel() for p in net.parameters()),
        device,
        centre.numel(),
        float(centre.norm()),
        len(train_images),
        batches,
        len(val_images),
    )
    total = config.epochs * batches
    for epoch in range(start_epoch, config.epochs + 1):
        t0 = time.perf_counter()
        net.train()
        order = torch.randperm(
            len(train_images),
            generator=torch.Generator().manual_seed(config.seed * 100_003 + epoch),
        ).numpy()
        loss_sum, seen = 0.0, 0
        for b in range(batches):
            idx = order[b * config.batch_size : (b + 1) * config.batch_size]
            if len(idx) < 2:  # BatchNorm needs two samples in train mode
                continue
            batch = batch_tensor(train_images.take(idx), device)
            loss = ((net(batch) - centre) ** 2).sum(dim=1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            loss_sum += float(loss.detach()) * len(idx)
            seen += len(idx)
            if progress is not None and b % 8 == 0:
                progress(
                    (epoch - 1) * batches + b, total, _note(epoch, config, loss_sum / seen, history)
                )
        scores = stream_scores(scorer, val_images)
        if not (np.isfinite(loss_sum) and np.isfinite(scores).all()):
            raise TrainingError(
                f"training diverged in epoch {epoch}: the loss is {loss_sum:g} at lr "
                f"{config.lr:g}; train with a lower --lr (the paper's is 1e-5)"
            )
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
        if best["state"] is None or replaces_best(auc, best["auc"]):
            best = {
                "auc": auc,
                "epoch": epoch,
                "state": {k: v.detach().clone() for k, v in net.state_dict().items()},
            }
        # Serialized in memory and written by Python: on a full disk torch's own writer fails
        # with a RuntimeError that names neither the file nor the cause, a write an OSError.
        checkpoint = io.BytesIO()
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
            checkpoint,
        )
        (partial / f"{CHECKPOINT}.tmp").write_bytes(checkpoint.getbuffer())
        # Replaced in one rename: a kill while saving leaves the last finished epoch.
        (partial / f"{CHECKPOINT}.tmp").replace(partial / CHECKPOINT)
        write_history(partial / HISTORY, history)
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


def train_model(
    dataset_path: Path,
    out_dir: Path,
    *,
    config: TrainConfig | None = None,
    resume: bool = False,
    force: bool = False,
    progress: ProgressFn | None = None,
    in_memory: bool = False,
) -> TrainResult:
    """Train, calibrate the rule on the val split, and write the model directory."""
    config = config or TrainConfig()
    config.check()
    out_dir = Path(out_dir)
    check_output_dir(out_dir, force=force, manifest="model.json")  # before the images are read
    cache_dir = next(p for p in Path(out_dir).resolve().parents if p.is_dir())
    with open_training_data(dataset_path, cache_dir, in_memory=in_memory) as data:
        return _train_on(
            data, dataset_path, out_dir, config, resume=resume, force=force, progress=progress
        )


def _train_on(
    data: TrainingData,
    dataset_path: Path,
    out_dir: Path,
    config: TrainConfig,
    *,
    resume: bool,
    force: bool,
    progress: ProgressFn | None,
) -> TrainResult:
    if len(data.train) < 2:
        raise EmptyResultError(
            f"{dataset_path}: {len(data.train)} training sample(s); at least 2 normal samples "
            "are needed"
        )
    some_train = data.train.take(np.arange(min(COLLAPSE_SAMPLE, len(data.train))))
    partial = prepare(out_dir, force=force, resume=resume)
    log.info("training %s on %d samples of %s into %s", config.method, len(data.train),
             dataset_path, out_dir)  # fmt: skip
    try:
        return _train_into(
            data,
            partial,
            out_dir,
            config=config,
            some_train=some_train,
            resume=resume,
            force=force,
            progress=progress,
        )
    except KeyboardInterrupt:
        raise interrupted(partial, config.epochs) from None
    except BaseException as err:
        failed(partial, out_dir, err)
        raise


def _train_into(
    data: TrainingData,
    partial: Path,
    out_dir: Path,
    *,
    config: TrainConfig,
    some_train: Images,
    resume: bool,
    force: bool,
    progress: ProgressFn | None,
) -> TrainResult:
    """The training itself, into `partial`; `train_model` handles interruption and failure."""
    t0 = time.perf_counter()
    history: list[EpochStats] = []
    chosen: dict[str, Any] = {}
    anomalous = data.val_anomalous
    if config.method == "svdd":
        net, centre, history, chosen = _train_svdd(
            data, partial, config, resume=resume, progress=progress
        )
        scorer = ScoringModule(net, centre).cpu().eval()
        save_svdd(partial / SVDD_WEIGHTS, net, centre)
        val_scores = stream_scores(scorer, data.val)
        train_scores = svdd_scores(scorer, some_train)
        weights = SVDD_WEIGHTS
    else:
        estimator = fit_baseline(
            pooled_features(data.train),
            config.method,
            nu=config.nu,
            trees=config.trees,
            seed=config.seed,
        )
        save_baseline(partial / BASELINE_FILE, estimator)
        val_scores = stream_scores(estimator, data.val)
        train_scores = baseline_scores(estimator, some_train)
        weights = BASELINE_FILE
        centre = None
    _check_not_collapsed(train_scores, "training")
    _check_not_collapsed(val_scores, "validation")
    if len(data.val):
        rule, warnings = calibrate(val_scores, anomalous)
    else:
        rule, _ = calibrate(train_scores, np.zeros(len(train_scores), bool))
        warnings = [
            "the dataset has no validation split: the rule is calibrated on training scores"
        ]
    seconds = time.perf_counter() - t0

    from agrilog.model.figures import write_score_plot, write_training_plot

    if history:
        write_training_plot(partial / "training.png", history, chosen.get("epoch"))
    write_score_plot(partial / SCORE_PLOT, val_scores, anomalous, rule, config.method)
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
        data_dir=partial,
    )
    health = fit_health(data.manifest, data.samples, manifest["warnings"])
    if health is not None:
        manifest["health"] = health.as_dict()
    write_manifest(partial / MODEL_MANIFEST, manifest, "model")
    finish(partial, out_dir, force=force)
    return TrainResult(out_dir, manifest, history, val_scores, anomalous)


def _manifest(
    data: TrainingData,
    config: TrainConfig,
    *,
    rule: DecisionRule,
    centre: torch.Tensor | None,
    history: list[EpochStats],
    chosen: dict[str, Any],
    warnings: list[str],
    seconds: float,
    weights: str,
    data_dir: Path,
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
        "labels": asdict(LabelConfig.from_dict(data.manifest.get("config") or {})),
        "field_roles": roles_by_field(data.manifest),
        "seen_rows": rows_seen(data.manifest, data.samples),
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
            "weights_sha256": sha256_of(data_dir / weights),
            "history": HISTORY if history else None,
            "plots": ["training.png", SCORE_PLOT] if history else [SCORE_PLOT],
        },
        "warnings": warnings,
    }
