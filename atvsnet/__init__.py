"""atvsnet: A-TVSNet (attentional aggregation of two-view stereo networks) on mvsgeom.

Layers, each importing only those below it: ``atvsnet.cli`` (the command line) >
``atvsnet.pipelines`` (train, evaluate, predict, adapt, reconstruct, ...: plain functions) >
``atvsnet.nn`` (the network of the paper) > mvsgeom. The network's names are re-exported here.
"""

from atvsnet.nn import (
    ATVSNet,
    ATVSNetConfig,
    ATVSNetOutput,
    AttentionalAggregation,
    CostRegularization,
    FeatureExtractor,
    Refinement,
    aggregation_parameters,
    atvsnet_loss,
    freeze_two_view,
    masked_l1,
    unfreeze,
)
from atvsnet.pipelines import precision, threads
from atvsnet.pipelines.checkpoint import load_pretrained

__version__ = "0.1.0"

__all__ = [
    "ATVSNetConfig",
    "ATVSNet",
    "ATVSNetOutput",
    "FeatureExtractor",
    "CostRegularization",
    "Refinement",
    "AttentionalAggregation",
    "atvsnet_loss",
    "masked_l1",
    "freeze_two_view",
    "unfreeze",
    "aggregation_parameters",
    "load_pretrained",
    "precision",
    "threads",
]
