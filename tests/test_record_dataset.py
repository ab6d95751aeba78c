"""Recording real rendered frames into a LeRobotDataset v3.0 and reading it back with
pyarrow and PyAV only.

Three episodes are recorded from the MuJoCo robot (the four cameras rendered, shadows and
multisampling off as the perception stream renders them): episode A (failure), episode B
(discarded), episode C (success). The right arm's scripted modes are
natural → fine → recovering → natural.
"""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from record_helpers import anchors_msg, state_msg

import cafe
from cafe.record import MODE_LABELS, DatasetRecorder, EpisodeContext, FrameStatus, load_episode
from cafe.record import layout as L
from cafe.record.reader import decode_video, load_episodes_meta, load_info
from cafe.robot.mujoco_model import EYE_CAMERAS, WRIST_CAMERAS
from tests.perception_helpers import gl_or_skip

CAMERAS = [*EYE_CAMERAS.values(), *WRIST_CAMERAS.values()]
SCRIPT = ["natural"] * 4 + ["fine"] * 4 + ["recovering"] * 3 + ["natural"] * 3
"""Right-arm mode per frame (14 frames per episode)."""
PSNR_MIN_DB = 34.0
"""Decoded vs rendered frame, per frame and camera: H.264 CRF 23, yuv420p (chroma
sub-sampled 2x2, so single edge pixels may be far off; measured 38–43 dB here)."""
MEAN_ABS_MAX = 3.0
"""Mean absolute pixel error per frame and camera [8-bit levels] (measured ≤ 1.6)."""


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def _record_episode(rec, robot, home, task, k0, rendered):
    """Drive the arms through a small motion from `home`, render, record."""
    rec.start_episode(task)
    frames = {c: [] for c in CAMERAS}
    for i, mode in enumerate(SCRIPT):
        k = k0 + i
        for s in home:
            q = home[s].copy()
            q[0] += 0.04 * i * (1 if s == "left" else -1)
            q[3] += 0.03 * i
            robot.set_arm_state(s, q)
        images = {c: robot.render(c) for c in CAMERAS}
        t = 10.0 + k / 30
        st = state_msg(k, t, {"left": "natural", "right": mode}, robot, closed=i >= 6)
        an = anchors_msg(k, t, {"left": False, "right": mode == "fine"})
        assert rec.add_frame(images, st, an, t) is FrameStatus.RECORDED
        for c in CAMERAS:
            frames[c].append(images[c])
    rendered.append(frames)
    return frames


@pytest.fixture(scope="module")
def dataset(cfg, tmp_path_factory):
    gl_or_skip()
    from cafe.robot.mujoco_backend import MujocoRobot

    robot = MujocoRobot(cfg)
    robot.start()
    robot.model.light_castshadow[:] = 0
    robot.model.vis.quality.offsamples = 0
    root = tmp_path_factory.mktemp("rec") / "demos"
    shapes = {c: (robot.cameras.by_name(c).height, robot.cameras.by_name(c).width) for c in CAMERAS}
    rec = DatasetRecorder(root, cameras=shapes, context=EpisodeContext.from_config(cfg))
    saved = []
    home = {s: robot.read_state().arms[s].q.copy() for s in ("left", "right")}
    _record_episode(rec, robot, home, "put the red cube in the bowl", 0, saved)
    a = rec.save_episode(success=False)
    _record_episode(rec, robot, home, "put the red cube in the bowl", 100, [])
    rec.discard_episode()
    _record_episode(rec, robot, home, "stack the blocks", 200, saved)
    c = rec.save_episode(success=True)
    status = rec.status()
    rec.close()
    robot.stop()
    return {
        "root": root,
        "rendered": saved,
        "summaries": (a, c),
        "status": status,
        "shapes": shapes,
    }


def test_layout_and_info(dataset):
    root = dataset["root"]
    info = load_info(root)
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 30
    assert info["total_episodes"] == 2 and info["total_frames"] == 2 * len(SCRIPT)
    assert info["total_tasks"] == 2 and info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"]["teleop.mode"]["labels"] == list(MODE_LABELS)
    for c, (h, w) in dataset["shapes"].items():
        ft = info["features"][f"observation.images.{c}"]
        assert ft["dtype"] == "video" and ft["shape"] == [h, w, 3]
        assert ft["info"]["video.codec"] == "h264" and ft["info"]["video.fps"] == 30
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    # The discarded episode left nothing; no temporary file remains.
    assert not [f for f in files if f.endswith(".partial")]
    assert [f for f in files if f.startswith("data/")] == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
    ]
    assert len([f for f in files if f.startswith("videos/")]) == 2 * len(CAMERAS)
    assert {"meta/info.json", "meta/stats.json", "meta/tasks.parquet"} <= set(files)
    tasks = pq.read_table(root / L.TASKS_PATH).to_pydict()
    assert tasks == {
        "task_index": [0, 1],
        "task": ["put the red cube in the bowl", "stack the blocks"],
    }


def test_rows_match_video_frames_and_indices_are_contiguous(dataset):
    root = dataset["root"]
    n = len(SCRIPT)
    next_index = 0
    for e in range(2):
        ep = load_episode(root, e)
        assert ep.meta["length"] == n
        assert (ep.meta["dataset_from_index"], ep.meta["dataset_to_index"]) == (e * n, e * n + n)
        np.testing.assert_array_equal(ep.data["index"], np.arange(next_index, next_index + n))
        np.testing.assert_array_equal(ep.data["frame_index"], np.arange(n))
        np.testing.assert_array_equal(ep.data["episode_index"], np.full(n, e))
        np.testing.assert_array_equal(ep.data["task_index"], np.full(n, e))
        # timestamp is exactly frame_index / fps (float32 as LeRobot stores it)
        np.testing.assert_array_equal(ep.data["timestamp"], (np.arange(n) / 30).astype(np.float32))
        next_index += n
        for key, frames in ep.videos.items():
            assert frames.shape[0] == n, key
            np.testing.assert_allclose(ep.video_times[key], np.arange(n) / 30, atol=1e-9)
            assert ep.meta[f"videos/{key}/from_timestamp"] == 0.0
            assert ep.meta[f"videos/{key}/to_timestamp"] == pytest.approx(n / 30)


def test_decoded_frames_match_rendered(dataset):
    root = dataset["root"]
    for e, rendered in enumerate(dataset["rendered"]):
        ep = load_episode(root, e)
        for cam in CAMERAS:
            decoded = ep.videos[f"observation.images.{cam}"]
            for i, ref in enumerate(rendered[cam]):
                assert decoded[i].shape == ref.shape
                assert _psnr(decoded[i], ref) >= PSNR_MIN_DB, (e, cam, i)
                assert np.abs(decoded[i].astype(int) - ref).mean() <= MEAN_ABS_MAX, (e, cam, i)
            # frames differ from each other (the arms moved), so a shifted video would fail
            assert _psnr(decoded[-1], rendered[cam][0]) < _psnr(decoded[-1], rendered[cam][-1])


def test_state_action_and_mode_labels(dataset):
    ep = load_episode(dataset["root"], 1, videos=False)
    mode = ep.data["teleop.mode"]
    assert set(mode[:, 0]) == {MODE_LABELS.index("natural")}
    right = [MODE_LABELS[m] for m in mode[:, 1]]
    runs = [m for i, m in enumerate(right) if i == 0 or right[i - 1] != m]
    assert runs == ["natural", "fine", "recovering", "natural"]
    assert right == SCRIPT
    vis = ep.data["teleop.wrist_view_visible"]
    assert vis.dtype == bool and not vis[:, 0].any()
    np.testing.assert_array_equal(vis[:, 1], [m == "fine" for m in SCRIPT])
    state, action = ep.data["observation.state"], ep.data["action"]
    assert state.shape == (len(SCRIPT), 16) and state.dtype == np.float32
    # the scripted joint motion: left q1 grows by 0.04 rad a frame
    np.testing.assert_allclose(np.diff(state[:, 0]), 0.04, atol=1e-5)
    np.testing.assert_array_equal(action[:, 7], [float(i >= 6) for i in range(len(SCRIPT))])
    # action target = measured TCP + 1 cm in z
    ee = ep.data["observation.ee_pose"]
    np.testing.assert_allclose(action[:, 2] - ee[:, 2], 0.01, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ee[:, 3:7], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(
        ep.data["teleop.source_time"], 10.0 + (200 + np.arange(len(SCRIPT))) / 30
    )


def test_episode_metadata(cfg, dataset):
    rows = load_episodes_meta(dataset["root"])
    assert [r["episode_index"] for r in rows] == [0, 1]
    assert [r["tasks"] for r in rows] == [["put the red cube in the bowl"], ["stack the blocks"]]
    assert [r["cafe/success"] for r in rows] == [False, True]
    for r in rows:
        assert r["cafe/system"] == "CaFe-TeleVision"
        assert (r["cafe/retarget_mode"], r["cafe/layout"]) == ("coarse_to_fine", "situated")
        assert json.loads(r["cafe/operator"]) == cfg.operator.model_dump(mode="json")
        assert json.loads(r["cafe/config"]) == cfg.model_dump(mode="json")
        assert r["cafe/version"] == cafe.__version__
        assert r["cafe/dropped_frames"] == 0
    a, c = dataset["summaries"]
    assert (a.episode_index, a.success, c.episode_index, c.success) == (0, False, 1, True)
    st = dataset["status"]
    assert (st.episodes, st.total_frames, st.dropped_total, st.rejected_frames) == (
        2,
        2 * len(SCRIPT),
        0,
        0,
    )


def test_stats_plausible(dataset):
    root = dataset["root"]
    stats = json.loads((root / L.STATS_PATH).read_text())
    eps = [load_episode(root, e, videos=False) for e in range(2)]
    for key in ("observation.state", "observation.ee_pose", "observation.effort", "action"):
        allv = np.concatenate([e.data[key] for e in eps]).astype(np.float64)
        s = {k: np.asarray(v) for k, v in stats[key].items()}
        assert s["count"].tolist() == [allv.shape[0]]
        np.testing.assert_allclose(s["mean"], allv.mean(0), atol=1e-6)
        np.testing.assert_allclose(s["std"], allv.std(0), atol=1e-6)
        np.testing.assert_allclose(s["min"], allv.min(0))
        np.testing.assert_allclose(s["max"], allv.max(0))
        assert np.all(s["q01"] <= s["q50"] + 1e-12) and np.all(s["q50"] <= s["q99"] + 1e-12)
    assert stats["index"]["max"] == [2 * len(SCRIPT) - 1]
    for cam in CAMERAS:
        s = {k: np.asarray(v) for k, v in stats[f"observation.images.{cam}"].items()}
        assert s["mean"].shape == (3, 1, 1) and s["count"].tolist() == [2 * len(SCRIPT)]
        assert np.all((0 <= s["min"]) & (s["min"] <= s["mean"]) & (s["mean"] <= s["max"]))
        assert np.all(s["max"] <= 1) and np.all(s["std"] > 0.01)
        # the stats describe the rendered images: mean within 2 levels of theirs
        ref = np.concatenate([np.stack(r[cam]) for r in dataset["rendered"]])
        np.testing.assert_allclose(s["mean"].ravel(), ref.mean((0, 1, 2)) / 255, atol=2 / 255)
    # per-episode stats columns exist in meta/episodes, as LeRobot writes them
    row = load_episodes_meta(root)[0]
    assert row["stats/observation.state/count"] == [len(SCRIPT)]


def test_whole_file_decode_equals_episode_slice(dataset):
    """The episode's video file holds exactly its frames (one episode per file)."""
    root = dataset["root"]
    key = "observation.images.eye_left"
    frames, times = decode_video(L.video_path(root, key, 1))
    assert frames.shape[0] == len(SCRIPT)
    np.testing.assert_array_equal(frames, load_episode(root, 1).videos[key])
