"""atvsnet: A-TVSNet (attentional aggregation of two-view stereo networks) on mvsgeom.

One model for two and for many views (``ATVSNet``, configured by ``ATVSNetConfig``), its modules,
the paper's loss, stage-2 freezing helpers, and ``atvsnet.data`` (datasets over ``mvsgeom.Scene``).
"""

from atvsnet import precision, threads
from atvsnet.aggregation import AttentionalAggregation
from atvsnet.config import ATVSNetConfig
from atvsnet.features import FeatureExtractor
from atvsnet.freeze import aggregation_parameters, freeze_two_view, unfreeze
from atvsnet.loss import atvsnet_loss, masked_l1
from atvsnet.model import ATVSNet, ATVSNetOutput
from atvsnet.refinement import Refinement
from atvsnet.regularization import CostRegularization
from atvsnet.checkpoint import load_pretrained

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
