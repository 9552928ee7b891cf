"""Software in the loop over DDS (loopback only): wire format, lockstep equality, faults, MCAP."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="pip install 'payloadstl[sil]'")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from payloadstl.flight import FlightStatus, backend_for, fly  # noqa: E402
from payloadstl.scenario import load_scenario  # noqa: E402
from payloadstl.sil import messages as msg  # noqa: E402
from payloadstl.sil.launch import fly_sil  # noqa: E402

#: the domains this test process holds (their lock files stay open until it ends)
_HELD: list[object] = []


def _domain() -> int:
    """A fresh DDS domain per test, claimed on this machine for the rest of the session: an
    exclusive flock on the same lock files ``payloadstl sil`` claims (launch.free_domain), so
    neither a second test suite beside this one (two pytest processes one pid apart took
    overlapping domains, and one suite's simulator flew the other's node) nor a user's flight
    meets these tests' participants."""
    import fcntl
    import tempfile
    from pathlib import Path

    start = 101 + os.getpid() % 100
    for k in range(132):  # DDS domain ids go up to 232
        dom = 101 + (start - 101 + k) % 132
        fh = (Path(tempfile.gettempdir()) / f"payloadstl-dds-{dom}.lock").open("a")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _HELD.append(fh)
        return dom
    raise RuntimeError("every DDS domain 101-232 is held on this machine")


def _typestore():
    ts = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)
    for name, path in msg.PROJECT_MSGS.items():
        ts.register(rosbags_typesys.get_types_from_msg(path.read_text(), name))
    return ts


def test_the_wire_format_is_ros2s_cdr_read_by_an_independent_decoder():
    """rosbags' CDR decoder (its own ROS 2 type definitions, and the project's .msg files) reads
    the bytes the DDS types write, with the same values."""
    ts = _typestore()
    cmd = msg.UavForceCommand(msg.Header(msg.Time.of(12.34), "world"), 617, 0.02, [1.5, -2.0, 9.81] * 4,
                              [0.1, 0.2, 0.3, 0.4])  # fmt: skip
    got = ts.deserialize_cdr(cmd.serialize(), "payloadstl_msgs/msg/UavForceCommand")
    assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == (12, 340000000, "world")
    assert got.seq == 617 and got.duration == 0.02 and got.forces.tolist() == cmd.forces
    assert got.yaw.tolist() == cmd.yaw
    state = msg.PlantState(msg.Header(msg.Time.of(0.5), "world"), 3, 2, [0.5] * 42, [], [1.0] * 8, True, "ok")
    got = ts.deserialize_cdr(state.serialize(), "payloadstl_msgs/msg/PlantState")
    assert got.n_uavs == 2 and got.truth.tolist() == [0.5] * 42 and got.estimate.size == 0 and got.contact
    rob = msg.Robustness(msg.Header(msg.Time.of(1.0), "world"), -math.inf, 0.25, "open", 0.7)
    got = ts.deserialize_cdr(rob.serialize(), "payloadstl_msgs/msg/Robustness")
    assert got.lo == -math.inf and got.hi == 0.25 and got.verdict == "open"
    odom = msg.Odometry(msg.Header(msg.Time.of(2.0), "world"), "payload")
    odom.pose.pose.position.z = 5.0
    odom.twist.twist.angular.x = 0.125
    got = ts.deserialize_cdr(odom.serialize(), "nav_msgs/msg/Odometry")
    assert got.child_frame_id == "payload" and got.pose.pose.position.z == 5.0
    assert got.twist.twist.angular.x == 0.125 and got.pose.covariance.size == 36
    clock = ts.deserialize_cdr(msg.Clock(msg.Time.of(3.5)).serialize(), "rosgraph_msgs/msg/Clock")
    assert (clock.clock.sec, clock.clock.nanosec) == (3, 500000000)
    from payloadstl.model.payload import PayloadState
    from payloadstl.params import SystemParams
    from payloadstl.sil.wire import imu, pose_stamped

    s = PayloadState.hover(SystemParams.paper(), (1.0, 2.0, 3.0), yaw=0.3)
    reading = imu(1.5, s.rotation, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 9.81]))
    got = ts.deserialize_cdr(reading.serialize(), "sensor_msgs/msg/Imu")
    assert (
        got.header.frame_id == "payload"
        and got.angular_velocity.y == 0.2
        and got.linear_acceleration.z == 9.81
    )
    assert math.isclose(got.orientation.z, math.sin(0.15)) and math.isclose(got.orientation.w, math.cos(0.15))
    got = ts.deserialize_cdr(pose_stamped(1.5, s).serialize(), "geometry_msgs/msg/PoseStamped")
    assert (got.pose.position.x, got.pose.position.y, got.pose.position.z) == (1.0, 2.0, 3.0)
    from payloadstl.sil.wire import scene_markers, static_transforms, transforms

    tf = transforms(1.5, s, np.array([[1.0, 2.0, 6.0]] * 4))
    got = ts.deserialize_cdr(tf.serialize(), "tf2_msgs/msg/TFMessage")
    assert [x.child_frame_id for x in got.transforms] == ["payload", "uav1", "uav2", "uav3", "uav4"]
    assert (
        got.transforms[0].transform.translation.z == 3.0 and got.transforms[1].transform.translation.z == 6.0
    )
    got = ts.deserialize_cdr(static_transforms([(0.25, 0.25, -0.125)]).serialize(), "tf2_msgs/msg/TFMessage")
    assert (
        got.transforms[0].header.frame_id == "payload" and got.transforms[0].transform.translation.x == 0.25
    )

    scene = scene_markers(
        [((10.0, 10.0, 5.0), 1.0)], [((5.0, 5.0, 3.0), 1.5)], [[(0.0, 0.0, 1.0), (1.0, 2.0, 3.0)]],
        [(((0.0, -1.0, 2.0), (4.0, 1.0, 3.0)), True)],
    )
    got = ts.deserialize_cdr(scene.serialize(), "visualization_msgs/msg/MarkerArray")
    kinds = [(m.ns, m.type) for m in got.markers]
    assert kinds == [("stops", 2), ("obstacles", 2), ("corridors", 1), ("tubes", 4)]
    cube = got.markers[2]
    assert (cube.pose.position.x, cube.scale.x, cube.scale.y, cube.scale.z) == (2.0, 4.0, 2.0, 1.0)
    assert got.markers[0].scale.x == 2.0 and got.markers[1].pose.position.z == 3.0
    assert [(p.x, p.y, p.z) for p in got.markers[3].points] == [(0.0, 0.0, 1.0), (1.0, 2.0, 3.0)]
    assert cmd.serialize()[:2] == b"\x00\x01"  # plain CDR, little endian: what rmw_cyclonedds sends


def test_the_shipped_configuration_is_loopback_only():
    from payloadstl.sil.dds import LOOPBACK_CONFIG

    text = LOOPBACK_CONFIG.read_text()
    assert '<NetworkInterface address="127.0.0.1"/>' in text and '<Peer address="127.0.0.1"/>' in text
    assert "<AllowMulticast>false</AllowMulticast>" in text
    assert "CYCLONEDDS_URI" not in os.environ  # conftest: never a configuration from outside


@pytest.mark.parametrize("backend", ["analytic", "mujoco"])
def test_lockstep_sil_equals_the_in_process_flight(backend):
    if backend == "mujoco":
        pytest.importorskip("mujoco")
    overrides = ["duration=4"]
    sc = load_scenario("delivery", overrides)
    res = fly_sil(sc, "delivery", backend, domain_id=_domain(), overrides=overrides)
    ref = fly(sc, backend_for(sc, backend))
    assert res.flight.status is FlightStatus.COMPLETED and res.sim["status"] == "completed"
    assert res.sim["held"] == res.sim["failsafe_steps"] == res.sim["dropped"] == 0
    for name in ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "b", "ax_cmd", "az_cmd"):
        assert np.array_equal(res.flight.trace[name], ref.trace[name]), name
    from payloadstl.stl import robustness

    a, b = robustness(sc.formula, res.flight.trace), robustness(sc.formula, ref.trace)
    assert a == b or abs(a - b) <= 1e-9
    assert res.sim["steps"] == 200 and res.node["compute_ms"]["p50"] > 0


def test_a_subscriber_with_its_own_message_class_reads_what_the_node_sent():
    """A listener on the domain with its own definition of payloadstl_msgs/Robustness (written
    here from the .msg file, not the project's class) receives the node's intervals: the same
    values as the online monitor replayed over the flown trace."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
    from independent_msgs import Interval

    from payloadstl.sil.dds import LOOPBACK_CONFIG
    from payloadstl.stl.online import monitor_trace

    dom = _domain()
    keep = Domain(dom, LOOPBACK_CONFIG.read_text())  # noqa: F841 - the domain lives while we listen
    dp = DomainParticipant(dom)
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
              Policy.DataRepresentation(use_cdrv0_representation=True))  # fmt: skip
    reader = DataReader(dp, Topic(dp, "rt/payloadstl/robustness", Interval, qos=qos), qos=qos)
    from payloadstl.sil import dds

    scene_reader = DataReader(dp, Topic(dp, "rt/payloadstl/scene", msg.MarkerArray, qos=dds.LATCHED_QOS),
                              qos=dds.LATCHED_QOS)  # fmt: skip
    got: list = []
    scenes: list = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            got.extend(reader.take(N=256))
            scenes.extend(m for m in scene_reader.take(N=4) if isinstance(m, msg.MarkerArray))
            time.sleep(0.01)
        got.extend(reader.take(N=4096))

    th = threading.Thread(target=listen)
    th.start()
    overrides = ["duration=3"]
    sc = load_scenario("toy-full", overrides)
    try:
        res = fly_sil(sc, "toy-full", "analytic", domain_id=dom, overrides=overrides)
    finally:
        time.sleep(0.3)
        done.set()
        th.join()
    got = [m for m in got if isinstance(m, Interval)]  # not the writer's end-of-life notices
    assert scenes and {mk.ns for mk in scenes[-1].markers} == {"stops"}  # the planned scene, latched
    mt = monitor_trace(sc.formula, res.flight.trace)
    k_of = {round(float(t) * 50): k for k, t in enumerate(mt.t)}
    assert len(got) >= 140  # of 151 steps (the listener may match a little after the first ones)
    for m in got:
        k = k_of[round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) * 50)]
        assert (m.lo, m.hi) == (mt.lo[k], mt.hi[k])
        assert m.verdict in ("satisfied", "violated", "open")


def test_lost_commands_are_held_then_the_failsafe_flies(tmp_path):
    from payloadstl.cli import main

    out = tmp_path / "run"
    code = main(["sil", "toy-full", "--backend", "analytic", "--set", "duration=6", "--drop", "0.3",
                 "--domain", str(_domain()), "--out", str(out), "--no-figures"])  # fmt: skip
    assert code == 0
    sil = json.loads((out / "sil.json").read_text())
    sim = sil["simulator"]
    assert sim["status"] == "completed" and sim["steps"] == 300
    assert sim["dropped"] > 40 and sim["held"] > 20 and sim["failsafe_steps"] > 0
    assert sim["held"] + sim["failsafe_steps"] == sim["dropped"]  # every dropped period is flown on
    assert (out / "flight.mcap").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "payloadstl", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


CONNECT_S = 120.0  # generous: two cold interpreters, imports and numba's first compile on a busy machine


def _wait_for_clock(domain: int, t_min: float, procs: tuple[subprocess.Popen, ...]) -> float:
    """Wait (at most ``CONNECT_S``) until the simulator on ``domain`` publishes ``/clock`` >= ``t_min``
    s, i.e. the node is flying; fails at once if one of ``procs`` ends first."""
    from payloadstl.sil import dds

    bus = dds.Bus(domain)
    reader = bus.reader(dds.CLOCK)
    end = time.monotonic() + CONNECT_S
    while time.monotonic() < end:
        for p in procs:
            assert p.poll() is None, f"{p.args[3]} ended before the flight began (exit {p.returncode})"
        for m in reader.take(0.2):
            if isinstance(m, msg.Clock) and m.clock.seconds() >= t_min:
                return m.clock.seconds()
    raise AssertionError(f"no /clock >= {t_min} s within {CONNECT_S:g} s: the node never flew")


def test_a_killed_node_hands_over_to_the_failsafe_and_the_simulator_ends(tmp_path):
    dom = _domain()
    report = tmp_path / "sim.json"
    sim = _spawn("sim", "delivery", "--backend", "analytic", "--domain", str(dom), "--report", str(report),
                 "--node-timeout", "1")  # fmt: skip
    node = _spawn("node", "delivery", "--domain", str(dom), "--out", str(tmp_path / "run"), "--no-figures")
    try:
        _wait_for_clock(dom, 1.0, (sim, node))  # the node is flying (it answered 50 states)
        assert node.poll() is None
        node.kill()
        node.wait(timeout=10)
        sim.wait(timeout=30)
    finally:
        for p in (sim, node):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert sim.returncode is not None and node.returncode is not None  # nothing left behind
    rep = json.loads(report.read_text())
    assert rep["status"] == "node-lost" and "failsafe held position" in rep["reason"]
    assert rep["failsafe_steps"] >= 90 and rep["failsafe_at"] is not None  # 2 s of failsafe at 50 Hz
    assert not (tmp_path / "run").exists()  # a killed node writes nothing: the simulator's report says it


def test_a_killed_simulator_stops_the_node_cleanly(tmp_path):
    from payloadstl.sil.node import fly_node

    dom = _domain()
    sim = _spawn("sim", "delivery", "--backend", "analytic", "--domain", str(dom))
    failed: list[BaseException] = []

    def kill_once_flying() -> None:
        try:
            _wait_for_clock(dom, 1.0, (sim,))
        except BaseException as exc:  # reported by the main thread
            failed.append(exc)
        sim.kill()

    killer = threading.Thread(target=kill_once_flying, daemon=True)
    killer.start()
    try:
        flight, remote = fly_node(load_scenario("delivery"), dom, timeout=1.5)
    finally:
        killer.join(timeout=CONNECT_S)
        if sim.poll() is None:
            sim.kill()
        sim.wait()
    assert not failed, failed
    assert flight.status is FlightStatus.STOPPED and remote.lost
    assert "simulator stopped answering" in flight.reason
    assert 0.0 < flight.trace["t"][-1] < 90.0
    from payloadstl.report import write_run

    path, summary = write_run(flight, tmp_path / "run", figures=False)
    written = json.loads((path / "summary.json").read_text())
    assert summary.status == "stopped" and "simulator stopped answering" in written["message"]


def test_a_node_whose_simulator_vanished_exits_5_with_its_run_folder(tmp_path):
    """The CLI's node: the simulator killed mid-flight is "the other side went away" (exit 5),
    not "diverged" (3), and never a traceback; the run folder says why."""
    dom = _domain()
    sim = _spawn("sim", "delivery", "--backend", "analytic", "--domain", str(dom))
    node = _spawn("node", "delivery", "--domain", str(dom), "--out", str(tmp_path / "run"), "--no-figures",
                  "--timeout", "1.5")  # fmt: skip
    try:
        _wait_for_clock(dom, 1.0, (sim, node))
        sim.kill()
        sim.wait(timeout=10)
        _, err = node.communicate(timeout=CONNECT_S)
    finally:
        for p in (sim, node):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert node.returncode == 5, err
    assert "Traceback" not in err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "stopped" and "simulator stopped answering" in summary["message"]


def test_the_sil_line_reads_a_simulator_that_reported_no_latency():
    from payloadstl.cli import sil_line

    assert sil_line({"status": "lost"}) == "simulator: lost: 0 held, 0 failsafe, 0 dropped, 0 deadline misses"
    line = sil_line({"status": "completed", "held": 2, "latency_ms": {"p50": 1.0, "p99": 2.5, "max": 3.0}})
    assert line.endswith("; command latency p50 1.00 ms, p99 2.50 ms, max 3.00 ms") and "2 held" in line


def test_real_time_sil_reports_latency_and_deadlines(tmp_path):
    overrides = ["duration=3"]
    sc = load_scenario("toy-full", overrides)
    t0 = time.monotonic()
    res = fly_sil(sc, "toy-full", "analytic", domain_id=_domain(), mode="realtime", overrides=overrides)
    wall = time.monotonic() - t0
    assert res.flight.status is FlightStatus.COMPLETED
    sim = res.sim
    assert sim["mode"] == "realtime" and sim["steps"] == 150
    assert wall >= 3.0  # paced by the wall clock
    assert set(sim["latency_ms"]) == {"p50", "p99", "max"} and sim["latency_ms"]["p50"] < 20.0
    # the node answers within its period: a handful of misses on a loaded machine, not a
    # systematic one (the end-of-flight work is no longer counted as a miss)
    assert sim["deadline_misses"] <= 0.1 * sim["steps"] and sim["period_jitter_ms"]["p50"] < 20.0
    assert sim["status"] == "completed" and "the node ended the flight" in sim["reason"]


def test_a_late_node_in_real_time_misses_deadlines_skips_states_and_flies_on(monkeypatch):
    """A controller step that takes 45 ms (over two periods) every 25th step: the simulator
    holds the last command, then the failsafe, counts the misses; the node answers the newest
    state (skipping the ones it missed) and the flight completes."""
    from payloadstl.control import mission

    slow_step = mission.MissionController.step
    calls = [0]

    def step(self, *a, **k):
        calls[0] += 1
        if calls[0] > 20 and calls[0] % 25 == 0:
            time.sleep(0.045)
        return slow_step(self, *a, **k)

    monkeypatch.setattr(mission.MissionController, "step", step)
    overrides = ["duration=3"]
    sc = load_scenario("toy-full", overrides)
    res = fly_sil(sc, "toy-full", "analytic", domain_id=_domain(), mode="realtime", overrides=overrides)
    assert res.flight.status is FlightStatus.COMPLETED
    sim = res.sim
    assert sim["deadline_misses"] >= 4 and sim["held"] >= 4 and sim["failsafe_steps"] >= 1
    assert res.node["skipped_states"] >= 4


def test_flight_mcap_reads_back_with_another_decoder(tmp_path):
    """flight.mcap (written with rosbags' CDR) read with mcap_ros2's own decoder gives the trace."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from payloadstl.cli import main

    out = tmp_path / "run"
    assert main(["run", "obstacle-near-path", "--set", "duration=8", "--out", str(out), "--no-figures",
                 "--quiet", "--mcap"]) == 0  # fmt: skip
    trace = np.genfromtxt(out / "trace.csv", delimiter=",", names=True)
    mon = np.genfromtxt(out / "monitor.csv", delimiter=",", names=True)
    by_topic: dict[str, list] = {}
    with (out / "flight.mcap").open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((message.log_time, decoded))
    assert {"/payload/odom", "/tf", "/tf_static", "/scene", "/payloadstl/robustness",
            "/payloadstl/uav_thrust", "/payloadstl/virtual_control"} <= set(by_topic)  # fmt: skip
    odom = by_topic["/payload/odom"]
    assert len(odom) == trace.size
    xs = np.array([m.pose.pose.position.x for _, m in odom])
    zs = np.array([m.pose.pose.position.z for _, m in odom])
    assert np.array_equal(xs, trace["x"]) and np.array_equal(zs, trace["z"])
    assert [t for t, _ in odom[:3]] == [0, 20_000_000, 40_000_000]
    rob = by_topic["/payloadstl/robustness"]
    assert np.array_equal([m.lo for _, m in rob], mon["rho_lo"])
    assert np.array_equal([m.hi for _, m in rob], mon["rho_hi"])
    scene = by_topic["/scene"][0][1].markers
    kinds = {mk.ns for mk in scene}
    assert {"stops", "obstacles"} <= kinds
    static = by_topic["/tf_static"][0][1].transforms
    assert [t.child_frame_id for t in static][:2] == ["rod1", "uav1"]
