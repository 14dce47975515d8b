"""atvsnet.nn: the network of the paper: ``config``, ``blocks``, ``features`` (FEM), ``regularization``
(CRM), ``refinement``, ``aggregation`` (AAM, AttSets), ``model``, ``loss`` (Eq. 8), ``freeze`` (stage 2).
Only mvsgeom below it; training, data and files are ``atvsnet.pipelines``."""

from atvsnet.nn.aggregation import AttentionalAggregation
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.features import FeatureExtractor
from atvsnet.nn.freeze import aggregation_parameters, freeze_two_view, unfreeze
from atvsnet.nn.loss import atvsnet_loss, masked_l1
from atvsnet.nn.model import ATVSNet, ATVSNetOutput
from atvsnet.nn.refinement import Refinement
from atvsnet.nn.regularization import CostRegularization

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
]
