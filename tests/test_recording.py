"""MCAP recordings and the live Foxglove view of runs (issue 30): read back with independent readers."""

from __future__ import annotations

import asyncio
import json
import math
import signal
import struct
import threading
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import tdcr_planner as tp
from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.io.runlog import ACTUATION_COLUMNS, BODY_POINTS, read_run_log
from tdcr_planner.recording.mcap_log import export_run_log, read_mcap
from tdcr_planner.recording.recorder import StreamRecorder
from tdcr_planner.recording.run_messages import CHANNELS, RunMessages
from tdcr_planner.recording.worker import parse_live
from tdcr_planner.world.obstacles import Box, Capsule, Cylinder, Sphere

CYCLES = 30
PLAN_FILE = Path(__file__).parent / "data" / "case3_plan_seed1.json"


@pytest.fixture(scope="module")
def plan():
    return via_plan(tp.Robot.default(), "case1", CASE1_TIGHT_VIA, n=10)


@pytest.fixture(scope="module")
def recorded(plan, tmp_path_factory):
    """A short simulated run recorded live to CSV and MCAP, and its CSV exported to MCAP."""
    d = tmp_path_factory.mktemp("rec")
    tp.simulate(plan, log=d / "run.csv", mcap=d / "live.mcap",
                settings=tp.SimulationSettings(max_cycles=CYCLES, settle_s=0.0))
    export_run_log(d / "run.csv", d / "export.mcap")
    return d


def _by_topic(path):
    out = defaultdict(list)
    for topic, t_ns, msg in read_mcap(path):
        out[topic].append((t_ns, msg))
    return out


def _close(a, b, tol):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.all((np.abs(a - b) <= tol) | (np.isnan(a) & np.isnan(b))))


@pytest.mark.parametrize("name, tol_mm", [("export.mcap", 1e-9), ("live.mcap", 5e-7)])
def test_every_cycle_on_every_channel_equals_the_csv_log(recorded, name, tol_mm):
    # live.mcap holds the loop's unrounded values: equal to the CSV's to its printed 6 decimals.
    log = read_run_log(recorded / "run.csv")
    got = _by_topic(recorded / name)
    assert set(got) == set(CHANNELS) and all(len(v) == CYCLES for v in got.values())
    t_ns = [round(t * 1e9) for t in log["t"]]
    for topic, prefix in (("/tdcr/actuation/command", "cmd_"), ("/tdcr/actuation/sent", "sent_"),
                          ("/tdcr/actuation/measured", "")):
        assert [t for t, _ in got[topic]] == t_ns
        for k, (_, m) in enumerate(got[topic]):
            assert m.name == list(ACTUATION_COLUMNS)
            assert _close(m.position, [log[prefix + a][k] for a in ACTUATION_COLUMNS], tol_mm)
    for k in range(CYCLES):
        tip = got["/tdcr/tip"][k][1].pose.position
        assert _close([tip.x, tip.y, tip.z], [log[f"tip_{c}"][k] / 1000 for c in "xyz"], tol_mm / 1000)
        est = got["/tdcr/tip/estimated"][k][1].pose.position
        assert _close([est.x, est.y, est.z], [log[f"est_tip_{c}"][k] / 1000 for c in "xyz"], tol_mm / 1000)
        c = got["/tdcr/clearance"][k][1]
        assert _close(c.estimated_gaps_mm, [log["est_gap_0"][k]], tol_mm)
        assert _close(c.true_gaps_mm, [log["true_gap_0"][k]], tol_mm)
        assert _close(c.estimated_min_mm, log["est_min_clearance_mm"][k], tol_mm)
        entities = {e.id: e for e in got["/tdcr/scene"][k][1].entities}
        assert {"body/estimated", "body/true", "body/planned"} <= set(entities)
        pts = [[p.x, p.y, p.z] for p in entities["body/estimated"].lines[0].points]
        logged = [[log[f"est_body_{i}_{a}"][k] / 1000 for a in "xyz"] for i in range(BODY_POINTS)]
        assert _close(pts, logged, tol_mm / 1000)
    # The obstacles come with the first cycle (case1: one sphere, drawn as one).
    first = {e.id: e for e in got["/tdcr/scene"][0][1].entities}
    assert len(first["obstacle/0"].spheres) == 1


def test_the_file_is_a_ros2_recording_with_its_schemas(recorded):
    with open(recorded / "live.mcap", "rb") as fh:
        reader = make_reader(fh)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == "ros2"
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(CHANNELS)
    for topic, ch in channels.items():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert schema.name == CHANNELS[topic]
    assert sum(summary.statistics.channel_message_counts.values()) == CYCLES * len(CHANNELS)


def test_obstacles_are_drawn_in_their_shapes():
    scene = tp.Scene(obstacles=[Sphere(np.array([50.0, 0, 200]), radius=5.0),
                                Box(np.array([0.0, 50, 200]), size=np.array([10.0, 20, 30])),
                                Cylinder(np.array([-50.0, 0, 200]), radius=4.0, length=30.0),
                                Capsule(np.array([0.0, -50, 200]), radius=4.0, length=20.0)])
    msgs = RunMessages(tp.Robot.default(), scene, 0.04).messages({"cycle": 0, "t": 0.0})
    (update,) = [m.fields for m in msgs if m.topic == "/tdcr/scene"]
    e = {x["id"]: x for x in update["entities"]}
    assert e["obstacle/0"]["spheres"][0]["size"] == pytest.approx({"x": 0.01, "y": 0.01, "z": 0.01})
    assert e["obstacle/1"]["cubes"][0]["size"] == pytest.approx({"x": 0.01, "y": 0.02, "z": 0.03})
    assert e["obstacle/2"]["cylinders"][0]["size"] == pytest.approx({"x": 0.008, "y": 0.008, "z": 0.03})
    tri = e["obstacle/3"]["triangles"][0]  # a capsule: its triangle mesh
    assert len(tri["indices"]) % 3 == 0 and max(tri["indices"]) < len(tri["points"])
    # No bodies known in this row (all NaN): none is drawn, nothing is invented.
    assert not any(k.startswith("body/") for k in e)
    clearance = next(m.fields for m in msgs if m.topic == "/tdcr/clearance")
    assert len(clearance["estimated_gaps_mm"]) == 4 and all(math.isnan(g) for g in clearance["true_gaps_mm"])


async def _watch(port: int, ready: threading.Event, seen: Counter) -> None:
    """A Foxglove client: subscribe to every advertised channel, count messages per topic until each
    topic has one, then disconnect (mid-run)."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  proxy=None) as ws:
        topics: dict[int, str] = {}
        while len(topics) < len(CHANNELS):
            m = json.loads(await ws.recv())
            if m["op"] == "advertise":
                topics.update({c["id"]: c["topic"] for c in m["channels"]
                               if c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg"})
        ids = list(topics)
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": i, "channelId": c} for i, c in enumerate(ids)]}))
        ready.set()
        while len(seen) < len(CHANNELS):
            data = await asyncio.wait_for(ws.recv(), 60)
            if isinstance(data, bytes) and data[0] == 1:  # message data: opcode, subscription, time
                _, sub, _ = struct.unpack_from("<BIQ", data)
                seen[topics[ids[sub]]] += 1


@pytest.mark.slow
def test_a_websocket_client_gets_every_channel_and_leaving_changes_nothing(plan, tmp_path):
    recorder = StreamRecorder(tmp_path / "run.csv", mcap=tmp_path / "run.mcap", live="127.0.0.1:0")
    assert recorder.live_port > 0
    ready, seen = threading.Event(), Counter()
    client = threading.Thread(target=lambda: asyncio.run(_watch(recorder.live_port, ready, seen)))
    client.start()
    assert ready.wait(60)
    settings = tp.SimulationSettings(max_cycles=4 * CYCLES, settle_s=0.0)
    result = tp.simulate(plan, log=recorder, settings=settings)
    client.join(60)
    assert set(seen) == set(CHANNELS)
    # The client left during the run: the run, its log and its recording are whole.
    n = len(read_run_log(tmp_path / "run.csv")["t"])
    assert n == result.summary().cycles == 4 * CYCLES
    assert Counter(t for t, _, _ in read_mcap(tmp_path / "run.mcap")) == {t: n for t in CHANNELS}


def test_export_cli_converts_a_run_log_and_a_plan(recorded, tmp_path, capsys):
    out = tmp_path / "cli.mcap"
    assert main(["export", str(recorded / "run.csv"), "--mcap", str(out)]) == 0
    assert f"export: {CYCLES} cycles -> {out}" in capsys.readouterr().err
    assert main(["export", str(recorded / "run.csv"), "--mcap", str(out)]) == 2  # exists
    assert "already exists" in capsys.readouterr().err
    assert main(["export", str(PLAN_FILE), "--mcap", str(tmp_path / "plan.mcap")]) == 0
    got = _by_topic(tmp_path / "plan.mcap")
    n = len(got["/tdcr/actuation/command"])
    assert n > 10 and all(len(v) == n for v in got.values())
    plan = tp.Plan.load(PLAN_FILE)
    assert _close(got["/tdcr/actuation/command"][0][1].position, plan.actuations[0], 1e-6)
    assert math.isnan(got["/tdcr/tip"][0][1].pose.position.x)  # a plan measures nothing


@pytest.mark.parametrize("cut", [0, 8, 3000, -20])
def test_a_truncated_mcap_is_refused_in_one_line(recorded, tmp_path, capsys, cut):
    data = (recorded / "live.mcap").read_bytes()
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:cut] if cut >= 0 else data[:len(data) + cut])
    with pytest.raises(ConfigError, match="not a complete MCAP file"):
        read_mcap(bad)
    for argv in (["export", str(bad), "--mcap", str(tmp_path / "x.mcap")],
                 ["view", str(bad), "--out", str(tmp_path / "x.html")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(bad) in err
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.html").exists()


@pytest.mark.parametrize("text, expected", [("8765", ("127.0.0.1", 8765)),
                                            ("0.0.0.0:9000", ("0.0.0.0", 9000)), ("[::1]:0", ("::1", 0))])
def test_parse_live(text, expected):
    assert parse_live(text) == expected


@pytest.mark.parametrize("text", ["", "abc", "host:", "70000", ":12"])
def test_parse_live_refuses_what_is_not_an_address(text):
    with pytest.raises(InputError, match="--live"):
        parse_live(text)


def test_an_existing_mcap_is_refused_before_anything_runs(plan, tmp_path):
    out = tmp_path / "run.mcap"
    out.write_bytes(b"keep")
    with pytest.raises(InputError, match="already exists"):
        tp.simulate(plan, mcap=out, settings=tp.SimulationSettings(max_cycles=2, overwrite=False))
    assert out.read_bytes() == b"keep"
    with pytest.raises(InputError, match="recorder instance"):
        tp.simulate(plan, log=tp.RunRecorder(), mcap=out)


@pytest.mark.slow
def test_run_mcap_over_udp_against_sim_server(tmp_path, capfd, monkeypatch):
    from tdcr_planner.link import udp
    from test_udp import _start_sim_server

    monkeypatch.setattr(udp, "MAX_MISSING_PERIODS", 50)  # the workflow is under test, not the timing
    proc, url = _start_sim_server("--scene", "case3", "--seed", "2", "--watchdog-s", "2.0")
    try:
        code = main(["run", "--plan", str(PLAN_FILE), "--link", url, "--log", str(tmp_path / "run.csv"),
                     "--mcap", str(tmp_path / "run.mcap"), "--speed", "0.5", "--tip-speed", "80",
                     "--hold", "0.2", "--scene", "case3"])
        out, err = capfd.readouterr()
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert code == 0, out + err
    log = read_run_log(tmp_path / "run.csv")
    got = _by_topic(tmp_path / "run.mcap")
    assert all(len(v) == len(log["t"]) for v in got.values()) and set(got) == set(CHANNELS)
    # A real robot's link knows no true body: the true gaps are NaN, the true body is not drawn.
    assert all(math.isnan(g) for _, m in got["/tdcr/clearance"] for g in m.true_gaps_mm)
    assert not any(e.id == "body/true" for _, m in got["/tdcr/scene"] for e in m.entities)


def test_the_example_layout_plots_fields_the_channels_have():
    layout = json.loads((Path(__file__).parents[1] / "examples" / "foxglove_layout.json").read_text())
    fields = {"/tdcr/clearance": {"estimated_min_mm", "true_min_mm", "required_mm", "estimated_gaps_mm",
                                  "true_gaps_mm"}, "/tdcr/actuation/command": {"position"},
              "/tdcr/actuation/measured": {"position"}}
    paths = [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!") for p in c["paths"]]
    assert paths
    for path in paths:
        topic, field = path.split(".", 1)
        assert field.split("[")[0] in fields[topic], path
    panel = layout["configById"]["3D!tdcr"]
    assert set(panel["topics"]) <= set(CHANNELS) and panel["followTf"] == "world"


def test_a_session_that_never_starts_leaves_an_earlier_recording_alone(tmp_path):
    from tdcr_planner.recording.worker import StreamWorker

    out = tmp_path / "run.mcap"
    out.write_bytes(b"earlier")
    worker = StreamWorker(out, overwrite=True)
    worker.close()  # as the loop does when the link fails before the first cycle
    worker.close()
    assert out.read_bytes() == b"earlier"


def test_the_loops_process_runs_no_thread_for_the_recording(plan, tmp_path):
    # A queue's feeder thread would compete with the loop for the interpreter lock each cycle.
    before, seen = threading.active_count(), set()
    tp.simulate(plan, mcap=tmp_path / "run.mcap", callback=lambda k, row: seen.add(threading.active_count()),
                settings=tp.SimulationSettings(max_cycles=CYCLES, settle_s=0.0))
    assert seen == {before}
    assert len(_by_topic(tmp_path / "run.mcap")["/tdcr/tip"]) == CYCLES


def test_a_stalled_recording_process_never_blocks_the_loop_and_gets_every_row(plan, tmp_path):
    import os

    from tdcr_planner.recording.worker import StreamWorker

    rows = []
    tp.simulate(plan, callback=lambda k, row: rows.append(dict(row)),
                settings=tp.SimulationSettings(max_cycles=CYCLES, settle_s=0.0))
    worker = StreamWorker(tmp_path / "run.mcap")
    worker.start_run(plan.robot.to_dict(), plan.scene.to_dict(), 0.04)
    os.kill(worker._process.pid, signal.SIGSTOP)  # reads nothing until SIGCONT
    try:
        n = 0
        while not worker._pending:  # until the pipe is full: each put returned at once
            worker.put({**rows[n % CYCLES], "cycle": n, "t": 0.04 * n})
            n += 1
        worker.put({**rows[0], "cycle": n, "t": 0.04 * n})
    finally:
        os.kill(worker._process.pid, signal.SIGCONT)
    worker.close()
    assert len(_by_topic(tmp_path / "run.mcap")["/tdcr/tip"]) == n + 1


def test_a_port_in_use_is_refused_in_one_line(tmp_path):
    first = StreamRecorder(live="127.0.0.1:0")
    try:
        with pytest.raises(InputError, match=f"--live 127.0.0.1:{first.live_port}: cannot serve there"):
            StreamRecorder(live=f"127.0.0.1:{first.live_port}")
    finally:
        first.close()


def test_estimate_mcap_records_the_estimated_shapes(tmp_path, capsys):
    log = Path(__file__).parents[1] / "examples" / "recorded_run.csv"
    out, mcap = tmp_path / "shapes.csv", tmp_path / "shapes.mcap"
    assert main(["estimate", "--log", str(log), "--out", str(out), "--mcap", str(mcap), "--points", "4"]) == 0
    shapes = read_run_log(out)
    got = _by_topic(mcap)
    assert all(len(v) == len(shapes["t"]) for v in got.values())
    for k in (0, len(shapes["t"]) - 1):
        (body,) = [e for e in got["/tdcr/scene"][k][1].entities if e.id == "body/estimated"]
        pts = [[p.x, p.y, p.z] for p in body.lines[0].points]
        assert _close(pts, [[shapes[f"p{i}_{a}"][k] / 1000 for a in "xyz"] for i in range(1, 5)], 1e-9)
        tip = got["/tdcr/tip/estimated"][k][1].pose.position
        assert _close([tip.x, tip.y, tip.z], pts[-1], 1e-12)
