"""The agent-centric cache: map pieces, focal frames, invariances, sharding, resumption, batches."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from bl_scenes import focal_keys, make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.baselines.common import extract_focal, to_local
from longcomp_bench.baselines.mtr.data import (
    AGENT_FEATURE_DIM,
    MAP_TYPES,
    AgentCentricConfig,
    AgentCentricDataset,
    IndexBatches,
    build_cache,
    map_pieces,
    scenario_samples,
)
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.scenario import Lane, MapFeatures, Polygon, Polyline, StopSign
from longcomp_bench.parallel import SequentialExecutor

SMALL = AgentCentricConfig(max_neighbors=8, max_polylines=24, scenarios_per_shard=2)


def _build(tmp_path, scenarios, config=SMALL, name="cache", **kwargs):
    sid, tid = focal_keys(scenarios)
    kalman = np.arange(len(tid) * 3, dtype=float).reshape(-1, 3)
    return build_cache(
        scenarios,
        sid,
        tid,
        tmp_path / name,
        config=config,
        kalman=kalman,
        executor=SequentialExecutor(progress=False),
        **kwargs,
    )


def test_map_pieces_resample_and_cut():
    xs = np.linspace(0.0, 100.0, 11)
    lane = Lane(id="l", lane_type="LANE_FREEWAY", polyline=np.stack([xs, np.zeros(11), np.zeros(11)], 1))
    sign = StopSign(id="s", position=np.array([5.0, 5.0, 0.0]))
    square = Polygon(
        id="c", kind="CROSSWALK", polygon=np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], float)
    )
    scenario = dataclasses.replace(
        make_scenario(0), map=MapFeatures(lanes=(lane,), stop_signs=(sign,), crosswalks=(square,))
    )
    pieces = map_pieces(scenario, AgentCentricConfig(point_spacing_m=0.5))
    types = [MAP_TYPES[t] for t in pieces.type_index]
    # 100 m at 0.5 m: 201 samples -> 11 pieces; the stop sign is one point; the closed 8 m outline 17 samples.
    assert types == ["LANE_FREEWAY"] * 11 + ["STOP_SIGN"] + ["CROSSWALK"]
    counts = pieces.valid.sum(axis=1)
    np.testing.assert_array_equal(counts, [20] * 10 + [1, 1, 17])
    lane_pts = pieces.points[:11][pieces.valid[:11]]
    np.testing.assert_allclose(lane_pts[:, 0], np.arange(201) * 0.5, atol=1e-9)
    np.testing.assert_allclose(pieces.points[11, 0], [5.0, 5.0])
    outline = pieces.points[12][pieces.valid[12]]
    np.testing.assert_allclose(
        outline[[0, 4, 8, 12, 16]], [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]], atol=1e-9
    )


def test_samples_are_in_the_focal_frame(tmp_path):
    scenario = make_scenario(1)
    sid, tid = focal_keys([scenario])
    ds = AgentCentricDataset(_build(tmp_path, [scenario]))
    batch = ds[np.arange(len(ds))]
    assert batch["agent_features"].shape == (len(tid), 9, 11, AGENT_FEATURE_DIM)
    focal_now = batch["agent_features"][:, 0, -1].numpy()
    np.testing.assert_allclose(focal_now[:, 0:2], 0.0, atol=1e-4)  # at the origin ...
    np.testing.assert_allclose(focal_now[:, 6:8], [[0.0, 1.0]] * len(tid), atol=1e-6)  # ... heading along x
    agents = extract_focal(scenario, ds.track_id)
    pose = np.stack(
        [agents.history_xy[:, -1, 0], agents.history_xy[:, -1, 1], agents.history_heading[:, -1]], 1
    )
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    d = agents.future_xy - pose[:, None, :2]
    by_hand = np.stack(
        [c[:, None] * d[..., 0] + s[:, None] * d[..., 1], -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]],
        -1,
    )
    valid = batch["future_valid"].numpy()
    np.testing.assert_array_equal(valid, agents.future_valid)
    np.testing.assert_allclose(batch["future_xy"].numpy()[valid], by_hand[valid], atol=1e-3)
    np.testing.assert_allclose(batch["pose"].numpy(), pose, atol=1e-9)
    # Every feature is zero at invalid steps, and the timestep one-hot marks the step.
    feats, av = batch["agent_features"].numpy(), batch["agent_valid"].numpy()
    assert np.all(feats[~av] == 0)
    np.testing.assert_array_equal(
        feats[..., 15:26].argmax(-1)[av], np.broadcast_to(np.arange(11), av.shape)[av]
    )
    np.testing.assert_array_equal(batch["kalman"].numpy(), np.arange(len(tid) * 3).reshape(-1, 3))


def test_neighbors_are_nearest_first_and_padded(tmp_path):
    scenario = make_scenario(2, n_agents=6)
    sample = scenario_samples(scenario, focal_keys([scenario])[1], SMALL)
    assert sample.neighbors.shape == (4, 8)
    assert np.all(sample.neighbors[:, 5:] == -1)  # 5 other tracks, 8 slots
    last_xy = sample.track_xy[np.arange(len(sample.track_xy)), 10]
    for f in range(4):
        row = sample.neighbors[f][sample.neighbors[f] >= 0]
        assert sample.focal_track[f] not in row
        d = np.linalg.norm(last_xy[row] - (sample.pose[f, :2] - sample.origin), axis=1)
        assert np.all(np.diff(d) >= -1e-3)


def _transform(scenario, angle, shift):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])

    def pts(p):
        out = p.copy()
        out[..., :2] = p[..., :2] @ rot.T + shift
        return out

    t = scenario.tracks
    tracks = dataclasses.replace(
        t,
        position=np.where(t.valid[..., None], pts(t.position), 0.0),
        velocity=t.velocity @ rot.T,
        heading=t.heading + angle,
    )
    m = scenario.map
    new_map = MapFeatures(
        lanes=tuple(dataclasses.replace(x, polyline=pts(x.polyline)) for x in m.lanes),
        road_lines=tuple(Polyline(x.id, x.kind, pts(x.polyline)) for x in m.road_lines),
        road_edges=tuple(Polyline(x.id, x.kind, pts(x.polyline)) for x in m.road_edges),
        stop_signs=tuple(StopSign(x.id, pts(x.position[None])[0]) for x in m.stop_signs),
        crosswalks=tuple(Polygon(x.id, x.kind, pts(x.polygon)) for x in m.crosswalks),
    )
    return dataclasses.replace(scenario, tracks=tracks, map=new_map)


def test_rotation_and_translation_leave_samples_unchanged(tmp_path):
    scenario = make_scenario(4)
    moved = _transform(scenario, 1.1, np.array([-3000.0, 4200.0]))
    a = AgentCentricDataset(_build(tmp_path, [scenario], name="a"))
    b = AgentCentricDataset(_build(tmp_path, [moved], name="b"))
    ba, bb = a[np.arange(len(a))], b[np.arange(len(b))]
    for name in ("agent_features", "agent_position", "map_points", "future_xy", "future_velocity"):
        np.testing.assert_allclose(ba[name].numpy(), bb[name].numpy(), atol=5e-3, err_msg=name)
    for name in ("agent_valid", "map_valid", "map_type", "future_valid", "focal_type"):
        np.testing.assert_array_equal(ba[name].numpy(), bb[name].numpy(), err_msg=name)


def test_batches_do_not_depend_on_sharding_or_batching(tmp_path):
    scenarios = [make_scenario(i) for i in range(5)]
    one = AgentCentricDataset(
        _build(tmp_path, scenarios, dataclasses.replace(SMALL, scenarios_per_shard=5), "one")
    )
    many = AgentCentricDataset(
        _build(tmp_path, scenarios, dataclasses.replace(SMALL, scenarios_per_shard=2), "many")
    )
    assert len(one.shard_names) == 1 and len(many.shard_names) == 3
    idx = np.array([19, 0, 7, 12, 3])
    x, y = one[idx], many[idx]
    for name in x:
        np.testing.assert_array_equal(x[name].numpy(), y[name].numpy(), err_msg=name)
    single = many[7]
    for name in x:
        np.testing.assert_array_equal(single[name].numpy(), y[name][2].numpy(), err_msg=name)
    np.testing.assert_array_equal(one.track_id, many.track_id)


def test_build_is_resumable_and_deterministic(tmp_path):
    scenarios = [make_scenario(i) for i in range(4)]
    root = _build(tmp_path, scenarios)
    first = {p.relative_to(root): p.read_bytes() for p in root.rglob("*.npy")}
    (root / "shard-00001" / "done.json").unlink()
    (root / "cache.json").unlink()
    stamp = (root / "shard-00000" / "track_xy.npy").stat().st_mtime_ns
    _build(tmp_path, scenarios)
    assert (root / "shard-00000" / "track_xy.npy").stat().st_mtime_ns == stamp  # finished shard kept
    second = {p.relative_to(root): p.read_bytes() for p in root.rglob("*.npy")}
    assert first == second
    meta = json.loads((root / "cache.json").read_text())
    assert meta["num_samples"] == 16 and not meta["has_latent"]


def test_kalman_defaults_to_the_features_stage(tmp_path):
    from longcomp_bench.features.difficulty import kalman_difficulty

    scenario = make_scenario(5)
    sid, tid = focal_keys([scenario])
    root = build_cache([scenario], sid, tid, tmp_path / "k", config=SMALL, executor=SequentialExecutor(False))
    agents = extract_focal(scenario, tid)
    expected = kalman_difficulty(
        agents.history_xy, agents.history_valid, agents.future_xy, agents.future_valid
    )
    np.testing.assert_allclose(AgentCentricDataset(root).column("kalman"), expected, rtol=1e-6)


def test_errors_name_what_is_wrong(tmp_path):
    scenario = make_scenario(6)
    with pytest.raises(ManifestError, match="scn0006"):
        build_cache([scenario], ["scn0006"], [12345], tmp_path / "x", config=SMALL, kalman=np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="latents"):
        build_cache(
            [scenario],
            ["scn0006"],
            [100],
            tmp_path / "y",
            config=SMALL,
            kalman=np.zeros((1, 3)),
            latent=np.zeros((1, 5)),
        )
    with pytest.raises(ManifestError, match="cache.json"):
        AgentCentricDataset(tmp_path / "absent")


def test_latents_are_stored_per_agent(tmp_path):
    scenarios = [make_scenario(i) for i in range(2)]
    sid, tid = focal_keys(scenarios)
    latent = np.random.default_rng(0).normal(size=(len(tid), 32)).astype(np.float32)
    ds = AgentCentricDataset(_build(tmp_path, scenarios, latent=latent))
    assert ds.has_latent
    np.testing.assert_array_equal(ds.column("latent"), latent)  # cache order = grouped key order here


def test_index_batches_partition_the_global_batch():
    global_batches = IndexBatches(50, 8, seed=3, epoch=2).batches()
    ranks = [IndexBatches(50, 8, seed=3, epoch=2, rank=r, world_size=2).batches() for r in range(2)]
    assert len(ranks[0]) == len(ranks[1]) == len(global_batches) == 7
    assert all(len(b) == 4 for r in ranks for b in r)
    assert set(np.concatenate(ranks[0] + ranks[1]).tolist()) == set(range(50))
    np.testing.assert_array_equal(np.sort(np.concatenate(global_batches)), np.arange(50))
    assert not np.array_equal(
        np.concatenate(global_batches), np.concatenate(IndexBatches(50, 8, 3, 3).batches())
    )
    with pytest.raises(ConfigError):
        IndexBatches(50, 7, world_size=2).batches()


def test_to_local_inverts_to_global():
    from longcomp_bench.baselines.common import to_global

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 7, 2)) * 100
    origin, heading = rng.normal(size=(5, 2)) * 1000, rng.uniform(-3, 3, 5)
    np.testing.assert_allclose(to_global(to_local(pts, origin, heading), origin, heading), pts, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 200),
    per_rank=st.integers(1, 9),
    world=st.integers(1, 4),
    seed=st.integers(0, 9),
    epoch=st.integers(0, 5),
)
def test_index_batches_cover_every_sample_on_every_world_size(n, per_rank, world, seed, epoch):
    batch = per_rank * world
    ranks = [IndexBatches(n, batch, seed, epoch, rank=r, world_size=world).batches() for r in range(world)]
    assert len({len(r) for r in ranks}) == 1  # DDP needs the same number of steps everywhere
    if world > 1:
        assert all(len(b) == per_rank for r in ranks for b in r)
    seen = np.concatenate([np.concatenate(r) for r in ranks])
    assert set(seen.tolist()) == set(range(n))
    assert len(seen) - n < batch  # only the last global batch wraps around


def test_worker_processes_write_the_same_bytes(tmp_path):
    from longcomp_bench.io.database import write_database
    from longcomp_bench.parallel import ProcessExecutor

    scenarios = [make_scenario(i) for i in range(4)]
    db = write_database(scenarios, tmp_path / "db", progress=False)
    sid, tid = focal_keys(scenarios)
    kalman = np.zeros((len(tid), 3))
    seq = build_cache(
        db,
        sid,
        tid,
        tmp_path / "seq",
        config=SMALL,
        kalman=kalman,
        executor=SequentialExecutor(progress=False),
    )
    par = build_cache(
        db,
        sid,
        tid,
        tmp_path / "par",
        config=SMALL,
        kalman=kalman,
        executor=ProcessExecutor(workers=2, progress=False),
    )
    files = sorted(p.relative_to(seq) for p in seq.rglob("*.npy"))
    assert files == sorted(p.relative_to(par) for p in par.rglob("*.npy")) and len(files) > 20
    for name in files:
        assert (seq / name).read_bytes() == (par / name).read_bytes(), name


@pytest.mark.parametrize("kind", ["folder", "in_memory"])
def test_resume_rebuilds_the_shards_whose_scenarios_changed(tmp_path, capfd, kind):
    from longcomp_bench.io.database import write_database

    scenarios = [make_scenario(i) for i in range(4)]
    # Same ids and focal agents, other motion: what a rewritten database holds under the same names.
    changed = scenarios[:2] + [
        make_scenario(10 + i, scenario_id=scenarios[2 + i].scenario_id) for i in range(2)
    ]
    sid, tid = focal_keys(scenarios)
    assert [a.tolist() for a in focal_keys(changed)] == [sid.tolist(), tid.tolist()]
    kalman = np.zeros((len(tid), 3))

    def build(source, out):
        return build_cache(
            source, sid, tid, out, config=SMALL, kalman=kalman, executor=SequentialExecutor(False)
        )

    if kind == "folder":
        db = write_database(scenarios, tmp_path / "db", progress=False)
        root = build(db, tmp_path / "cache")
        write_database(changed, db, progress=False)
        capfd.readouterr()
        build(db, root)
    else:
        root = build(scenarios, tmp_path / "cache")
        capfd.readouterr()
        build(changed, root)
    err = capfd.readouterr().err
    assert "shard-00001: rebuilding it" in err and "shard-00000" not in err
    fresh = build(changed, tmp_path / "fresh")
    files = sorted(p.relative_to(fresh) for p in fresh.rglob("*.npy"))
    for name in files:
        assert (root / name).read_bytes() == (fresh / name).read_bytes(), name
