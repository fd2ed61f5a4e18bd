"""The wire contract (quad_core.wire): the table, the codecs both ways, strict decoding, and that
the nodes, the wiring and docs/wire.md say what the table says. Pure: no ROS graph (rclpy
messages are built without rclpy.init)."""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from quad_core import wire
from quad_core.types import FLIGHT_STATES, OUTPUT_LEVELS
from quad_core.wire import WireError
from quad_tools import wiring
from quad_tools.scenario import DEFAULT_TOPICS, load_scenario

ROOT = Path(__file__).resolve().parents[1]
#: Kinds without codecs: a Path is built pose by pose (the pose kind), diagnostics are free text.
NO_CODEC = ('path', 'diagnostics')
RNG = np.random.default_rng(7)
STAMP_S = 1234.567891234
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


def unit(n: int = 4) -> np.ndarray:
    q = RNG.normal(size=n)
    return q / np.linalg.norm(q)


# --- the table ---------------------------------------------------------------------------------

def test_every_topic_has_a_type_a_qos_and_nodes_at_its_ends():
    nodes = {*wire.SUITE_NODES, wire.REPLAY_NODE}
    assert len(wire.TOPICS) == len({t.name for t in wire.TOPICS.values()})
    for t in wire.TOPICS.values():
        assert re.fullmatch(r'[a-z_]+_msgs/msg/[A-Za-z0-9]+', t.type_name), t.name
        assert t.qos in wire.QOS_ROLES, t.name
        profile = wire.qos_of(t, wire.SENSOR_QOS['reliable'])
        assert isinstance(profile, QoSProfile)
        assert t.frame in (None, wire.WORLD, wire.BODY) and t.child_frame in (None, wire.BODY)
        assert set(t.publishers) <= nodes and set(t.subscribers) <= nodes, t.name
        assert t.meaning and t.name.startswith('/')
        assert t.kind in (*NO_CODEC, *wire.WORDS) or hasattr(wire, f'decode_{t.kind}'), t.name


def test_every_topic_constant_of_the_module_is_in_the_table():
    constants = [v for v in vars(wire).values() if isinstance(v, wire.Topic)]
    assert {id(v) for v in constants} == {id(v) for v in wire.TOPICS.values()}


def test_endpoints_take_the_contracts_type_name_and_qos():
    calls = []
    node = SimpleNamespace(create_publisher=lambda *a, **k: calls.append(a),
                           create_subscription=lambda *a, **k: calls.append(a))
    wire.advertise(node, wire.MOTOR)
    wire.subscribe(node, wire.OUTPUT_LEVEL, print, name='/other/level')
    sensor = wire.SENSOR_QOS['sensor_data']
    wire.advertise(node, wire.MOCAP, sensor, name=wire.mocap_topic('lid'))
    assert calls == [(wire.JointState, '/quad_smc/motor_command', wire.RELIABLE),
                     (wire.String, '/other/level', print, wire.LATCHED),
                     (wire.PoseStamped, '/vrpn_mocap/lid/pose', sensor)]
    with pytest.raises(ValueError, match='/quad_sim/imu'):
        wire.qos_of(wire.IMU)  # a sensor topic takes the node's choice
    with pytest.raises(ValueError, match='give its name'):
        wire.advertise(node, wire.MOCAP, sensor)
    assert wire.ready_topic('quad_smc') == '/quad_smc/ready'


def test_the_qos_roles_are_the_profiles_the_suite_always_offered():
    """Byte-identical bags: the recorder writes the offered QoS into the bag's metadata."""
    r, latched, shallow = wire.RELIABLE, wire.LATCHED, wire.SHALLOW
    assert (r.depth, r.reliability.name, r.durability.name) == (1000, 'RELIABLE', 'VOLATILE')
    assert (latched.depth, latched.reliability.name, latched.durability.name) == (
        1, 'RELIABLE', 'TRANSIENT_LOCAL')
    assert (shallow.depth, shallow.reliability.name) == (10, 'RELIABLE')
    assert wire.SENSOR_QOS['sensor_data'].reliability.name == 'BEST_EFFORT'


def test_the_recorded_defaults_are_contract_topics():
    """quad_tools.scenario stays free of ROS (the headless runner imports it), so its default
    record list is written out there; every entry must be the contract's."""
    assert set(DEFAULT_TOPICS) <= {*wire.TOPICS, wire.mocap_topic()}


# --- round trips -------------------------------------------------------------------------------

def _exact(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


KINDS = {
    'pose': (wire.encode_pose, wire.decode_pose, lambda: (RNG.normal(size=3), unit())),
    'imu': (wire.encode_imu, wire.decode_imu, lambda: (RNG.normal(size=3), RNG.normal(size=3))),
    'odometry': (wire.encode_odometry, wire.decode_odometry, lambda: (
        RNG.normal(size=3), unit(), RNG.normal(size=3), RNG.normal(size=3))),
    'motor': (wire.encode_motor, wire.decode_motor, lambda: (
        RNG.uniform(0, 11.1, 4), RNG.uniform(0, 900, 4))),
    'wrench': (wire.encode_wrench, wire.decode_wrench, lambda: (
        float(RNG.uniform(0, 40)), RNG.normal(size=3))),
    'attitude': (wire.encode_attitude, wire.decode_attitude, lambda: (unit(),)),
    'body_rate': (wire.encode_body_rate, wire.decode_body_rate, lambda: (RNG.normal(size=3),)),
    'surfaces': (wire.encode_surfaces, wire.decode_surfaces, lambda: (
        RNG.normal(size=3), RNG.normal(size=3))),
    'disturbance': (wire.encode_disturbance, wire.decode_disturbance,
                    lambda: (RNG.normal(size=3),)),
}


def test_every_kind_of_the_table_has_its_codecs_here():
    kinds = {t.kind for t in wire.TOPICS.values()} - set(NO_CODEC) - set(wire.WORDS) - {'clock'}
    assert kinds == set(KINDS)


@pytest.mark.parametrize('kind', KINDS)
def test_values_round_trip_exactly(kind):
    encode, decode, values = KINDS[kind]
    for _ in range(50):
        sent = values()
        msg = encode(STAMP_S, *sent)
        t, *got = decode(msg)
        assert wire.stamp_ns(msg.header.stamp) == round(STAMP_S * 1e9)
        assert t == wire.from_time(wire.to_time(STAMP_S))
        _exact(got, sent)


def test_a_shared_stamp_is_used_as_it_is():
    stamp = wire.to_time(2.5)
    msg = wire.encode_motor(stamp, np.ones(4), np.ones(4))
    assert msg.header.stamp is stamp


def test_the_wrench_carries_the_papers_torques_about_the_body_axes():
    """τ1 is about body y, τ2 about body x (eq. (2), docs/errata.md item 1)."""
    msg = wire.encode_wrench(0.0, 20.0, [0.1, 0.2, 0.3])
    t = msg.wrench.torque
    assert (msg.wrench.force.z, t.x, t.y, t.z) == (20.0, 0.2, 0.1, 0.3)
    assert msg.header.frame_id == 'base_link'
    np.testing.assert_array_equal(np.array([0.1, 0.2, 0.3])[wire.BODY_XYZ], [t.x, t.y, t.z])


def test_state_rows_are_euler_angles_and_rates():
    msg = wire.encode_odometry(1.0, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0], [4.0, 5.0, 6.0],
                               [0.1, 0.2, 0.3])
    t, row = wire.decode_state(msg)
    assert t == 1.0
    np.testing.assert_array_equal(row, [1, 2, 3, 4, 5, 6, 0, 0, 0, 0.1, 0.2, 0.3])


def test_clock_and_words_round_trip():
    assert wire.decode_clock(wire.encode_clock(STAMP_S)) == wire.from_time(wire.to_time(STAMP_S))
    for topic, words in ((wire.FLIGHT_STATE, FLIGHT_STATES), (wire.OUTPUT_LEVEL, OUTPUT_LEVELS)):
        for word in words:
            assert wire.decode_text(wire.encode_text(word), topic) == word
    status = 'waiting for /quad_smc/motor_command (1 of 2 subscribers matched)'
    assert wire.decode_text(wire.encode_text(status), wire.READY) == status


def test_joint_states_are_read_by_name():
    """A JointState pairs names and values by index: any order of the contract's names."""
    msg = wire.encode_motor(0.0, [1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0])
    msg.name = ['rotor_3', 'rotor_1', 'rotor_4', 'rotor_2']
    _, voltage, speed = wire.decode_motor(msg)
    np.testing.assert_array_equal(voltage, [2.0, 4.0, 1.0, 3.0])
    np.testing.assert_array_equal(speed, [20.0, 40.0, 10.0, 30.0])


# --- strict decoding ---------------------------------------------------------------------------

def _motor(**changes):
    msg = wire.encode_motor(0.0, np.ones(4), np.ones(4))
    for name, value in changes.items():
        setattr(msg, name, value)
    return msg


@pytest.mark.parametrize('msg, field', [
    (_motor(name=['rotor_0', 'rotor_2', 'rotor_3', 'rotor_4']), 'name'),
    (_motor(name=['rotor_1', 'rotor_1', 'rotor_3', 'rotor_4']), 'name'),
    (_motor(name=['rotor_1', 'rotor_2', 'rotor_3']), 'name'),
    (_motor(effort=[1.0, 2.0, 3.0]), 'effort'),
    (_motor(velocity=[]), 'velocity'),
])
def test_a_motor_command_off_the_contract_is_refused(msg, field):
    with pytest.raises(WireError, match=f'^/quad_smc/motor_command: {field}: '):
        wire.decode_motor(msg)


def test_surfaces_of_another_name_are_refused_naming_it():
    msg = wire.encode_surfaces(0.0, np.zeros(3), np.zeros(3))
    msg.name = [*wire.SURFACE_NAMES[:5], 's_yaw']
    with pytest.raises(WireError, match=r'/quad_smc/sliding_surfaces: name: .*s_yaw'):
        wire.decode_surfaces(msg)


@pytest.mark.parametrize('kind, topic, frame', [
    ('wrench', wire.WRENCH, 'world'), ('attitude', wire.ATTITUDE, 'base_link'),
    ('body_rate', wire.BODY_RATE, ''), ('imu', wire.IMU, 'imu_link'),
    ('pose', wire.MOCAP.renamed('/vrpn_mocap/quad/pose'), 'map'),
    ('pose', wire.REFERENCE, 'base_link'), ('odometry', wire.TRUTH, 'odom'),
])
def test_a_message_in_another_frame_is_refused(kind, topic, frame):
    encode, decode, values = KINDS[kind]
    msg = encode(0.0, *values())
    msg.header.frame_id = frame
    with pytest.raises(WireError, match=f'^{topic.name}: header.frame_id: expected'):
        decode(msg, topic)


def test_odometry_of_another_child_frame_is_refused():
    msg = wire.encode_odometry(0.0, np.zeros(3), unit(), np.zeros(3), np.zeros(3))
    msg.child_frame_id = 'imu'
    for decode in (wire.decode_odometry, wire.decode_state):
        with pytest.raises(WireError, match='^/quad_sim/ground_truth: child_frame_id: '):
            decode(msg)


def test_a_frame_the_contract_leaves_free_is_not_checked():
    msg = wire.encode_pose(0.0, np.zeros(3), unit(), frame='vicon')
    assert wire.decode_pose(msg, wire.SIM_MOCAP)[0] == 0.0  # any mocap source's world frame


def test_a_missing_field_is_named():
    """A message class without a field the contract reads (a renamed field): the decoder
    names the topic and the field path, whatever the class (rclpy's, rosbags', this one)."""
    stamp = SimpleNamespace(sec=1, nanosec=0)
    renamed = SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=list(wire.ROTOR_NAMES),
                              efforts=[1.0] * 4, velocity=[1.0] * 4)
    with pytest.raises(WireError, match=r'^/quad_smc/motor_command: effort: no such field'):
        wire.decode_motor(renamed)
    odd = SimpleNamespace(header=SimpleNamespace(stamp=stamp, frame_id='base_link'),
                          wrench=SimpleNamespace(force=SimpleNamespace(z=1.0)))
    with pytest.raises(WireError, match=r'^/quad_smc/wrench: wrench.torque.x: no such field'):
        wire.decode_wrench(odd)


def test_a_word_off_the_contract_is_refused():
    with pytest.raises(WireError, match="^/quad_smc/output_level: data: expected one of"):
        wire.decode_text(wire.encode_text('torques'), wire.OUTPUT_LEVEL)
    with pytest.raises(WireError, match='^/quad_smc/flight_state: data: '):
        wire.decode_text(wire.encode_text('flying'), wire.FLIGHT_STATE)


# --- the nodes and the wiring say what the table says ------------------------------------------

def entry(name: str) -> wire.Topic:
    """The table's topic of a concrete name (``/vrpn_mocap/quad/pose`` is ``<body>``'s)."""
    for t in wire.TOPICS.values():
        if re.fullmatch(re.sub(r'<\w+>', r'[A-Za-z_][A-Za-z0-9_]*', t.name), name):
            return t
    raise AssertionError(f'{name}: not a topic of the contract')


def wirings(tmp_path, monkeypatch) -> list[dict[str, dict]]:
    """Each node's parameters in the suite's wirings: ideal and realistic sensing, Vicon UDP,
    real time, and the controller's and the bridge's MAVLink options."""
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(ROOT / 'config'))
    out = []
    for name, lockstep in (('paper_helix', True), ('paper_helix_sensed', True), ('demo', True),
                           ('demo', False)):
        scenario, path = load_scenario(name)
        out.append({s.name: s.params for s in wiring.nodes(scenario, path, tmp_path / 'bag',
                                                           lockstep)})
    mavlink = {**out[1]}
    mavlink['quad_smc'] = {**mavlink['quad_smc'], 'output.level': 'rates_thrust'}
    mavlink['quad_mocap_bridge'] = {**mavlink['quad_mocap_bridge'], 'mavlink.url': 'udpin:x:1',
                                    'mavlink.setpoints': True, 'udp.bodies': ['lid']}
    return [*out, mavlink]


def test_the_wirings_topics_are_the_contracts(tmp_path, monkeypatch):
    """What the wiring says each node publishes is what the table says it publishes (every
    topic, over the wirings), and what it subscribes to the table lets it."""
    published = {name: set() for name in wire.SUITE_NODES}
    for params in wirings(tmp_path, monkeypatch):
        for name, p in params.items():
            pubs, subs = wiring._endpoints(name, p)
            for topic in pubs:
                assert name in entry(topic).publishers, (name, topic)
                published[name].add(entry(topic).name)
            for topic in subs:
                ends = entry(topic).subscribers
                assert name == 'recorder' or name in ends, (name, topic)
    for name, topics in published.items():
        # Every node's /<node>/ready is quad_core.nodes's, outside the wiring's handshake.
        assert topics == {t.name for t in wire.TOPICS.values()
                          if name in t.publishers and t is not wire.READY}, name


#: The modules that create a node's endpoints, and whose node they are.
NODE_MODULES = {'quad_smc/quad_smc/smc_node.py': 'quad_smc',
                'quad_sim/quad_sim/sim_node.py': 'quad_sim',
                'quad_sim/quad_sim/vicon_emitter.py': 'quad_sim',
                'quad_mocap_bridge/quad_mocap_bridge/bridge_node.py': 'quad_mocap_bridge',
                'quad_mocap_bridge/quad_mocap_bridge/mavlink_output.py': 'quad_mocap_bridge',
                'quad_tools/quad_tools/replay.py': wire.REPLAY_NODE}
#: The only direct create_publisher / create_subscription calls: the contract's own, the
#: counting publisher's, and the recorder's raw subscriptions (any topic it is told).
DIRECT = {('quad_core/quad_core/wire.py', 'advertise'),
          ('quad_core/quad_core/wire.py', 'subscribe'),
          ('quad_core/quad_core/nodes.py', 'create_publisher'),
          ('quad_tools/quad_tools/recorder_node.py', '_subscribe')}


def _sources() -> dict[str, ast.Module]:
    return {str(p.relative_to(ROOT / 'src')): ast.parse(p.read_text())
            for p in sorted((ROOT / 'src').glob('*/*/*.py')) if p.parent.name != 'test'}


def test_no_endpoint_bypasses_the_contract():
    """Endpoints are made through wire.advertise / wire.subscribe only, which take a Topic of
    the table: a new topic has to be written into the contract first."""
    direct = set()
    for path, tree in _sources().items():
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef):
                continue
            for call in ast.walk(fn):
                if isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute) and \
                        call.func.attr in ('create_publisher', 'create_subscription'):
                    direct.add((path, fn.name))
    assert direct == DIRECT


def test_each_node_uses_the_topics_the_contract_gives_it():
    """The table's topics a node's modules name are topics the table has that node at one end
    of, and a node module names no topic as a string."""
    sources = _sources()
    for path, node in NODE_MODULES.items():
        tree = sources[path]
        named = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)
                 and isinstance(n.value, ast.Name) and n.value.id == 'wire'
                 and isinstance(getattr(wire, n.attr, None), wire.Topic)}
        assert named, path
        for attr in named:
            topic = getattr(wire, attr)
            assert node in topic.publishers + topic.subscribers, (path, topic.name)
        strings = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
                   and isinstance(n.value, str) and re.fullmatch(r'/[a-z_]+(/[a-z_<>]+)+', n.value)]
        assert not strings, (path, strings)


# --- docs/wire.md ------------------------------------------------------------------------------

def test_docs_wire_md_lists_exactly_the_contracts_topics():
    """docs/wire.md holds the table as the contract renders it (regenerate it with
    ``python -c 'from quad_core import wire; print(wire.table_markdown())'``)."""
    text = (ROOT / 'docs' / 'wire.md').read_text()
    assert wire.table_markdown() in text
    rows = re.findall(r'^\| `(/[^`]+)` \| ([^ |]+) \| ([a-z]+) \|', text, re.MULTILINE)
    assert rows == [(t.name, t.type_name, t.qos) for t in wire.TOPICS.values()]


ROSBAGS = get_typestore(Stores.ROS2_JAZZY)
STAMPS_NS = st.integers(-2**31 * 10**9, 2**31 * 10**9 - 1)
#: Each encoder the nodes serialise in place, with its value shapes after the stamp.
IN_PLACE = {
    'pose': (wire.encode_pose, (3, 4)),
    'pose in another frame': (functools.partial(wire.encode_pose, frame='a_longer_frame'),
                              (3, 4)),
    'motor': (wire.encode_motor, (4, 4)),
    'wrench': (wire.encode_wrench, (None, 3)),
    'surfaces': (wire.encode_surfaces, (3, 3)),
    'odometry': (wire.encode_odometry, (3, 4, 3, 3)),
    'attitude': (wire.encode_attitude, (4,)),
    'body rate': (wire.encode_body_rate, (3,)),
}


def values_of(shapes: tuple) -> st.SearchStrategy:
    floats = st.floats(allow_nan=False)
    return st.tuples(*(floats if n is None else st.tuples(*[floats] * n) for n in shapes))


@pytest.mark.parametrize('kind', list(IN_PLACE))
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_a_message_serialised_in_place_reads_as_the_encoders(kind, data):
    """The bridge and the controller publish their per-sample messages as bytes written into
    a template, again and again: each time they deserialise to the encoder's message of the
    same values, nothing of the one before (the padding bytes are whatever rclpy's memory
    held, so bytes are not compared), and rosbags reads them."""
    encoder, shapes = IN_PLACE[kind]
    serialized = wire.Serialized(encoder, *shapes)
    for _ in range(3):
        stamp_ns, values = data.draw(STAMPS_NS), data.draw(values_of(shapes))
        msg = encoder(0.0, *values)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        packed = serialized.encode(stamp_ns, *values)
        assert deserialize_message(packed, type(msg)) == msg
        # As a bag holds it, to eval: rosbags checks the length too.
        read = ROSBAGS.deserialize_cdr(packed, f'{type(msg).__module__.split(".")[0]}/msg/'
                                               f'{type(msg).__name__}')
        assert wire.stamp_ns(read.header.stamp) == stamp_ns


def test_sentinels_left_in_rclpys_memory_do_not_move_a_value():
    """rclpy leaves padding bytes as its memory held them: a template serialised right after
    another (the same sentinels, here many times over) still finds each value once."""
    for _ in range(50):
        for encoder, shapes in IN_PLACE.values():
            wire.Serialized(encoder, *shapes)


def test_a_motor_command_serialised_in_place_reads_back_as_sent():
    packed = wire.Serialized(wire.encode_motor, 4, 4).encode(
        1_500_000_001, [1.0, 2.0, 3.0, 4.0], [400.0, 401.0, 402.0, 403.0])
    msg = deserialize_message(packed, JointState)
    _, voltage, speed = wire.decode_motor(msg)
    assert wire.stamp_ns(msg.header.stamp) == 1_500_000_001
    assert voltage.tolist() == [1.0, 2.0, 3.0, 4.0]
    assert speed.tolist() == [400.0, 401.0, 402.0, 403.0]


def test_an_encoder_that_does_not_write_its_values_as_given_is_refused():
    """A value the encoder transforms (here, scaled) cannot be found in the template: refused
    when the serializer is built, not published wrong."""
    def scaled(stamp: float, voltage: list, speed: list):
        return wire.encode_motor(stamp, [2 * v for v in voltage], speed)
    with pytest.raises(RuntimeError, match='JointState of scaled is not serialised as expected'):
        wire.Serialized(scaled, 4, 4)


@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_one_non_finite_value_anywhere_is_not_finite(bad):
    assert wire.finite(1.0, np.ones(3), np.ones((2, 4)))
    for where in range(4):
        values = [np.zeros(3), np.zeros(4), np.zeros((2, 3)), 0.0]
        if where == 3:
            values[3] = bad
        else:
            values[where].flat[-1] = bad
        assert not wire.finite(*values), where
