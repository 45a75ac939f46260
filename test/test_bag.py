# Copyright 2026 The dcnlp_planner Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Recording and replay: rosbag2-layout MCAP read by independent readers, crash safety."""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message
from ros_harness import (ahead, fresh_domain_id, Listener, NODE_START_S, PAPER, release_msg,
                         Spinner)
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
import yaml

from dcnlp_planner.bag.rosbag2 import message_definition, read_bag, SEPARATOR
from dcnlp_planner.ros.recorder import RECORDED_TOPICS
from dcnlp_planner.bag.replay import main as replay_main, message_class

ROOT = Path(__file__).resolve().parent.parent
EXECUTABLE = os.path.join(os.path.dirname(sys.executable), "planner_node")
TYPES = sorted({t for t, _ in RECORDED_TOPICS.values()})
#: The node's default n: its libraries are compiled for the other tests too.
SEGMENTS = 30


@pytest.mark.parametrize("type_name", TYPES)
def test_schema_text_matches_the_message_class(type_name):
    text = message_definition(type_name)
    main, *deps = text.split(SEPARATOR + "\n")
    fields = [line.split()[1] for line in main.splitlines()
              if line.strip() and not line.lstrip().startswith("#") and "=" not in line]
    assert fields == list(message_class(type_name).get_fields_and_field_types())
    for dep in deps:
        header, body = dep.split("\n", 1)
        assert header.startswith("MSG: ") and header.count("/") == 2
        dep_type = header[5:]
        dep_fields = [line.split()[1] for line in body.splitlines()
                      if line.strip() and not line.lstrip().startswith("#")
                      and "=" not in line.split("#")[0]]
        assert dep_fields == list(message_class(dep_type).get_fields_and_field_types())


def _start(tmp_path, name, extra=()):
    domain = fresh_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen(
        [EXECUTABLE, "--ros-args", "-p", f"segments:={SEGMENTS}", "-p", "record:=true",
         "-p", f"bag_dir:={tmp_path}", "-p", f"bag_name:={name}",
         "-p", "latency_margin_s:=0.3", "-p", "max_intercept_error_m:=0.05", *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    listener = Listener(context)
    spinner = Spinner(context, listener.node)
    ok = listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                           NODE_START_S)
    assert ok, "planner_node never subscribed"
    time.sleep(0.5)
    return proc, context, listener, spinner


def _stop(context, listener, spinner, proc=None):
    if proc is not None and proc.poll() is None:
        proc.kill()  # a failed assertion must not leave a node running
        proc.wait(timeout=10)
    spinner.stop()


def _catch(listener, count=1):
    for _ in range(count):
        n, d = len(listener.trajectories), len(listener.diagnostics)
        listener.release_pub.publish(release_msg(ahead(listener.node), PAPER))
        assert listener.wait_for(lambda lst, d=d: len(lst.diagnostics) > d, 30), "no answer"
        ok = listener.wait_for(lambda lst, n=n: len(lst.trajectories) > n, 5)
        assert ok, listener.diagnostics[-1][1].status[0].message


def test_recording_opens_in_three_independent_readers(tmp_path):
    proc, context, listener, spinner = _start(tmp_path, "run")
    try:
        _catch(listener)
        assert listener.wait_for(lambda lst: len(lst.efforts) >= SEGMENTS + 20 + 1, 30)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        heard_traj = listener.trajectories[-1][1]
        heard_efforts = [m.data.tolist() for _, m in listener.efforts]
    finally:
        _stop(context, listener, spinner, proc)
    bag = tmp_path / "run"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    names = {t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]}
    assert names == {"/target_release", "/obstacles", "/joint_trajectory", "/effort_commands",
                     "/dcnlp_planner/markers", "/diagnostics", "/dcnlp_planner/plan_start",
                     "/joint_states"}
    assert all(t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
               for t in meta["topics_with_message_count"])
    with open(bag / "run_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None  # finalized on SIGINT
        assert meta["message_count"] == summary.statistics.message_count
    # 1. rosbags
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as r:
        seen = {c.topic: 0 for c in r.connections}
        for c, _, raw in r.messages():
            r.deserialize(raw, c.msgtype)
            seen[c.topic] += 1
    assert seen["/joint_trajectory"] == 1 and seen["/target_release"] == 1
    assert sum(seen.values()) == meta["message_count"]
    # 2. mcap-ros2-support
    decoded = list(read_ros2_messages(str(bag / "run_0.mcap")))
    assert len(decoded) == meta["message_count"]
    traj = [d.ros_msg for d in decoded if d.channel.topic == "/joint_trajectory"][0]
    assert np.allclose([list(p.positions) for p in traj.points],
                       [list(p.positions) for p in heard_traj.points], rtol=0, atol=0)
    # 3. rclpy's own deserializer, against what was published
    contents = read_bag(bag)
    efforts = [deserialize_message(m.data, message_class(m.type_name)).data.tolist()
               for m in contents.messages if m.topic == "/effort_commands"]
    assert efforts == heard_efforts
    rec = [deserialize_message(m.data, message_class(m.type_name))
           for m in contents.messages if m.topic == "/joint_trajectory"][0]
    assert rec == heard_traj
    params = {k: json.loads(v) for k, v in contents.metadata["dcnlp_planner"].items()}
    assert params["segments"] == SEGMENTS
    # The recording replays clean.
    assert replay_main([str(bag)]) == 0


def test_sigkill_keeps_what_was_flushed_and_recover_repairs_it(tmp_path):
    proc, context, listener, spinner = _start(tmp_path, "killed")
    try:
        _catch(listener)
        assert listener.wait_for(lambda lst: len(lst.efforts) >= 10, 10)
        time.sleep(0.2)
        heard = len(listener.efforts)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        _stop(context, listener, spinner, proc)
    bag = tmp_path / "killed"
    assert not (bag / "metadata.yaml").exists()
    contents = read_bag(bag)
    assert contents.recovered and "not closed" in contents.note
    efforts = [m for m in contents.messages if m.topic == "/effort_commands"]
    # Everything heard before the kill had been flushed (the stream went on after it).
    assert len(efforts) >= heard - 1
    assert any(m.topic == "/joint_trajectory" for m in contents.messages)
    fixed = tmp_path / "fixed"
    assert replay_main(["recover", str(bag), str(fixed)]) == 0
    with AnyReader([fixed], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        assert sum(1 for _ in r.messages()) == len(contents.messages)
    assert replay_main([str(fixed)]) == 0


def test_unwritable_bag_dir_is_an_error_and_planning_goes_on(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    proc, context, listener, spinner = _start(tmp_path, "x", extra=(
        "-p", f"bag_dir:={blocked}/sub"))
    try:
        _catch(listener)
        assert listener.wait_for(lambda lst: any(
            d.status[0].level in (DiagnosticStatus.OK, DiagnosticStatus.WARN)
            for _, d in lst.diagnostics), 10)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        _stop(context, listener, spinner, proc)
    out = proc.stdout.read()
    assert "recording disabled" in out and "cannot create bag" in out


def _run_replay(*args):
    return subprocess.run([sys.executable, "-m", "dcnlp_planner.bag.replay", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("bag", ["case0", "sweep"])
def test_sample_bags_replay_clean(bag):
    proc = _run_replay(str(ROOT / "bags" / bag), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads(proc.stdout)["requests"]
    # Each plan is solved again from the start the node recorded: the same solve, exactly.
    assert rows and all(r["start"] == "recorded" and r["ok"] for r in rows)
    assert max(r["max_dq_rad"] for r in rows) == 0.0


def test_replay_without_recorded_starts_uses_its_own_and_says_so(tmp_path, capsys):
    """A bag from before ``plan_start`` existed still replays, marked ``own``."""
    src = ROOT / "bags" / "case0"
    contents = read_bag(src)
    dst = tmp_path / "old"
    dst.mkdir()
    from mcap.writer import Writer
    with open(next(src.glob("*.mcap")), "rb") as f_in, open(dst / "old_0.mcap", "wb") as f_out:
        reader = make_reader(f_in)
        summary = reader.get_summary()
        writer = Writer(f_out)
        writer.start(profile=reader.get_header().profile, library="test")
        ids = {}
        for schema in summary.schemas.values():
            ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        channels = {}
        for channel in summary.channels.values():
            if channel.topic.endswith("plan_start"):
                continue
            channels[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, ids[channel.schema_id],
                channel.metadata)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id in channels:
                writer.add_message(channels[channel.id], message.log_time, message.data,
                                   message.publish_time)
        writer.finish()
    assert any(m.topic.endswith("plan_start") for m in contents.messages)
    capsys.readouterr()
    assert replay_main([str(dst / "old_0.mcap"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["requests"]
    assert [r["start"] for r in rows] == ["own"] and rows[0]["ok"]


def _bad_files(tmp_path):
    sample = (ROOT / "bags" / "case0" / "case0_0.mcap").read_bytes()
    rng = np.random.default_rng(5)
    cases = {"empty": b"", "random": rng.bytes(5000), "magic only": sample[:8],
             "text": b"hello, this is not a bag\n"}
    for i, cut in enumerate(sorted(rng.integers(9, len(sample) // 20, 3))):
        cases[f"cut {i}"] = sample[:int(cut)]
    from mcap.writer import Writer
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="x-custom", library="test")
        sid = w.register_schema("a", "jsonschema", b"{}")
        cid = w.register_channel("/a", "json", sid)
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    cases["other profile"] = other.read_bytes()
    return cases


def test_corrupt_foreign_and_truncated_files_get_clear_errors(tmp_path):
    for name, data in _bad_files(tmp_path).items():
        path = tmp_path / (name.replace(" ", "_") + ".mcap")
        path.write_bytes(data)
        for args in (["info", str(path)], [str(path)]):
            proc = _run_replay(*args)
            assert "Traceback" not in proc.stderr, (name, proc.stderr)
            if proc.returncode == 0:  # a cut that kept whole records is readable
                assert name.startswith("cut") or name == "magic only", name
            else:
                assert proc.returncode in (1, 2) and "error" in proc.stderr, (name, proc.stderr)
    proc = _run_replay("info", str(tmp_path / "missing"))
    assert proc.returncode == 2 and "does not exist" in proc.stderr


def test_publish_republishes_with_original_timing():
    domain = fresh_domain_id()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    listener = Listener(context)
    spinner = Spinner(context, listener.node)
    try:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        proc = subprocess.run(
            [sys.executable, "-m", "dcnlp_planner.bag.replay", str(ROOT / "bags" / "case0"),
             "--publish", "--rate", "0.5", "--topics", "/joint_trajectory", "/effort_commands"],
            env=env, capture_output=True, text=True, timeout=90)
        assert proc.returncode == 0, proc.stderr
        assert listener.wait_for(lambda lst: lst.trajectories and len(lst.efforts) >= 121, 15)
    finally:
        spinner.stop()
    recorded = [m for m in read_bag(ROOT / "bags" / "case0").messages
                if m.topic == "/effort_commands"]
    span_recorded = (recorded[-1].log_time_ns - recorded[0].log_time_ns) * 1e-9
    # When replay sent them (their source timestamps): the arrival times measured the
    # listener whenever its executor fell behind (a median gap of 3.6 ms once on CI,
    # against 12 ms sent).
    sent = np.asarray(listener.effort_sent_s)
    assert len(listener.efforts) == len(sent) == len(recorded)
    # Half speed: commands about 12 ms apart. The median gap is immune to one scheduler
    # stall of replay's own; the span still tells half speed (2 s) from full speed (1 s) or
    # from all at once.
    gaps_recorded = np.diff([m.log_time_ns * 1e-9 for m in recorded])
    assert np.median(np.diff(sent)) == pytest.approx(np.median(gaps_recorded) / 0.5, rel=0.2)
    assert sent[-1] - sent[0] == pytest.approx(span_recorded / 0.5, abs=0.5)
    assert listener.trajectories[0][1].points[-1].positions.tolist() == pytest.approx(
        deserialize_message(next(m for m in read_bag(ROOT / "bags" / "case0").messages
                                 if m.topic == "/joint_trajectory").data,
                            message_class("trajectory_msgs/msg/JointTrajectory"))
        .points[-1].positions.tolist())


def _forge(src: Path, dst: Path, topic: str, *, name=None, text=None, data=None) -> Path:
    """Copy bag ``src`` with one topic's schema name, schema text or payload replaced.

    Written with the mcap package's own writer, record by record, so everything but the
    forged part is what the node recorded (parameters included).
    """
    from mcap.writer import Writer
    dst.mkdir()
    out = dst / f"{dst.name}_0.mcap"
    with open(next(src.glob("*.mcap")), "rb") as f_in, open(out, "wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out)
        writer.start(profile="ros2", library="forger")
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, dict(meta.metadata))
        schema_ids, channel_ids = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            lying = channel.topic == topic
            key = (schema.id, lying)
            if key not in schema_ids:
                schema_ids[key] = writer.register_schema(
                    name=name if lying and name else schema.name, encoding="ros2msg",
                    data=(text if lying and text is not None else schema.data))
            if channel.topic not in channel_ids:
                channel_ids[channel.topic] = writer.register_channel(
                    channel.topic, "cdr", schema_ids[key], dict(channel.metadata))
            payload = data(message.data) if lying and data else message.data
            writer.add_message(channel_ids[channel.topic], log_time=message.log_time,
                               data=payload, publish_time=message.publish_time)
        writer.finish()
    return dst


def _malformed_delay(raw: bytes) -> bytes:
    """A recorded diagnostic with its ``start_delay_s`` value replaced by a word."""
    from rclpy.serialization import serialize_message
    msg = deserialize_message(raw, message_class("diagnostic_msgs/msg/DiagnosticArray"))
    for status in msg.status:
        for pair in status.values:
            if pair.key == "start_delay_s":
                pair.value = "soon"
    return serialize_message(msg)


def test_bags_whose_schema_lies_are_refused_with_what_lies(tmp_path):
    sample = ROOT / "bags" / "case0"
    odometry_text = message_definition("nav_msgs/msg/Odometry")
    float_text = message_definition("std_msgs/msg/Float64MultiArray")
    forged = {
        # The text describes another message than the name says.
        "text": (_forge(sample, tmp_path / "text", "/target_release", text=float_text.encode()),
                 "differs from the installed definition"),
        # A field renamed in a dependency (what another ROS release might have).
        "field": (_forge(sample, tmp_path / "field", "/target_release", text=odometry_text
                         .replace("float64 x\n", "float64 x_m\n", 1).encode()),
                  "differs from the installed definition"),
        "unknown type": (_forge(sample, tmp_path / "unknown", "/target_release",
                                name="fake_msgs/msg/Odometry", text=odometry_text.encode()),
                         "not installed here"),
        # A consistent schema of the wrong type on a topic the planner reads.
        "wrong type": (_forge(sample, tmp_path / "wrong", "/target_release",
                              name="std_msgs/msg/Float64MultiArray", text=float_text.encode()),
                       "not a planner_node bag"),
        # An honest schema over bytes it does not describe.
        "data": (_forge(sample, tmp_path / "data", "/target_release",
                        data=lambda raw: raw[:20]), "does not decode"),
        # A plan's diagnostic whose start delay is not a number.
        "value": (_forge(sample, tmp_path / "value", "/diagnostics", data=_malformed_delay),
                  "missing or malformed value"),
    }
    for what, (bag, message) in forged.items():
        proc = _run_replay(str(bag))
        assert proc.returncode == 2, (what, proc.stdout, proc.stderr)
        assert "Traceback" not in proc.stderr and message in proc.stderr, (what, proc.stderr)
        info = _run_replay("info", str(bag))
        assert info.returncode == 0, (what, info.stderr)
        if what in ("text", "field", "unknown type"):
            assert "Warning:      /target_release: its" in info.stdout, (what, info.stdout)
            # Recovery would relabel the data with this system's schema: refused.
            rec = _run_replay("recover", str(bag), str(tmp_path / f"rec_{bag.name}"))
            assert rec.returncode == 2 and message in rec.stderr, (what, rec.stderr)
            assert not (tmp_path / f"rec_{bag.name}").exists()
            pub = _run_replay(str(bag), "--publish")
            assert pub.returncode == 2 and message in pub.stderr, (what, pub.stderr)
    # The untouched copy is honest: the forger itself changes nothing else.
    honest = _forge(sample, tmp_path / "honest", "/none")
    proc = _run_replay(str(honest))
    assert proc.returncode == 0 and "0 regressions" in proc.stdout, proc.stdout + proc.stderr


def test_disk_full_mid_run_is_an_error_keeps_what_was_written_and_planning_goes_on(tmp_path):
    import resource
    proc, context, listener, spinner = _start(tmp_path, "full")
    bag_file = tmp_path / "full" / "full_0.mcap"
    try:
        _catch(listener)
        assert listener.wait_for(lambda lst: len(lst.efforts) >= SEGMENTS + 20 + 1, 30)
        time.sleep(0.5)  # the stream's hold command, then quiet
        kept = bag_file.stat().st_size
        # The disk "fills up" now: the node may not grow any file past a few kB more
        # (write() then fails with EFBIG, which the writer meets as it would ENOSPC).
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (kept + 4000, kept + 4000))
        _catch(listener)
        assert listener.wait_for(lambda lst: any(
            d.status[0].level == DiagnosticStatus.ERROR
            and "recording stopped" in d.status[0].message for _, d in lst.diagnostics), 20)
        # Planning goes on with recording off. The next ball comes after this catch's
        # stream has ended, as the first did: a ball announced while the arm is mid-catch
        # is planned from that moving state (start_from: last_plan), and such a plan can
        # end "inaccurate" at this n (seen twice in 6 runs), which is not what this tests.
        assert listener.wait_for(lambda lst: len(lst.efforts) >= 2 * (SEGMENTS + 20 + 1), 30)
        time.sleep(0.5)
        _catch(listener)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        _stop(context, listener, spinner, proc)
    out = proc.stdout.read()
    assert "File too large" in out and "Traceback" not in out, out
    contents = read_bag(tmp_path / "full")
    assert contents.recovered  # never finalized: the summary could not be written
    topics = [m.topic for m in contents.messages]
    # All of the first catch was kept, and every kept message decodes.
    assert topics.count("/target_release") >= 1 and topics.count("/joint_trajectory") >= 1
    assert topics.count("/effort_commands") >= SEGMENTS + 20 + 1
    for m in contents.messages:
        deserialize_message(m.data, message_class(m.type_name))
    fixed = tmp_path / "fixed"
    assert replay_main(["recover", str(tmp_path / "full"), str(fixed)]) == 0
    assert replay_main([str(fixed)]) == 0


def test_a_recording_stores_the_qos_its_topics_were_overridden_to(tmp_path):
    """The bag's offered QoS of the node's outputs and its parameters follow qos_overrides."""
    from rclpy.parameter import Parameter

    from dcnlp_planner.ros.node import PlannerNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    try:
        node = PlannerNode(context=context, parameter_overrides=[
            Parameter("record", value=True), Parameter("bag_dir", value=str(tmp_path)),
            Parameter("bag_name", value="qos"), Parameter("solution_library", value=""),
            Parameter("qos_overrides./joint_trajectory.publisher.durability",
                      value="transient_local"),
            Parameter("qos_overrides./effort_commands.publisher.depth", value=50)])
        node.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    meta = yaml.safe_load((tmp_path / "qos" / "metadata.yaml").read_text())
    offered = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
               for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"]}
    assert offered["/joint_trajectory"]["durability"] == "transient_local"
    assert offered["/effort_commands"]["depth"] == 50
    assert offered["/target_release"]["durability"] == "volatile"
    params = read_bag(tmp_path / "qos").metadata["dcnlp_planner"]
    assert json.loads(params["qos_overrides./joint_trajectory.publisher.durability"]) == (
        "transient_local")
