"""``mbw label``: a small local web app to pick frames, click keypoints in every view, accept the
shape prior's multi-view suggestions and review the frames a run flagged.

Modules: :mod:`~mbw.label.storage` (versioned, atomic label files with history),
:mod:`~mbw.label.selection` (k-means frame picking), :mod:`~mbw.label.suggest` (multi-view
proposals and contradiction flags from the NRSfM prior), :mod:`~mbw.label.priors` (the prior
trained in the background), :mod:`~mbw.label.review` (a run's results to review),
:mod:`~mbw.label.server` (the Starlette routes) and the plain HTML/JS pages under ``static/``.
"""
