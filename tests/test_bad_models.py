"""Tampered models (tests/bad_inputs/models.json) are refused at load, in one exact line.

One tiny model of each method is trained once; every recipe alters a copy of it the way a
careless edit, a bad copy or a hostile file would, and every command that loads a model must
refuse it before it reads any input: non-zero exit, the exact line, no traceback, no output.
"""

from __future__ import annotations

import fractions
import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import skops.io
import torch
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from agrilog import __version__
from agrilog.cli.main import app
from agrilog.datasets.dataset import load_dataset
from agrilog.manifest import sha256_of
from agrilog.model.store import load_model
from agrilog.model.train import train_model

from .conftest import FAST

CORPUS = Path(__file__).parent / "bad_inputs"
CASES = {
    name: case
    for name, case in json.loads((CORPUS / "models.json").read_text()).items()
    if not name.startswith("_")
}
IFOREST_TRUST = ["sklearn.tree._tree.Tree"]
runner = CliRunner()


@pytest.fixture(scope="module")
def models(trained, tmp_path_factory):
    """The session's tiny Deep SVDD model and two baselines trained on its dataset."""
    dataset, svdd = trained
    root = tmp_path_factory.mktemp("baselines")
    ocsvm = train_model(dataset, root / "ocsvm", config=replace(FAST, method="ocsvm"))
    iforest = train_model(
        dataset, root / "iforest", config=replace(FAST, method="iforest", trees=8)
    )
    return dataset, {"svdd": svdd.out_dir, "ocsvm": ocsvm.out_dir, "iforest": iforest.out_dir}


# --- the recipes -----------------------------------------------------------------------------


def _keys(path: str) -> list[str | int]:
    """The keys of a dotted path with [i] indexes: `centre[3]` is ['centre', 3]."""
    return [int(k) if k.isdigit() else k for k in re.findall(r"[^.\[\]]+", path)]


def _walk(document, path: str):
    """(container, last key) of a path inside nested dicts and lists."""
    keys = _keys(path)
    container = document
    for key in keys[:-1]:
        container = container[key]
    return container, keys[-1]


def _edit_json(model: Path, step: dict) -> None:
    path = model / "model.json"
    document = json.loads(path.read_text())
    container, key = _walk(document, step.get("set") or step["delete"])
    if "set" in step:
        container[key] = json.loads(step["to"])
    else:
        del container[key]
    path.write_text(json.dumps(document, indent=2))  # NaN and Infinity written as JSON allows


def _edit_tensor(model: Path, step: dict) -> None:
    path = model / "weights.safetensors"
    tensors = load_file(str(path))
    if "add_tensor" in step:
        tensors[step["add_tensor"]] = torch.zeros(3)
    else:
        name, action = step["tensor"], step["do"]
        tensor = tensors[name]
        if action == "delete":
            del tensors[name]
        elif action == "drop_last":
            tensors[name] = tensor[:-1].clone()
        elif action == "flatten":
            tensors[name] = tensor.flatten().clone()
        elif action == "float64":
            tensors[name] = tensor.double()
        elif action == "negative":
            tensors[name] = tensor.clone().index_fill_(0, torch.tensor([0]), -1.0)
        else:
            value = {"nan": float("nan"), "inf": float("inf")}[action]
            tensors[name] = tensor.clone().flatten().index_fill_(0, torch.tensor([1]), value)
            tensors[name] = tensors[name].reshape(tensor.shape)
    save_file(tensors, str(path))


def _edit_skops(model: Path, step: dict, others: dict[str, Path]) -> None:
    path = model / "model.skops"
    if "skops_swap" in step:
        shutil.copyfile(others[step["skops_swap"]] / "model.skops", path)
        return
    estimator = skops.io.load(path, trusted=IFOREST_TRUST)
    target, value = step["skops_attr"], step["to"]
    if value in ("eval", "fraction"):
        setattr(estimator, target, eval if value == "eval" else fractions.Fraction(1, 3))
    elif isinstance(value, int):
        setattr(estimator, target, value)
    else:  # a NaN in a fitted array, which may sit inside a tree (`estimators_[0].tree_...`)
        array = estimator
        for key in _keys(target):
            array = array[key] if isinstance(key, int) else getattr(array, key)
        array.flat[0] = np.nan
    skops.io.dump(estimator, path)


def _rehash_weights(model: Path) -> None:
    """Record the tampered weights' sha256 in model.json: a forged pair, so that the checks
    behind the hash (tensor names, shapes, values) are the ones tried."""
    path = model / "model.json"
    try:
        document = json.loads(path.read_text())
        files = document["files"]
    except (ValueError, KeyError, TypeError):  # model.json itself is what was tampered with
        return
    weights = model / str(files.get("weights", ""))
    if "weights_sha256" in files and weights.is_file():
        files["weights_sha256"] = sha256_of(weights)
        path.write_text(json.dumps(document, indent=2))


def apply(recipe: dict, model: Path, others: dict[str, Path]) -> None:
    """Tamper with the model copy at `model`, step by step."""
    for step in recipe["steps"]:
        if "set" in step or "delete" in step:
            _edit_json(model, step)
        elif "write" in step:
            (model / step["write"]).write_text(step["text"])
            _rehash_weights(model)
        elif "remove" in step:
            (model / step["remove"]).unlink()
        elif "truncate" in step:
            file = model / step["truncate"]
            data = file.read_bytes()
            file.write_bytes(data[: int(len(data) * step["keep"])])
            _rehash_weights(model)
        elif "tensor" in step or "add_tensor" in step:
            _edit_tensor(model, step)
            _rehash_weights(model)
        else:
            _edit_skops(model, step, others)
            _rehash_weights(model)


# --- the commands ----------------------------------------------------------------------------


def _args(command: str, *, model: Path, run: Path, field: Path, dataset: Path, out: Path):
    if command == "score":
        return ["score", str(run), "--model", str(model), "--out", str(out / "scores.parquet")]
    if command == "score-dataset":
        return ["score", str(dataset), "--model", str(model)]
    if command == "evaluate":
        rows = ["--row", "all-test"]
        return ["evaluate", str(run), "--model", str(model), "--field", str(field), *rows]
    if command == "fuse":
        return ["fuse", str(run), "--model", str(model), "--field", str(field), "-q"]
    if command == "export":
        return ["export", str(run), "--model", str(model), "--out", str(out / "review.mcap")]
    return ["export-model", str(model), "--out", str(out / "scorer.pt")]


def _refused(args: list[str], out: Path, expected: str) -> None:
    if args[0] in ("evaluate", "fuse"):
        args = [*args, "--out", str(out / args[0])]
    result = runner.invoke(app, args)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert isinstance(result.exception, SystemExit), repr(result.exception)  # no traceback
    assert result.exit_code == 1, result.output
    assert lines == ["error: " + expected]
    assert not out.exists() or not any(out.iterdir())


def _copy(models, name: str, tmp_path: Path) -> tuple[Path, dict]:
    dataset, trained_models = models
    recipe = CASES[name]
    model = tmp_path / "model"
    shutil.copytree(trained_models[recipe["base"]], model)
    apply(recipe, model, trained_models)
    expected = (
        recipe["error"]
        .replace("{model}", str(model))
        .replace("{version}", __version__)
        .replace("{dataset}", str(dataset))
    )
    return model, expected


@pytest.mark.parametrize("name", sorted(CASES))
def test_tampered_model_is_refused_in_one_line(name, models, field_run, tmp_path):
    dataset, _ = models
    sim, run = field_run
    model, expected = _copy(models, name, tmp_path)
    for command in CASES[name].get("commands", ["score", "evaluate"]):
        out = tmp_path / f"out-{command}"
        out.mkdir()
        _refused(
            _args(command, model=model, run=run, field=sim.field, dataset=dataset, out=out),
            out,
            expected,
        )


@pytest.mark.parametrize("command", ["export-model", "export", "fuse"])
@pytest.mark.parametrize("name", ["rule_threshold_nan", "centre_tensor_wrong_length"])
def test_every_command_loads_models_the_same_way(name, command, models, field_run, tmp_path):
    dataset, _ = models
    sim, run = field_run
    model, expected = _copy(models, name, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    _refused(
        _args(command, model=model, run=run, field=sim.field, dataset=dataset, out=out),
        out,
        expected,
    )


@pytest.mark.parametrize("method", ["svdd", "ocsvm", "iforest"])
def test_untouched_models_still_load_and_score(method, models):
    """The checks and the narrowed skops allowlist refuse nothing agrilog itself writes."""
    dataset, trained_models = models
    images = load_dataset(dataset).images[:16]
    scores = load_model(trained_models[method]).score(images)
    assert scores.shape == (16,) and np.isfinite(scores).all()


def test_weights_of_another_model_beside_this_model_json_are_refused(models, tmp_path):
    dataset, trained_models = models
    model = tmp_path / "mixed"
    shutil.copytree(trained_models["svdd"], model)
    other = tmp_path / "other"
    shutil.copytree(trained_models["svdd"], other)
    tensors = load_file(str(other / "weights.safetensors"))
    name = next(k for k in tensors if k != "centre" and tensors[k].is_floating_point())
    tensors[name] = tensors[name] * 1.01  # another training's weights, the same architecture
    save_file(tensors, str(model / "weights.safetensors"))
    result = runner.invoke(app, ["score", str(dataset), "--model", str(model)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "come from different models" in result.output, result.output
