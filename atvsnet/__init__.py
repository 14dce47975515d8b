"""atvsnet: A-TVSNet (attentional aggregation of two-view stereo networks) on mvsgeom.

Layers, each importing only those below it: ``atvsnet.cli`` (the command line) >
``atvsnet.pipelines`` (train, evaluate, predict, adapt, reconstruct, ...: plain functions) >
``atvsnet.nn`` (the network of the paper) > mvsgeom. The network's public names
(``atvsnet.nn.__all__``: ``ATVSNet``, ``ATVSNetConfig``, the modules, the loss, the freezing
helpers) are re-exported here, with ``load_pretrained`` and the ``precision`` / ``threads`` modules.
"""

from atvsnet.nn import *  # noqa: F403 - the network's names, listed once in atvsnet.nn
from atvsnet.nn import __all__ as _network
from atvsnet.pipelines import precision, threads
from atvsnet.pipelines.checkpoint import load_pretrained

__version__ = "0.1.0"

__all__ = [*_network, "load_pretrained", "precision", "threads"]
