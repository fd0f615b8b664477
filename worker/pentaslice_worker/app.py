"""The Celery app of the stage tasks, configured from the environment.

Start a worker with ``celery -A pentaslice_worker.app worker -Q pentaslice --concurrency N --loglevel INFO``
(PENTASLICE_REDIS_URL must be set; see ``config`` for the other variables).
"""

from __future__ import annotations

import logging

from celery import Celery

from pentaslice_worker.config import WorkerConfig, celery_settings

config = WorkerConfig.from_env()
app = Celery("pentaslice")
app.conf.update(celery_settings(config))

if not config.limits_below_visibility:
    logging.getLogger("pentaslice.worker").warning(
        "the task time limit (%g s) is not below the broker's visibility timeout (%g s): a stage that runs"
        " longer than the timeout is handed to a second worker while it still runs",
        config.time_limit_s,
        config.visibility_timeout_s,
    )
