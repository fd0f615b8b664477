"""WorkerConfig from the environment, and the Celery settings that make stage tasks reliable on Redis."""

from pathlib import Path

import pytest

from pentaslice_contracts.jobs import QUEUE
from pentaslice_worker.config import ConfigError, WorkerConfig, celery_settings


def test_defaults_follow_the_data_dir() -> None:
    config = WorkerConfig.from_env({"PENTASLICE_REDIS_URL": "unix:///run/ps/redis.sock", "HOME": "/home/ann"})
    assert config.data_dir == Path("/home/ann/.local/share/pentaslice")
    assert config.artifacts_url == "/home/ann/.local/share/pentaslice/artifacts"
    assert (config.max_attempts, config.soft_time_limit_s, config.time_limit_s) == (3, 1500.0, 1800.0)
    assert config.visibility_timeout_s == 3600.0 and config.limits_below_visibility


def test_every_variable_is_read() -> None:
    config = WorkerConfig.from_env(
        {
            "PENTASLICE_REDIS_URL": "redis://cache:6379/2",
            "PENTASLICE_DATA_DIR": "/srv/ps",
            "PENTASLICE_ARTIFACTS": "s3://bucket/prefix",
            "PENTASLICE_MAX_ATTEMPTS": "5",
            "PENTASLICE_SOFT_TIME_LIMIT_S": "60",
            "PENTASLICE_TIME_LIMIT_S": "90",
            "PENTASLICE_VISIBILITY_TIMEOUT_S": "120",
        }
    )
    assert (config.redis_url, config.data_dir, config.artifacts_url) == (
        "redis://cache:6379/2",
        Path("/srv/ps"),
        "s3://bucket/prefix",
    )
    assert (config.max_attempts, config.soft_time_limit_s, config.time_limit_s, config.visibility_timeout_s) == (
        5,
        60.0,
        90.0,
        120.0,
    )


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({}, "PENTASLICE_REDIS_URL is not set"),
        ({"PENTASLICE_MAX_ATTEMPTS": "many"}, "PENTASLICE_MAX_ATTEMPTS='many' is not a number"),
        ({"PENTASLICE_MAX_ATTEMPTS": "0"}, "must be at least 1"),
        ({"PENTASLICE_TIME_LIMIT_S": "-5"}, "PENTASLICE_TIME_LIMIT_S='-5' must be at least 0.1"),
    ],
)
def test_bad_variables_are_named(env: dict[str, str], message: str) -> None:
    full = {"PENTASLICE_REDIS_URL": "redis://localhost", **env} if env else env
    with pytest.raises(ConfigError, match=message):
        WorkerConfig.from_env(full)


def test_celery_settings_for_reliable_delivery() -> None:
    config = WorkerConfig.from_env(
        {"PENTASLICE_REDIS_URL": "unix:///run/ps/redis.sock", "PENTASLICE_VISIBILITY_TIMEOUT_S": "5"}
    )
    settings = celery_settings(config)
    assert settings["broker_url"] == "redis+socket:///run/ps/redis.sock"
    assert settings["task_acks_late"] and settings["task_reject_on_worker_lost"]
    assert settings["worker_prefetch_multiplier"] == 1
    assert settings["task_default_queue"] == QUEUE and settings["task_ignore_result"]
    assert (settings["task_soft_time_limit"], settings["task_time_limit"]) == (1500.0, 1800.0)
    options = settings["broker_transport_options"]
    assert options["visibility_timeout"] == 5.0
    assert options["unacked_restore_interval"] <= 1.0  # a short timeout is acted on within a second
    assert not settings["worker_send_task_events"] and settings["broker_connection_retry_on_startup"]
    assert not config.limits_below_visibility  # the app logs a warning for such a setup
