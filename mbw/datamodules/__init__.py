"""DataModules: the base class a category subclasses, the MBW-Zoo layout and the synthetic scene."""

from mbw.datamodules.base import GroundTruth, MultiViewKeypointDataModule
from mbw.datamodules.dlc import DeepLabCutDataModule
from mbw.datamodules.synthetic import SyntheticDataModule
from mbw.datamodules.zoo import MBWZooDataModule

__all__ = [
    "DeepLabCutDataModule",
    "GroundTruth",
    "MBWZooDataModule",
    "MultiViewKeypointDataModule",
    "SyntheticDataModule",
]
