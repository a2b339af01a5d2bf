"""The model directory: `model.json`, the weights, and loading that never executes code.

Deep SVDD weights (the network's state_dict and the centre c) are a safetensors file, which holds
tensors only. The scikit-learn baselines are a skops file, loaded only when every type it names
beyond skops's defaults is one agrilog's baselines hold (`integrity.BASELINE_EXTRA_TYPES`). No
pickle is ever read, and nothing is returned that `agrilog.model.integrity` has not checked.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

from agrilog.errors import ModelFileError, ModelMismatchError
from agrilog.geo.field import Field
from agrilog.hough.transform import HoughParams
from agrilog.labels.config import LabelConfig
from agrilog.manifest import read_input_manifest, sha256_of
from agrilog.model.features import pooled
from agrilog.model.health import HealthEnvelope
from agrilog.model.integrity import (
    check_baseline,
    check_baseline_types,
    check_labels,
    check_manifest,
    check_svdd_tensors,
    network,
)
from agrilog.model.network import BackgroundNet, ScoringModule
from agrilog.model.rule import DecisionRule

MODEL_MANIFEST = "model.json"
SCORE_PLOT = "scores.png"  # beside model.json: the scores and the rule drawn over them
SVDD_WEIGHTS = "weights.safetensors"
BASELINE_FILE = "model.skops"
METHODS = ("svdd", "ocsvm", "iforest")
log = logging.getLogger(__name__)


@dataclass
class Model:
    """A trained background model with its decision rule, ready to score Hough images."""

    path: Path
    manifest: dict[str, Any]
    hough: HoughParams
    rule: DecisionRule
    scorer: ScoringModule | Any  # ScoringModule (svdd) or a fitted scikit-learn estimator
    labels: LabelConfig = field(default_factory=LabelConfig)  # the training data's label config
    health: HealthEnvelope | None = None  # the sensor-health detector; None in older models

    @property
    def method(self) -> str:
        """svdd, ocsvm or iforest."""
        return self.manifest["method"]

    def with_training_roles(self, given: Field) -> Field:
        """The field, its rows given the roles `label` picked for them where the file names none.

        A field file without any role gets its roles from `label`; the model records them by
        the file's sha256 (`field_roles`), so `--row all-test` means the rows it never saw.
        """
        if any(r.role for r in given.rows):
            return given
        digest = sha256_of(given.path)
        for entry in self.manifest.get("field_roles") or []:
            roles = entry.get("roles", {})
            if entry.get("sha256") == digest and all(r.row_id in roles for r in given.rows):
                log.info(
                    "%s names no roles: those label picked for model %s's dataset (%s)",
                    given.path, self.path, ", ".join(f"{k}={v}" for k, v in roles.items()),
                )  # fmt: skip
                rows = tuple(replace(r, role=roles[r.row_id]) for r in given.rows)
                return replace(given, rows=rows)
        return given

    def score(self, images: np.ndarray, *, batch_size: int = 256) -> np.ndarray:
        """Raw anomaly scores (higher is more anomalous) of (N, n_rho, n_theta) images."""
        images = np.asarray(images, np.float32)
        if images.shape[1:] != (self.hough.n_rho, self.hough.n_theta):
            raise ModelMismatchError(
                f"{self.path}: images of shape {images.shape[1:]}, the model takes "
                f"{(self.hough.n_rho, self.hough.n_theta)}"
            )
        if self.method != "svdd":
            return baseline_scores(self.scorer, images)
        return svdd_scores(self.scorer, images, batch_size=batch_size)

    def label_config(
        self, shift: float | None = None, *, allow_mismatch: bool = False
    ) -> tuple[LabelConfig, list[str]]:
        """The label config to review with, and a warning when it departs from the model's.

        No `shift`: the model's own. Another shift than the model was trained with is refused
        in one line naming both, unless `allow_mismatch` turns the refusal into the warning.
        """
        if shift is None or float(shift) == self.labels.shift_m:
            return self.labels, []
        line = (
            f"--shift {float(shift):g} differs from the shift model {self.path} was trained "
            f"with ({self.labels.shift_m:g} m, model.json labels.shift_m)"
        )
        if not allow_mismatch:
            raise ModelMismatchError(f"{line}: leave --shift out, or pass --allow-label-mismatch")
        return self.labels.with_shift(shift), [f"{line}; reviewed at {float(shift):g} m"]

    def check_hough(self, hough: HoughParams, where: str) -> None:
        """Refuse data made with other Hough parameters, naming them."""
        differences = self.hough.differences(hough)
        if differences:
            raise ModelMismatchError(
                f"{where}: Hough parameters differ from model {self.path}'s: "
                + "; ".join(differences)
            )


def svdd_scores(scorer: ScoringModule, images: np.ndarray, *, batch_size: int = 256) -> np.ndarray:
    """||phi(x) - c||^2 of each image, in eval mode, batched."""
    scorer.eval()
    device = scorer.centre.device
    out = []
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            batch = np.require(images[start : start + batch_size], requirements="W")
            out.append(
                scorer(torch.from_numpy(batch).unsqueeze(1).to(device)).double().cpu().numpy()
            )
    return np.concatenate(out) if out else np.zeros(0)


def baseline_scores(estimator: Any, images: np.ndarray) -> np.ndarray:
    """Anomaly score of a scikit-learn one-class estimator: minus its `score_samples`."""
    if len(images) == 0:
        return np.zeros(0)
    return -estimator.score_samples(pooled(images)).astype(np.float64)


def save_svdd(path: Path, net: BackgroundNet, centre: torch.Tensor) -> None:
    """The network's state_dict and c as one safetensors file."""
    tensors = {f"net.{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    tensors["centre"] = centre.detach().cpu().contiguous()
    # Serialized in memory and written by Python, so that a full disk is an OSError that names
    # the file (safetensors' own writer raises its error type); and read as every output is.
    Path(path).write_bytes(save(tensors))


def save_baseline(path: Path, estimator: Any) -> None:
    """A fitted scikit-learn estimator as a skops file (no pickle)."""
    import skops.io

    skops.io.dump(estimator, path)


def _load_svdd(path: Path, manifest: dict[str, Any], manifest_path: Path) -> ScoringModule:
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        reason = str(err).removeprefix("Error while deserializing header: ")
        raise ModelFileError(
            f"{path}: not a safetensors file, or a truncated one ({reason})"
        ) from err
    shapes = network(manifest["architecture"], manifest_path, device="meta")
    check_svdd_tensors(tensors, shapes, manifest, path, manifest_path)
    net = network(manifest["architecture"], manifest_path)
    net.load_state_dict({k.removeprefix("net."): v for k, v in tensors.items() if k != "centre"})
    return ScoringModule(net, tensors["centre"]).eval()


def _load_baseline(path: Path, method: str) -> Any:
    import skops.io

    try:
        untrusted = skops.io.get_untrusted_types(file=path)
    except Exception as err:
        raise ModelFileError(f"{path}: not a skops model file ({err})") from err
    check_baseline_types(untrusted, method, path)
    try:
        estimator = skops.io.load(path, trusted=untrusted)
    except Exception as err:
        raise ModelFileError(f"{path}: not a skops model file ({err})") from err
    check_baseline(estimator, method, path)
    return estimator


def load_model(path: Path, *, again: bool = False) -> Model:
    """Open a model directory written by `agrilog train`, refusing any file that is not sound.

    `again`: a model the command has loaded already (a fleet's workers load their own), said
    at -vv only.

    The single loader of every command (score, evaluate, fuse, export, export-model): the
    checks of `agrilog.model.integrity` run here, before any input is read.
    """
    path = Path(path)
    manifest = read_input_manifest(path, "model")
    manifest_path = path / MODEL_MANIFEST
    hough = check_manifest(manifest, manifest_path)
    method = manifest["method"]
    name = manifest["files"]["weights"]
    expected = SVDD_WEIGHTS if method == "svdd" else BASELINE_FILE
    if Path(name).name != name or name in ("", ".", ".."):
        raise ModelFileError(
            f"{manifest_path}: files.weights {name!r} must name a file inside the model directory"
        )
    if name != expected:
        raise ModelFileError(
            f"{manifest_path}: files.weights is {name!r}, but an {method} model keeps its "
            f"weights in {expected}"
        )
    weights = path / name
    if not weights.is_file():
        raise ModelFileError(f"{weights}: the model's weights file is missing")
    recorded = manifest["files"].get("weights_sha256")  # absent: a model of an older version
    differs = recorded is not None and sha256_of(weights) != recorded
    # Read first (both readers are safe on any bytes): a damaged file is named for what it is.
    if method == "svdd":
        scorer: Any = _load_svdd(weights, manifest, manifest_path)
    else:
        scorer = _load_baseline(weights, method)
    if differs:
        raise ModelFileError(
            f"{weights}: not the weights {manifest_path} was written with (sha256 differs): "
            "the two files come from different models; copy a model directory whole"
        )
    model = Model(
        path=path,
        manifest=manifest,
        hough=hough,
        rule=DecisionRule.from_dict(manifest["rule"]),
        scorer=scorer,
        labels=check_labels(manifest, manifest_path),
        health=HealthEnvelope.from_dict(manifest["health"]) if manifest.get("health") else None,
    )
    (log.debug if again else log.info)(
        "model %s: %s on %d x %d Hough images, %s rule, th %.4g%s",
        path,
        method,
        hough.n_rho,
        hough.n_theta,
        model.rule.kind,
        model.rule.threshold,
        "" if model.health is None else ", with its sensor-health envelope",
    )
    return model
