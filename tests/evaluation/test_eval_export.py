"""The Argoverse 2 export: one row per (scenario, track, mode), rebuilt the way AV2's reader does."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from eval_testdata import make_gt, predictions_for

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.export import AV2_COLUMNS, export_av2


def test_av2_layout_round_trip(tmp_path):
    sub = predictions_for(make_gt(20), None)
    path = sub.write(tmp_path / "parts", shard_size=6)
    out = export_av2(path, tmp_path / "av2.parquet", batch_agents=4)
    table = pq.read_table(out)
    assert tuple(table.column_names) == AV2_COLUMNS
    assert table.num_rows == len(sub) * 6
    assert str(table.schema.field("track_id").type) == "string"
    pandas = pytest.importorskip("pandas")
    df = table.to_pandas()
    assert isinstance(df, pandas.DataFrame)
    # As av2's ChallengeSubmission.from_parquet: group by (scenario, track), stack x and y.
    for (scenario_id, track_id), group in df.groupby(["scenario_id", "track_id"], sort=False):
        row = np.flatnonzero((sub.scenario_id == scenario_id) & (sub.track_id == int(track_id)))[0]
        xy = np.stack(
            [
                np.stack(group["predicted_trajectory_x"].tolist()),
                np.stack(group["predicted_trajectory_y"].tolist()),
            ],
            axis=-1,
        )
        np.testing.assert_array_equal(xy, sub.trajectories[row, :, :60])
        np.testing.assert_allclose(group["probability"].to_numpy(), sub.probabilities[row], rtol=1e-7)


def test_horizon_is_configurable_and_checked(tmp_path):
    sub = predictions_for(make_gt(6), None)
    out = export_av2(sub, tmp_path / "av2.parquet", horizon=80)
    assert len(pq.read_table(out).column("predicted_trajectory_x")[0].as_py()) == 80
    with pytest.raises(ConfigError, match="horizon"):
        export_av2(sub, tmp_path / "x.parquet", horizon=81)
