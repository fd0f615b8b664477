"""Pentaslice worker: the pipeline stages as Celery tasks chained per job on a Redis broker.

Importing this package reads no environment and imports nothing heavy: ``pentaslice up`` is
registered from here into every ``pentaslice`` command, so the pipeline and the store load only
when a worker or the launcher actually runs. ``pentaslice_worker.app`` is the Celery app.
"""
