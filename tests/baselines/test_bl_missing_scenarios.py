"""Every predictor refuses keys whose scenarios the database lacks with ManifestError naming them, not KeyError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bl_scenes import focal_keys, make_scenario

from longcomp_bench.baselines.common import InMemoryScenarios
from longcomp_bench.baselines.cv import ConstantVelocity
from longcomp_bench.baselines.kalman import KalmanBaseline
from longcomp_bench.baselines.mtr.data import AgentCentricConfig, build_cache
from longcomp_bench.errors import ManifestError
from longcomp_bench.io.database import write_database
from longcomp_bench.parallel import SequentialExecutor


@pytest.fixture(scope="module")
def small_db(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """A database holding two of four scenarios, and the focal keys of all four."""
    scenarios = [make_scenario(i) for i in range(4)]
    db = write_database(scenarios[:2], tmp_path_factory.mktemp("db") / "db", progress=False)
    return db, scenarios


@pytest.mark.parametrize("forecaster", [ConstantVelocity(), KalmanBaseline()], ids=["cv", "kalman"])
def test_history_baselines_name_the_missing_scenarios(small_db, forecaster) -> None:
    db, scenarios = small_db
    sid, tid = focal_keys(scenarios)
    missing = sorted({scenarios[2].scenario_id, scenarios[3].scenario_id})
    with pytest.raises(
        ManifestError,
        match=rf"2 of 4 scenarios of the {len(tid)} agents given to "
        rf"{forecaster.name} are missing from database .*{missing[0]}, {missing[1]}",
    ):
        forecaster.predict(db, sid, tid)
    with pytest.raises(ManifestError, match=f"{missing[0]}, {missing[1]}"):  # loaded scenarios too
        forecaster.predict(InMemoryScenarios(tuple(scenarios[:2])), sid, tid)
    known = np.isin(sid, [s.scenario_id for s in scenarios[:2]])
    assert len(forecaster.predict(db, sid[known], tid[known])) == known.sum()


def test_a_source_with_only_get_gets_the_package_error_too(small_db) -> None:
    _, scenarios = small_db

    class OnlyGet:  # a user's own source: no scenario_ids to check up front
        def get(self, scenario_id: str):
            raise KeyError(scenario_id)

    sid, tid = focal_keys(scenarios[:1])
    with pytest.raises(
        ManifestError, match=rf"scenario '{scenarios[0].scenario_id}' is not in database OnlyGet"
    ):
        ConstantVelocity().predict(OnlyGet(), sid, tid)


def test_agent_centric_cache_refuses_before_building_any_shard(small_db, tmp_path: Path) -> None:
    db, scenarios = small_db
    sid, tid = focal_keys(scenarios)
    with pytest.raises(ManifestError, match=r"2 of 4 scenarios of the .* agents of cache .* are missing"):
        build_cache(
            db,
            sid,
            tid,
            tmp_path / "cache",
            config=AgentCentricConfig(scenarios_per_shard=1),
            executor=SequentialExecutor(progress=False),
        )
    assert not (tmp_path / "cache").exists()
