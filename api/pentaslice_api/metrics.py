"""Prometheus text for /metrics, rendered from the job store's counters on each scrape."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.process_collector import ProcessCollector
from prometheus_client.registry import Collector


class _StoreStats(Collector):
    def __init__(self, stats: dict[str, Any]) -> None:
        self.stats = stats

    def collect(self) -> Iterator[Metric]:
        jobs = GaugeMetricFamily("pentaslice_jobs", "Jobs by status.", labels=["status"])
        for status, count in sorted(self.stats["jobs"].items()):
            jobs.add_metric([status], count)
        yield jobs
        durations = HistogramMetricFamily(
            "pentaslice_stage_duration_seconds", "Wall time of finished pipeline stages.", labels=["stage"]
        )
        for stage, entry in sorted(self.stats["stages"].items()):
            buckets = [(bound, count) for bound, count in entry["buckets"].items()]
            durations.add_metric([stage], buckets, sum_value=entry["sum_s"])
        yield durations
        yield GaugeMetricFamily(
            "pentaslice_queue_depth", "Stage tasks waiting in the Celery queue.", value=self.stats["queue_depth"]
        )


def render_metrics(stats: dict[str, Any]) -> bytes:
    """The Prometheus text exposition of ``JobStore.stats()`` plus this process's CPU and memory."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(_StoreStats(stats))
    ProcessCollector(namespace="pentaslice_api", registry=registry)
    return generate_latest(registry)
