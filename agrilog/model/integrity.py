"""What makes a model directory trustworthy before it scores anything.

A model that loads must give finite scores and deltas for every image, or be refused in one line
naming its file and field. Otherwise a hand-edited `model.json`, a bad copy or a hostile file
turns every delta into NaN without a word, or fails deep inside torch. So every number must be
finite, every tensor must have the name, dtype and shape the architecture gives it, the Hough
parameters must make the images the network takes, and the centre c written in `model.json` must
be the one in the weights. `agrilog.model.store.load_model` runs these checks; nothing else does.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agrilog.errors import ConfigError, ModelFileError
from agrilog.hough.transform import HoughParams
from agrilog.labels.config import LabelConfig
from agrilog.model.features import POOLED
from agrilog.model.network import BackgroundNet, channel_plan

FINITE = "a model's numbers must be finite"
CENTRE = "centre"
BASELINE_ESTIMATORS = {"ocsvm": "OneClassSVM", "iforest": "IsolationForest"}
# The types a baseline's skops file may name beyond those skops trusts by default (scikit-learn
# estimators, numpy arrays, plain containers): exactly what agrilog's own baselines contain.
BASELINE_EXTRA_TYPES: dict[str, frozenset[str]] = {
    "ocsvm": frozenset(),
    "iforest": frozenset({"sklearn.tree._tree.Tree"}),
}


def _spelled(value: float) -> str:
    """A non-finite number as JSON writes it."""
    if math.isnan(value):
        return "NaN"
    return "Infinity" if value > 0 else "-Infinity"


def non_finite_fields(value: Any, path: str = "") -> Iterator[tuple[str, float]]:
    """(dotted path, value) of every NaN or infinite number inside a JSON document."""
    if isinstance(value, float) and not math.isfinite(value):
        yield path, value
    elif isinstance(value, Mapping):
        for key, item in value.items():
            yield from non_finite_fields(item, f"{path}.{key}" if path else str(key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from non_finite_fields(item, f"{path}[{index}]")


def check_manifest(manifest: dict[str, Any], where: Path) -> HoughParams:
    """Refuse a schema-valid model.json whose numbers or shapes cannot be right; its Hough params."""
    bad = next(non_finite_fields(manifest), None)
    if bad is not None:
        raise ModelFileError(f"{where}: {bad[0]} is {_spelled(bad[1])}; {FINITE}")
    try:
        hough = HoughParams.from_dict(manifest["hough"])
    except ConfigError as err:
        raise ModelFileError(f"{where}: hough: {err}") from err
    _check_rule(manifest["rule"], where)
    architecture = manifest["architecture"]
    size = int(architecture["input_size"])
    if manifest["method"] == "svdd":
        network(architecture, where, device="meta")
        _check_channels(architecture, where)
    if (hough.n_rho, hough.n_theta) != (size, size):
        raise ModelFileError(
            f"{where}: hough makes {hough.n_rho} x {hough.n_theta} images (n_rho x n_theta), "
            f"but architecture.input_size is {size}: the model takes {size} x {size}"
        )
    if manifest["method"] != "svdd" and (hough.n_rho % POOLED or hough.n_theta % POOLED):
        raise ModelFileError(
            f"{where}: hough makes {hough.n_rho} x {hough.n_theta} images, but the "
            f"{manifest['method']} baseline pools them to {POOLED} x {POOLED}: each side must be "
            f"a multiple of {POOLED}"
        )
    centre = manifest["centre"]
    if manifest["method"] == "svdd":
        features = int(architecture["features"])
        if centre is None:
            raise ModelFileError(
                f"{where}: centre is null, but a Deep SVDD model needs its centre c"
            )
        if len(centre) != features:
            raise ModelFileError(
                f"{where}: centre has {len(centre)} values, but architecture.features is {features}"
            )
    return hough


def check_labels(manifest: dict[str, Any], where: Path) -> LabelConfig:
    """The label config the model was trained under: model.json's `labels`.

    A model.json written before the label config travelled with the model has none; it loads
    with the paper's settings (LabelConfig's defaults: shift 5 m, sensor position, 20 degree
    heading gate, no headland margin), and a command asked for another shift refuses as it
    would for any model trained at 5 m.
    """
    try:
        return LabelConfig.from_dict(manifest.get("labels") or {})
    except (ConfigError, TypeError) as err:
        raise ModelFileError(f"{where}: labels: {err}") from err


def _check_rule(rule: dict[str, Any], where: Path) -> None:
    """The default rule must be one the model holds, and the steady rule's medians ordered."""
    if rule.get("kind") == "steady" and "steady" not in rule:
        raise ModelFileError(f"{where}: rule.kind is steady, but rule.steady is missing")
    steady = rule.get("steady")
    if steady is not None and steady["median_anomalous"] < steady["median_normal"]:
        raise ModelFileError(
            f"{where}: rule.steady.median_anomalous {steady['median_anomalous']:g} is below "
            f"median_normal {steady['median_normal']:g}: anomalous scores are the higher ones"
        )


def network(architecture: dict[str, Any], where: Path, *, device: str = "cpu") -> BackgroundNet:
    """The untrained network that model.json's architecture describes.

    On the `meta` device it has shapes but no storage: a tampered architecture asking for
    gigabytes of parameters is then refused by the tensors check, not by the memory.
    """
    try:
        with torch.device(device):
            return BackgroundNet(
                size=int(architecture["input_size"]),
                width=int(architecture.get("width", 8)),
                features=int(architecture["features"]),
                head=str(architecture.get("head", "conv")),
            )
    except ConfigError as err:
        raise ModelFileError(f"{where}: architecture: {err}") from err


def _check_channels(architecture: dict[str, Any], where: Path) -> None:
    recorded = architecture.get("channels")
    size, width = int(architecture["input_size"]), int(architecture.get("width", 8))
    features = int(architecture["features"])
    planned = channel_plan(size, width, features)
    if recorded is not None and list(recorded) != planned:
        raise ModelFileError(
            f"{where}: architecture.channels is {list(recorded)}, but input_size {size}, "
            f"width {width} and features {features} give {planned}"
        )


def check_svdd_tensors(
    tensors: dict[str, torch.Tensor],
    net: BackgroundNet,
    manifest: dict[str, Any],
    where: Path,
    manifest_path: Path,
) -> None:
    """Every tensor the architecture needs, of its dtype and shape, finite; no other tensor."""
    needs = "the architecture in model.json needs"
    expected = {f"net.{name}": value for name, value in net.state_dict().items()}
    expected[CENTRE] = torch.zeros(int(net.features), device="meta")
    for name in expected:
        if name not in tensors:
            raise ModelFileError(f"{where}: tensor {name} is missing")
    for name in tensors:
        if name not in expected:
            raise ModelFileError(
                f"{where}: tensor {name} is not part of the architecture in model.json"
            )
    for name, want in expected.items():
        got = tensors[name]
        if got.dtype != want.dtype:
            raise ModelFileError(
                f"{where}: tensor {name} is {str(got.dtype).removeprefix('torch.')}, but {needs} "
                f"{str(want.dtype).removeprefix('torch.')}"
            )
        if got.shape != want.shape:
            raise ModelFileError(
                f"{where}: tensor {name} has shape {tuple(got.shape)}, but {needs} "
                f"{tuple(want.shape)}"
            )
        if got.is_floating_point():
            if torch.isnan(got).any():
                raise ModelFileError(f"{where}: tensor {name} has NaN values; {FINITE}")
            if torch.isinf(got).any():
                raise ModelFileError(f"{where}: tensor {name} has infinite values; {FINITE}")
            if name.endswith("running_var") and (got < 0).any():
                raise ModelFileError(
                    f"{where}: tensor {name} has negative values; a variance cannot be negative"
                )
    recorded = np.asarray(manifest["centre"], np.float64)
    stored = tensors[CENTRE].double().numpy()
    differ = np.flatnonzero(~np.isclose(recorded, stored, rtol=1e-6, atol=1e-12))
    if differ.size:
        raise ModelFileError(
            f"{manifest_path}: centre disagrees with the centre in {where.name} "
            f"(first at index {int(differ[0])})"
        )


def check_baseline_types(untrusted: list[str], method: str, where: Path) -> None:
    """Refuse a skops file naming a type agrilog's baselines never hold, before it is loaded."""
    allowed = BASELINE_EXTRA_TYPES[method]
    refused = [name for name in untrusted if name not in allowed]
    if refused:
        extra = f" and {', '.join(sorted(allowed))}" if allowed else ""
        raise ModelFileError(
            f"{where}: refuses to load types {', '.join(refused)} (an {method} model holds only "
            f"the types skops trusts by default{extra})"
        )


def check_baseline(estimator: Any, method: str, where: Path) -> None:
    """The estimator of the method, taking the pooled features, with finite fitted numbers."""
    wanted = BASELINE_ESTIMATORS[method]
    if type(estimator).__name__ != wanted:
        raise ModelFileError(
            f"{where} holds an estimator of type {type(estimator).__name__}, but model.json's "
            f"method {method} needs {wanted}"
        )
    features = getattr(estimator, "n_features_in_", None)
    if features != POOLED * POOLED:
        raise ModelFileError(
            f"{where}: the estimator takes {features} features, but agrilog's baselines take "
            f"{POOLED * POOLED} (images pooled to {POOLED} x {POOLED})"
        )
    bad = next(_non_finite_arrays(estimator), None)
    if bad is not None:
        raise ModelFileError(f"{where}: {bad[0]} has {bad[1]} values; {FINITE}")


def _non_finite_arrays(owner: Any, prefix: str = "", depth: int = 0) -> Iterator[tuple[str, str]]:
    """(attribute path, NaN | infinite) of the fitted float arrays of an estimator and its trees."""
    from sklearn.base import BaseEstimator
    from sklearn.tree._tree import Tree

    if isinstance(owner, Tree):
        attributes = {"threshold": owner.threshold, "value": owner.value}
    else:
        attributes = vars(owner)
    for name, value in attributes.items():
        path = f"{prefix}{name}"
        items = list(enumerate(value)) if isinstance(value, list | tuple) else [(None, value)]
        for index, item in items:
            where = path if index is None else f"{path}[{index}]"
            if isinstance(item, np.ndarray | float) and np.issubdtype(
                np.asarray(item).dtype, np.floating
            ):
                array = np.asarray(item)
                if np.isnan(array).any():
                    yield where, "NaN"
                elif np.isinf(array).any():
                    yield where, "infinite"
            elif depth < 2 and isinstance(item, BaseEstimator | Tree):
                yield from _non_finite_arrays(item, f"{where}.", depth + 1)
