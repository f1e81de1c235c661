"""A ``torch.utils.data.Dataset`` over the agents of a split, reading scenarios on demand."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import Dataset

from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.scenario import Scenario

STRING_FIELDS: Final = ("scenario_id", "object_type", "split", "c_e", "c_s", "difficulty_class")


class SplitAgentDataset(Dataset):
    """One item per agent of a split manifest, with the agent's trajectory from its scenario.

    An item is a dict:

    * ``scenario_id``, ``object_type``, ``split``, ``c_e``, ``c_s``, ``difficulty_class``: str;
    * ``track_id``: int (the int64 identity of the manifest);
    * ``kalman``: (3,) float32 Kalman difficulty in metres at 2, 4, 6 s (-1 undefined);
      ``kalman_mean``: float;
    * ``history``: (T_hist, 2) float32 x, y in metres, global frame, steps ``0..current``;
      ``history_valid``: (T_hist,) bool; ``history_heading``: (T_hist,) float32 rad;
      ``history_velocity``: (T_hist, 2) float32 m/s;
    * ``future``: (T_fut, 2) float32 x, y in metres; ``future_valid``: (T_fut,) bool.

    With ``transform``, the item is ``transform(item, scenario)`` instead, to build model inputs
    that need the whole scenario (map, neighbours). Scenarios are read through a small LRU cache;
    the manifest is sorted by scenario, so sequential access reads each scenario once.

    Args:
        manifest: the split's manifest rows.
        database: an object with ``get(scenario_id) -> Scenario``.
        transform: optional ``(item, scenario) -> Any``.
        cache_size: scenarios kept in memory per process.
    """

    def __init__(
        self,
        manifest: pa.Table,
        database: Any,
        transform: Callable[[dict[str, Any], Scenario], Any] | None = None,
        cache_size: int = 8,
    ) -> None:
        if cache_size < 1:
            raise ConfigError(f"cache_size must be positive, got {cache_size}")
        self._columns = {
            name: manifest.column(name).to_numpy(zero_copy_only=False).astype(str) for name in STRING_FIELDS
        }
        self._track_id = manifest.column("track_id").to_numpy().astype(np.int64)
        self._kalman = np.stack(
            [
                manifest.column(c).to_numpy().astype(np.float32)
                for c in ("kalman_2s", "kalman_4s", "kalman_6s")
            ],
            1,
        )
        self._kalman_mean = manifest.column("kalman_mean").to_numpy().astype(np.float64)
        self._database = database
        self._transform = transform
        self._cache_size = cache_size
        self._cache: OrderedDict[str, tuple[Scenario, np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._track_id)

    def _scenario(self, scenario_id: str) -> tuple[Scenario, np.ndarray]:
        hit = self._cache.get(scenario_id)
        if hit is not None:
            self._cache.move_to_end(scenario_id)
            return hit
        scenario = self._database.get(scenario_id)
        entry = (scenario, scenario.tracks.int_ids())
        self._cache[scenario_id] = entry
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return entry

    def __getitem__(self, index: int) -> Any:
        if not -len(self) <= index < len(self):
            raise IndexError(f"agent index {index} out of range for {len(self)} agents")
        index = index % len(self)
        sid = self._columns["scenario_id"][index]
        tid = int(self._track_id[index])
        scenario, int_ids = self._scenario(sid)
        rows = np.flatnonzero(int_ids == tid)
        if rows.size == 0:
            raise ManifestError(f"agent ({sid}, {tid}) of the split is not a track of scenario {sid}")
        row = int(rows[0])
        tracks = scenario.tracks
        now = scenario.current_time_index
        item: dict[str, Any] = {name: str(self._columns[name][index]) for name in STRING_FIELDS}
        item["track_id"] = tid
        item["kalman"] = torch.from_numpy(self._kalman[index].copy())
        item["kalman_mean"] = float(self._kalman_mean[index])
        item["history"] = torch.from_numpy(tracks.position[row, : now + 1, :2].astype(np.float32))
        item["history_valid"] = torch.from_numpy(tracks.valid[row, : now + 1].copy())
        item["history_heading"] = torch.from_numpy(tracks.heading[row, : now + 1].astype(np.float32))
        item["history_velocity"] = torch.from_numpy(tracks.velocity[row, : now + 1].astype(np.float32))
        item["future"] = torch.from_numpy(tracks.position[row, now + 1 :, :2].astype(np.float32))
        item["future_valid"] = torch.from_numpy(tracks.valid[row, now + 1 :].copy())
        if self._transform is not None:
            return self._transform(item, scenario)
        return item
