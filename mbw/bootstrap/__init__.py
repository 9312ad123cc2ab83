"""The bootstrap loop: the callback that orders the stages, selection, and the run outputs."""

from mbw.bootstrap.callback import BootstrapCallback
from mbw.bootstrap.select import SelectConfig
from mbw.boxes import BoxConfig
from mbw.tracking import FlowConfig

__all__ = ["BootstrapCallback", "BoxConfig", "FlowConfig", "SelectConfig"]
