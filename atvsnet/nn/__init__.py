"""atvsnet.nn: the A-TVSNet network as the paper describes it (``shared/paper/atvsnet.tex``).

``config`` (:class:`ATVSNetConfig`), ``blocks`` (the conv / norm / ReLU units), ``features``
(FEM, Sec. 4.1), ``regularization`` (CRM, Sec. 4.2), ``refinement`` (Sec. 5.1), ``aggregation``
(AAM and AttSets, Sec. 5.2), ``model`` (:class:`ATVSNet`), ``loss`` (Eq. 8) and ``freeze``
(stage 2). It imports only mvsgeom; training, data and files are ``atvsnet.pipelines``.
"""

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
