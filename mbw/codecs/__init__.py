"""Neutral codecs shared by models and datamodules: heatmap encoding/decoding and crop geometry.

Models (:mod:`mbw.models`) and data (:mod:`mbw.datamodules`) both import these modules and never
each other, as in mmpose's ``codecs``.
"""
