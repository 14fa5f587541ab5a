"""The mission's records on disk.

``MissionRecords`` (:mod:`companion.records.records`) writes one mission's directory; its files
are replaced with :func:`atomic_write` (:mod:`companion.records.atomic`), the event log is
:mod:`companion.records.events` and the map checkpoints :mod:`companion.records.checkpoint`. The
weed targets are computed by :mod:`mission.targets` and re-exported here.
"""

from companion.records.atomic import atomic_write
from companion.records.checkpoint import RECORDS_FORMAT_VERSION, CheckpointMeta, load_checkpoint
from companion.records.events import read_events
from companion.records.records import MissionRecords
from mission.targets import WeedTarget, targets_geojson, weed_targets

__all__ = [
    "RECORDS_FORMAT_VERSION",
    "CheckpointMeta",
    "MissionRecords",
    "WeedTarget",
    "atomic_write",
    "load_checkpoint",
    "read_events",
    "targets_geojson",
    "weed_targets",
]
