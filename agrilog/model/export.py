"""`agrilog export-model`: the Deep SVDD scorer and its decision rule for the robot.

The exported graph takes (B, 1, n_rho, n_theta) float32 Hough images and returns the raw score
and delta per image. A JSON file beside it carries the Hough parameters the robot must use to
make those images, and the rule.

The graph carries the paper's rule, which maps each score alone. The steady rule is refused: its
hysteresis play holds a state from one frame to the next, which a graph that scores a batch of
independent images cannot carry. Its parameters travel in the sidecar for the robot to apply.
"""

from __future__ import annotations

import io
import json
import logging
import warnings
from pathlib import Path

import torch
from torch import nn

from agrilog.errors import ConfigError, ModelMismatchError
from agrilog.manifest import atomic_output_file, check_output_file, json_keys
from agrilog.model.network import ScoringModule
from agrilog.model.steady import PAPER, STEADY
from agrilog.model.store import Model

# What an `--out` of each format may be called; the first is the default file's.
EXPORT_SUFFIXES = {"torchscript": (".pt", ".pth", ".ts", ".torchscript"), "onnx": (".onnx",)}
EXPORT_FORMATS = {fmt: suffixes[0] for fmt, suffixes in EXPORT_SUFFIXES.items()}


class DeployedModule(nn.Module):
    """Images to (score, delta): the scorer followed by the soft decision rule."""

    def __init__(self, scorer: ScoringModule, threshold: float, sigma_n: float, sigma_a: float):
        super().__init__()
        self.scorer = scorer
        self.threshold, self.sigma_n, self.sigma_a = threshold, sigma_n, sigma_a

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw score and delta of each image."""
        score = self.scorer(images)
        centred = score - self.threshold
        s = torch.where(
            centred < 0, 0.5 + centred / self.sigma_n, 0.5 + centred / self.sigma_a
        ).clamp(0.0, 1.0)
        return score, 1.0 - s


def deployed(model: Model, rule: str | None = PAPER) -> DeployedModule:
    """The model and its paper rule as one torch module, in eval mode, on the CPU."""
    if model.rule.kind_of(rule) == STEADY:
        raise ConfigError(
            f"{model.path}: the steady rule cannot be exported: its hysteresis holds a state "
            "from frame to frame, which a graph scoring independent images cannot carry; "
            "export the paper's rule (the sidecar carries rule.steady for the robot to apply)"
        )
    if model.method != "svdd":
        raise ModelMismatchError(
            f"{model.path}: export-model supports Deep SVDD models, not {model.method}"
        )
    rule = model.rule
    return DeployedModule(
        model.scorer.cpu().eval(),
        rule.threshold,
        max(rule.sigma_normal, 1e-12),
        max(rule.sigma_anomalous, 1e-12),
    ).eval()


def graph_rule_warning(model: Model) -> str | None:
    """Words for a model whose default rule is the steady one: the graph's delta is the paper's."""
    if model.rule.kind != STEADY:
        return None
    return (
        f"{model.path}: the exported delta follows the paper's rule, not the steady rule that "
        "score, evaluate and review use by default (its hysteresis holds a state a graph of "
        "independent images cannot); the sidecar's rule.steady holds it for the robot to apply"
    )


def export_model(
    model: Model,
    fmt: str,
    out: Path | None = None,
    rule: str | None = PAPER,
    *,
    force: bool = False,
) -> Path:
    """Write the model as TorchScript or ONNX (and its sidecar JSON); returns the model file.

    `out` (by default scorer.pt or scorer.onnx in the model's directory) must carry the
    format's suffix, and one that exists (or its sidecar) needs `force`, as every output does.
    """
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected torchscript or onnx")
    out = Path(out) if out else model.path / f"scorer{EXPORT_FORMATS[fmt]}"
    # The scorer and its sidecar are written, and replaced, as a pair: the sidecar tells.
    sidecar = sidecar_of(out)
    pair = (EXPORTED, lambda _file: _is_sidecar(sidecar))
    check_output_file(out, EXPORT_SUFFIXES[fmt], force=force, ours=pair)
    check_output_file(sidecar, (".json",), force=force, ours=pair)
    module = deployed(model, rule)
    example = torch.zeros(2, 1, model.hough.n_rho, model.hough.n_theta)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with torch.no_grad(), atomic_output_file(out) as staging:
            if fmt == "torchscript":
                # Deprecated in recent torch, but what libtorch (C++) on a robot loads today.
                # Into memory, then the file: libtorch's own writer aborts the process on a
                # full disk, where Python's write raises an error that can be reported.
                buffer = io.BytesIO()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    torch.jit.save(torch.jit.trace(module, example), buffer)
                staging.write_bytes(buffer.getvalue())
            else:
                _export_onnx(module, example, staging)
    except OSError as err:
        raise ConfigError(f"{out}: cannot write the exported model ({err.strerror})") from err
    sidecar = {
        "format": fmt,
        "inputs": {"images": ["batch", 1, model.hough.n_rho, model.hough.n_theta]},
        "outputs": ["score", "delta"],
        "hough": model.hough.as_dict(),
        "rule": {**model.rule.as_dict(), "kind": PAPER},
        "graph_rule": PAPER,
        "model": str(model.path),
    }
    with atomic_output_file(sidecar_of(out)) as staging:
        staging.write_text(json.dumps(sidecar, indent=2) + "\n")
    return out


EXPORTED = "a scorer and its sidecar written by `agrilog export-model`"


def sidecar_of(scorer: Path) -> Path:
    """The sidecar JSON of a scorer file: its name with `.json` added (scorer.onnx.json).

    The ONNX and the TorchScript scorer of one model each keep their own.
    """
    return scorer.with_name(scorer.name + ".json")


SIDECAR_KEYS = {"format", "inputs", "outputs", "hough", "rule", "graph_rule"}


def _is_sidecar(path: Path) -> bool:
    """Whether `path` is the JSON that `export_model` writes beside a scorer."""
    return json_keys(path) >= SIDECAR_KEYS


def _export_onnx(module: nn.Module, example: torch.Tensor, out: Path) -> None:
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as err:
        raise ConfigError(
            "ONNX export needs the onnx and onnxscript packages: pip install 'agrilog[export]'"
        ) from err
    batch = torch.export.Dim("batch", min=1, max=4096)
    # The exporter warns about torchvision operators (not used here) and its own deprecations:
    # noise for a user of agrilog, who can do nothing about either.
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            program = torch.onnx.export(
                module,
                (example,),
                input_names=["images"],
                output_names=["score", "delta"],
                dynamic_shapes={"images": {0: batch}},
                dynamo=True,
                verbose=False,
            )
    finally:
        registration.setLevel(level)
    program.save(str(out))
