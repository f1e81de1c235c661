"""Key names the ScenarioNet reader and writer add to a scenario's ``extra_metadata`` and map features.

A module of its own so that ``io.scenarionet`` (which writes and reads them) and ``io.validate``
(which checks them) both import it, instead of each other.
"""

from __future__ import annotations

from typing import Final

SD_TRACKS_KEY: Final = "sd_tracks"  # extra_metadata: {track_id: leftover SD track fields}
SD_TOP_LEVEL_KEY: Final = "sd_top_level"  # extra_metadata: unknown top-level SD keys
CURRENT_INDEX_FLAG_KEY: Final = "current_time_index_inferred"  # extra_metadata: rule used
TIMESTAMPS_FLAG_KEY: Final = "timestamps_inferred"  # extra_metadata: True when ts was missing
# SD map-feature key naming the model group when type and geometry alone would mislead a reader
# (e.g. a road edge of type "UNKNOWN"); written only in that case, consumed on read.
GROUP_MARKER_KEY: Final = "longcomp_group"
# Metadata keys the model represents; extra_metadata never overrides them on write.
MODELLED_METADATA_KEYS: Final = frozenset(
    {
        "id",
        "dataset",
        "ts",
        "track_length",
        "current_time_index",
        "sdc_id",
        "sdc_track_index",
        "tracks_to_predict",
        "objects_of_interest",
        "object_summary",
        "number_summary",
    }
)
# The SD lane fields the model represents; any other key of a lane is kept as an extra.
LANE_KEYS: Final = frozenset(
    {
        "type",
        "polyline",
        "speed_limit_mph",
        "entry_lanes",
        "exit_lanes",
        "left_neighbor",
        "right_neighbor",
        "left_boundaries",
        "right_boundaries",
        "interpolating",
    }
)
