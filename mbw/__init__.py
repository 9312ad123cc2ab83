"""mbw: multi-view bootstrapping of keypoint labels for articulated objects in video."""

__version__ = "0.1.0"
