"""The mission's records on disk."""

from companion.records.records import (
    RECORDS_FORMAT_VERSION,
    CheckpointMeta,
    MissionRecords,
    WeedTarget,
    load_checkpoint,
    read_events,
    targets_geojson,
    weed_targets,
)

__all__ = [
    "RECORDS_FORMAT_VERSION",
    "CheckpointMeta",
    "MissionRecords",
    "WeedTarget",
    "load_checkpoint",
    "read_events",
    "targets_geojson",
    "weed_targets",
]
