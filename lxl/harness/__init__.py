"""The harness around the model: the training app and its Trainer, the evaluation app, the sweep runner, the
prediction loop, checkpoints, run folders, run-configuration checks and the run-time helpers they share.

Imports point one way: the apps (``train``, ``evaluate``, ``sweep``) use ``trainer``, ``predict``,
``checkpoint``, ``rundir``, ``config`` and ``runtime``; none of those imports an app.
"""
