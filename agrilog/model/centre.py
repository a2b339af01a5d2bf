"""The Deep SVDD centre c, fixed once from the untrained network before training starts.

BatchNorm needs care here: a first sweep in train mode (cumulative averages) sets the running
statistics to those of the training data, then c is the mean feature in eval mode, the mode in
which the network scores. Components of c closer to zero than `eps` are pushed to +-eps, since a
zero unit is trivially matched by zero weights.
"""

from __future__ import annotations

import torch

from agrilog.datasets.cache import Images
from agrilog.errors import TrainingError
from agrilog.model.data import batch_tensor
from agrilog.model.network import BackgroundNet


def _batchnorms(net: torch.nn.Module) -> list[torch.nn.BatchNorm2d]:
    return [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]


def initial_centre(
    net: BackgroundNet, images: Images, batch_size: int, eps: float, device: torch.device
) -> torch.Tensor:
    """c: the mean eval-mode feature after BatchNorm has seen the training data (module doc).

    Two streamed passes; the features (128 floats a sample) are kept for the mean.
    """
    norms = _batchnorms(net)
    for bn in norms:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the whole pass
    net.train()
    with torch.no_grad():
        for batch in images.batches(batch_size):
            if len(batch) > 1:
                net(batch_tensor(batch, device))
    for bn in norms:
        bn.momentum = 0.1
    net.eval()
    with torch.no_grad():
        features = torch.cat([net(batch_tensor(b, device)) for b in images.batches(batch_size)])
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
