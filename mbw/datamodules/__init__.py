"""DataModules: the base class a category subclasses, the MBW-Zoo layout and the synthetic scene."""

from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.datamodules.dlc import DeepLabCutDataModule
from mbw.datamodules.synthetic import SyntheticDataModule
from mbw.datamodules.zoo import MBWZooDataModule
from mbw.io.ground_truth import GroundTruth

__all__ = [
    "DeepLabCutDataModule",
    "GroundTruth",
    "MBWZooDataModule",
    "MultiViewKeypointDataModule",
    "SyntheticDataModule",
]
