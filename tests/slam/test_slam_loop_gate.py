"""Loop closure gating and the offline replay: a corridor whose pillars repeat every 0.6 m, where
a loop candidate's best match is an aliased place, and the replay of a tiny recorded episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.recorder.mcap_log import McapLog, McapParams, sim_time_ns
from services.slam import replay
from services.slam.slam import Slam, SlamParams, chain_covariance
from services.slam.synthetic import box_segments, ray_cast
from shared.messages import Header, SimFrame
from shared.schema import encode
from shared.se2 import between
from sim_bridge.sensors import Lidar, LidarParams, beam_angles_rad

# Noise-free, so that every 0.6 m stretch of the corridor reads as the last one did.
LIDAR = LidarParams(sigma_m=0.0)
ANGLES = beam_angles_rad(LIDAR)
PERIOD_M = 0.6


def periodic_corridor() -> np.ndarray:
    """A 1.6 m wide corridor, 50 m long, with a 10 x 10 cm pillar on each wall every 0.6 m (12
    cells of 5 cm): within the lidar's 3.5 m nothing tells one period from the next."""
    walls = np.array([[-20.0, 0.0, 30.0, 0.0], [-20.0, 1.6, 30.0, 1.6],
                      [-20.0, 0.0, -20.0, 1.6], [30.0, 0.0, 30.0, 1.6]])
    x = PERIOD_M * np.arange(-30, 50) + 0.02  # off the cell edges
    zeros = np.zeros_like(x)
    pillars = np.concatenate([box_segments(np.column_stack([x, zeros, x + 0.1, zeros + 0.1])),
                              box_segments(np.column_stack([x, zeros + 1.5, x + 0.1, zeros + 1.6]))])
    return np.concatenate([walls, pillars])


def out_and_back() -> np.ndarray:
    """``(432, 3)`` true poses: 5 m down the corridor's middle at 0.25 m/s, a half turn on the
    spot, 5 m back; 0.1 s apart."""
    poses, x = [], 0.0
    for _ in range(200):
        poses.append([x, 0.8, 0.0])
        x += 0.025
    poses += [[x, 0.8, min(math.pi, 0.1 * (i + 1))] for i in range(32)]
    for _ in range(200):
        x -= 0.025
        poses.append([x, 0.8, math.pi])
    p = np.array(poses)
    p[:, 2] = (p[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return p


def drive(params: SlamParams) -> tuple[Slam, np.ndarray, np.ndarray]:
    """The Slam after the drive with perfect odometry, its estimates ``(N, 3)`` and the truth."""
    world, true = periodic_corridor(), out_and_back()
    lidar, rng = Lidar(LIDAR), np.random.default_rng(0)
    slam = Slam(ANGLES, LIDAR.range_min_m, LIDAR.range_max_m, params)
    est = np.array([slam.update(lidar.finish(ray_cast(world, p, ANGLES), rng), p).pose_xyyaw
                    for p in true])
    return slam, est, true


@pytest.fixture(scope="module")
def ungated():
    return drive(SlamParams(loop_gate=False))


@pytest.fixture(scope="module")
def gated():
    return drive(SlamParams())


def closure_errors_m(slam: Slam, true: np.ndarray) -> np.ndarray:
    """``(L,)`` how far each accepted closure's keyframes are from the truth, in metres: the
    error of the relative pose the graph now holds between them."""
    poses, index = slam.keyframes().poses_xyyaw, slam.keyframes().scan_index
    out = []
    for i, j in slam._graph.loops:
        d = between(poses[i], poses[j]) - between(true[index[i]], true[index[j]])
        out.append(math.hypot(d[0], d[1]))
    return np.array(out)


def test_without_the_gate_an_aliased_closure_is_accepted(ungated):
    # The score-only rule of slam_toolbox (loop_match_minimum_response_fine) accepts the
    # candidate's best match, a period off along the corridor: the estimate jumps by it
    # (measured 0.69 m at worst, 0.45 m at the end).
    slam, est, true = ungated
    err = np.hypot(*(est[:, :2] - true[:, :2]).T)
    assert slam.closures > 0 and slam.rejected_closures == 0
    assert err.max() > 0.5 * PERIOD_M


def test_the_gate_rejects_the_aliased_closures(gated, ungated):
    # The graph predicts the relative pose within centimetres (the links since the candidate
    # are few and sure); a match a period off is tens of standard deviations out and refused.
    # What the gate keeps are the true closures: the estimate stays within a centimetre
    # (measured 7 mm).
    slam, est, true = gated
    err = np.hypot(*(est[:, :2] - true[:, :2]).T)
    assert slam.rejected_closures > 0 and slam.closures > 0
    assert err.max() < 0.02
    assert closure_errors_m(slam, true).max() < 0.02
    # Those it refused were candidates the ungated run accepted.
    assert slam.closures + slam.rejected_closures >= ungated[0].closures


def test_gated_reruns_are_bit_identical(gated):
    slam, est, _ = gated
    again, est2, _ = drive(SlamParams())
    np.testing.assert_array_equal(est, est2)
    assert (again.closures, again.rejected_closures) == (slam.closures, slam.rejected_closures)


def test_chain_covariance_of_a_straight_chain():
    # n links of d metres along x: x grows by n link variances, the heading by n yaw
    # variances, and y by those too plus each link's yaw error times its lever to the end.
    n, d = 5, 0.3
    chain = np.column_stack([d * np.arange(n + 1), np.zeros(n + 1), np.zeros(n + 1)])
    var = np.array([0.01 ** 2, 0.01 ** 2, 0.003 ** 2])
    cov = chain_covariance(chain, var)
    lever = d * (n - np.arange(1, n + 1))
    assert cov[0, 0] == pytest.approx(n * var[0])
    assert cov[1, 1] == pytest.approx(n * var[1] + var[2] * np.sum(lever ** 2))
    assert cov[2, 2] == pytest.approx(n * var[2])
    assert cov[1, 2] == pytest.approx(var[2] * np.sum(lever))
    np.testing.assert_allclose(cov, cov.T)
    np.testing.assert_array_equal(chain_covariance(chain[:1], var), np.zeros((3, 3)))


def test_the_gate_measures_a_match_against_the_graph(gated):
    slam, _, _ = gated
    poses = slam.keyframes().poses_xyyaw
    i, j = 0, len(poses) - 1
    predicted = between(poses[i], poses[j])
    assert slam.loop_mahalanobis2(i, j, predicted) == pytest.approx(0.0, abs=1e-12)
    off = predicted + np.array([PERIOD_M, 0.0, 0.0])
    assert slam.loop_mahalanobis2(i, j, off) > SlamParams().loop_gate_chi2


def write_episode(path, true: np.ndarray, world: np.ndarray, every: int = 1) -> None:
    """An MCAP of ``sim/frame`` messages as the recorder writes them, the odometry the truth,
    a scan on every ``every``-th tick (the others carry none)."""
    lidar, rng = Lidar(LIDAR), np.random.default_rng(1)
    log = McapLog(path, McapParams())
    for tick, pose in enumerate(true):
        scan = (lidar.finish(ray_cast(world, pose, ANGLES), rng).astype(np.float32)
                if tick % every == 0 else np.zeros(0, np.float32))
        frame = SimFrame(header=Header(tick=tick, sim_time_s=0.1 * tick, episode="e"),
                         pose_xyyaw=pose, odom_xyyaw=pose, velocity_vw=np.zeros(2), scan_m=scan,
                         scan_angle_min_rad=float(ANGLES[0]),
                         scan_angle_increment_rad=float(ANGLES[1] - ANGLES[0]),
                         scan_range_min_m=LIDAR.range_min_m, scan_range_max_m=LIDAR.range_max_m)
        log.raw("sim/frame", "sim/frame@1", sim_time_ns(0.1 * tick), encode(frame))
    log.close()


def test_the_replay_runs_a_recorded_episode_as_the_service_would(tmp_path, gated, capsys):
    # The drive of the gated run, recorded and replayed: the same estimates (the service feeds
    # Slam the same scans and odometry), the figures printed, the last line JSON.
    slam, est, true = gated
    path = tmp_path / "episode.mcap"
    write_episode(path, true, periodic_corridor())
    frames = replay.read_frames(path)
    assert len(frames.ticks) == len(true) and frames.geometry_ok.all()
    np.testing.assert_array_equal(frames.true_xyyaw, true)
    run = replay.replay(frames, SlamParams())
    np.testing.assert_array_equal(run.estimate_xyyaw, est)
    out = replay.main([str(path), "--trace", str(tmp_path / "trace.csv")])
    figures = out["episodes"][0]
    assert figures["closures"] == slam.closures
    assert figures["closures_rejected"] == slam.rejected_closures
    assert figures["ate_max_m"] < 0.02 and figures["odometry_ate_max_m"] == 0.0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("{")
    assert len((tmp_path / "trace.csv").read_text().splitlines()) == len(true) + 1
    # A gate-less replay, through --set, shows the aliased closures.
    worse = replay.main([str(path), "--set", "slam.loop_gate=false"])["episodes"][0]
    assert worse["ate_max_m"] > 0.5 * PERIOD_M


def test_the_replay_carries_the_ticks_between_scans_on_the_odometry(tmp_path, gated):
    # The sim's lidar scans every second tick: the replay feeds the scans to update() and the
    # ticks between to predict(), as the service does.
    _, _, true = gated
    path = tmp_path / "episode.mcap"
    write_episode(path, true[:80], periodic_corridor(), every=2)
    frames = replay.read_frames(path)
    assert frames.scanned.tolist() == [k % 2 == 0 for k in range(80)]
    assert frames.geometry_ok.tolist() == frames.scanned.tolist()
    run = replay.replay(frames, SlamParams())
    core = Slam(ANGLES, LIDAR.range_min_m, LIDAR.range_max_m, SlamParams())
    want = [core.update(frames.scans[k], true[k]) if k % 2 == 0 else core.predict(true[k])
            for k in range(80)]
    np.testing.assert_array_equal(run.estimate_xyyaw, [w.pose_xyyaw for w in want])
    assert (run.update_ms[1::2] == 0.0).all() and (run.score[1::2] == 0.0).all()
    assert replay.summary(frames, run)["ate_max_m"] < 0.02


def test_a_closures_noise_has_its_matchs_shape():
    from services.slam.slam import closure_covariance, rotated_covariance

    s, y = 0.03, 0.015
    # Along x 4 times the variance across: the least direction gets s^2, the other 4 s^2.
    np.testing.assert_allclose(closure_covariance(np.diag([4e-6, 1e-6, 1e-7]), s, y, 1.0),
                               np.diag([4 * s * s, s * s, y * y]), rtol=1e-12)
    # The shape turns with the match's; its yaw row and column are the round noise's.
    c, n = math.cos(0.5), math.sin(0.5)
    r = np.array([[c, -n], [n, c]])
    m = np.zeros((3, 3))
    m[:2, :2] = r @ np.diag([4e-6, 1e-6]) @ r.T
    m[2, 2], m[0, 2], m[2, 0] = 3e-7, 1e-7, 1e-7
    want = np.zeros((3, 3))
    want[:2, :2] = r @ np.diag([4 * s * s, s * s]) @ r.T
    want[2, 2] = y * y
    np.testing.assert_allclose(closure_covariance(m, s, y, 1.0), want, atol=1e-15)
    # A direction the match leaves free is capped at sigma_max.
    np.testing.assert_allclose(closure_covariance(np.diag([1e-6, 1.0, 1e-7]), s, y, 0.5),
                               np.diag([s * s, 0.25, y * y]), rtol=1e-12)
    # No shape to take: the round noise.
    for bad in (np.diag([0.0, 1e-6, 1e-7]), np.full((3, 3), np.nan), np.eye(2)):
        np.testing.assert_array_equal(closure_covariance(bad, s, y, 1.0), np.diag([s * s, s * s, y * y]))
    # Seen from a pose turned a quarter: x and y swap, yaw stays.
    np.testing.assert_allclose(rotated_covariance(np.diag([1.0, 2.0, 3.0]), math.pi / 2),
                               np.diag([2.0, 1.0, 3.0]), atol=1e-15)
    np.testing.assert_allclose(rotated_covariance(want, 0.5)[:2, :2], np.diag([4 * s * s, s * s]), atol=1e-15)


def test_a_closure_the_refinement_did_not_confirm_is_refused(monkeypatch, gated):
    # The same drive with every loop match reported unrefined (its search's pose standing, as
    # when the refinement slides into another basin): no closure is accepted, and every
    # candidate the gated run weighed is counted refused.
    import dataclasses as dc

    import services.slam.slam as slam_mod

    real = slam_mod.match_points

    def unrefined(field, points, prior, params):
        m = real(field, points, prior, params)
        return dc.replace(m, refined=False) if params is slam_mod.LOOP_MATCHER else m

    monkeypatch.setattr(slam_mod, "match_points", unrefined)
    slam, _, _ = drive(SlamParams())
    assert gated[0].closures > 0 and slam.closures == 0
    assert slam.rejected_closures >= gated[0].closures
    off, _, _ = drive(SlamParams(loop_require_refined=False))
    assert off.closures == gated[0].closures
    # A loop matcher that does not refine confirms nothing, and its closures are not refused
    # for that: they close as the search finds them.
    plain, _, _ = drive(SlamParams(loop_matcher=dc.replace(slam_mod.LOOP_MATCHER, refine=False)))
    assert plain.closures > 0
