"""quad_tools.bag without DDS: bags read back by rosbags and mcap_ros2, metadata, repair, cuts."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import yaml
import zstandard
from ament_index_python.packages import get_package_share_directory
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Imu, JointState

from quad_tools.bag import (
    BagWriter,
    NotABagError,
    TruncatedBagWarning,
    qos_dict,
    read_messages,
    repair,
)
from quad_tools.bag.cli import main_bag
from quad_tools.bag.metadata import KEYS, dump_yaml

with warnings.catch_warnings():
    # mcap_ros2.reader warns on import that it is deprecated (read_ros2_messages still works).
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

# rosbags' message parser (lark) imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')

T0 = 1_700_000_000_000_000_000
N = 60
TOPICS = {'/imu': 'sensor_msgs/msg/Imu', '/pose': 'geometry_msgs/msg/PoseStamped',
          '/odom': 'nav_msgs/msg/Odometry', '/joints': 'sensor_msgs/msg/JointState'}
BEST_EFFORT = qos_dict(history='unknown', depth=0, reliability='best_effort')
RELIABLE = qos_dict(history='unknown', depth=0)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def sample(topic: str, i: int):
    """A message for ``topic`` whose fields encode ``i`` (checked after reading back)."""
    if topic == '/imu':
        m = Imu()
        m.linear_acceleration.z = float(i)
    elif topic == '/pose':
        m = PoseStamped()
        m.pose.position.x = float(i)
    elif topic == '/odom':
        m = Odometry()
        m.pose.pose.position.x = float(i)
        m.child_frame_id = f'base_{i}'
    else:
        # Every array filled: with empty trailing arrays rclpy's CDR ends in alignment padding
        # that rosbags rejects ("CDR message size mismatch"), whoever wrote the bag.
        m = JointState(name=['a', 'b'], position=[float(i), -float(i)], velocity=[0.0, 1.0],
                       effort=[2.0, 3.0])
    m.header.stamp.sec, m.header.frame_id = i, 'world'
    return m


def value_of(topic: str, msg) -> float:
    if topic == '/imu':
        return msg.linear_acceleration.z
    if topic in ('/pose', '/odom'):
        return msg.pose.position.x if topic == '/pose' else msg.pose.pose.position.x
    return msg.position[0]


def write_bag(path: Path, n: int = N, chunk_size: int = 4096) -> list[tuple[str, int, int]]:
    """A bag of ``n`` messages per topic; returns (topic, i, log_time) in write order."""
    written = []
    with BagWriter(path, chunk_size=chunk_size) as w:
        for topic, type_name in TOPICS.items():
            w.add_topic(topic, type_name, [BEST_EFFORT if topic == '/pose' else RELIABLE])
        for i in range(n):
            for k, topic in enumerate(TOPICS):
                t = T0 + i * 10_000_000 + k
                w.write(topic, serialize_message(sample(topic, i)), t, t - 500)
                written.append((topic, i, t))
    return written


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> tuple[Path, list[tuple[str, int, int]]]:
    path = tmp_path_factory.mktemp('bags') / 'flight'
    return path, write_bag(path)


def mcap_file(bag_dir: Path) -> Path:
    return bag_dir / f'{bag_dir.name}_0.mcap'


def rosbags_read(bag_dir: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message rosbags actually deserializes, per topic (not the yaml counts)."""
    got: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag_dir], default_typestore=TYPESTORE) as reader:
        for conn, t, raw in reader.messages(connections=reader.connections):
            got.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return got


def expected_definition(root: str, deps: list[str]) -> bytes:
    """rosbag2's schema text, built from the installed files and a known dependency order."""
    def text(name: str) -> bytes:
        pkg, *_, typ = name.split('/')
        return (Path(get_package_share_directory(pkg)) / 'msg' / f'{typ}.msg').read_bytes()
    out = text(root)
    for dep in deps:
        out += b'\n' + b'=' * 80 + b'\n' + f'MSG: {dep}\n'.encode() + text(dep)
    return out


HEADER = ['std_msgs/Header', 'builtin_interfaces/Time']
DEPENDENCIES = {
    'nav_msgs/msg/Odometry': [
        'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point',
        'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
        'geometry_msgs/Vector3', *HEADER],
    'sensor_msgs/msg/Imu': ['geometry_msgs/Quaternion', 'geometry_msgs/Vector3', *HEADER],
    'geometry_msgs/msg/PoseStamped': ['geometry_msgs/Pose', 'geometry_msgs/Point',
                                      'geometry_msgs/Quaternion', *HEADER],
    'sensor_msgs/msg/JointState': HEADER,
}


def installed_hash(type_name: str) -> str:
    pkg, _, typ = type_name.split('/')
    path = Path(get_package_share_directory(pkg)) / 'msg' / f'{typ}.json'
    hashes = {h['type_name']: h['hash_string'] for h in json.loads(path.read_text())['type_hashes']}
    return hashes[type_name]


# --- reading back ------------------------------------------------------------------------------

def test_rosbags_deserializes_every_message(bag):
    path, written = bag
    got = rosbags_read(path)
    assert {t: len(v) for t, v in got.items()} == {t: N for t in TOPICS}
    for topic, msgs in got.items():
        assert [value_of(topic, m) for _, m in msgs] == [float(i) for i in range(N)]
        assert [t for t, _ in msgs] == [t for tp, _, t in written if tp == topic]
    assert got['/odom'][7][1].child_frame_id == 'base_7'


def test_mcap_ros2_decodes_every_message_from_our_schemas(bag):
    path, _ = bag
    got: dict[str, list[float]] = {}
    for m in read_ros2_messages(str(mcap_file(path))):
        got.setdefault(m.channel.topic, []).append(value_of(m.channel.topic, m.ros_msg))
        assert m.publish_time_ns == m.log_time_ns - 500
    assert got == {t: [float(i) for i in range(N)] for t in TOPICS}


def test_our_reader_yields_rclpy_messages_in_file_order(bag):
    path, written = bag
    msgs = list(read_messages(path))
    assert [(m.topic, m.log_time_ns) for m in msgs] == [(t, lt) for t, _, lt in written]
    assert isinstance(msgs[2].message, Odometry) and msgs[2].type == 'nav_msgs/msg/Odometry'
    assert [value_of(m.topic, m.message) for m in msgs[:4]] == [0.0] * 4
    only = list(read_messages(mcap_file(path), topics=['/joints']))
    assert len(only) == N and {m.topic for m in only} == {'/joints'}


# --- file contents -----------------------------------------------------------------------------

def test_schemas_are_rosbag2_full_text(bag):
    path, _ = bag
    with open(mcap_file(path), 'rb') as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TOPICS.values())
    for name, deps in DEPENDENCIES.items():
        assert schemas[name].encoding == 'ros2msg'
        assert schemas[name].data == expected_definition(name, deps), name
    odom = schemas['nav_msgs/msg/Odometry'].data.decode()
    assert odom.startswith('# This represents an estimate of a position and velocity')
    assert '\nMSG: geometry_msgs/PoseWithCovariance\n' in odom
    assert odom.count('MSG: geometry_msgs/Quaternion') == 1


def test_header_channels_and_rosbag2_metadata_record(bag):
    path, _ = bag
    with open(mcap_file(path), 'rb') as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        records = list(reader.iter_metadata())
    assert header.profile == 'ros2' and header.library
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert channel.metadata['topic_type_hash'] == installed_hash(TOPICS[channel.topic])
        qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert qos == [BEST_EFFORT if channel.topic == '/pose' else RELIABLE]
    assert [r.name for r in records] == ['rosbag2']
    serialized = yaml.safe_load(records[0].metadata['serialized_metadata'])
    on_disk = yaml.safe_load((path / 'metadata.yaml').read_text())
    assert serialized == on_disk['rosbag2_bagfile_information']


def test_metadata_yaml_is_version_9_in_rosbag2_key_order(bag):
    path, _ = bag
    text = (path / 'metadata.yaml').read_text()
    meta = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert tuple(meta) == KEYS
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == N * len(TOPICS)
    assert meta['starting_time']['nanoseconds_since_epoch'] == T0
    assert meta['duration']['nanoseconds'] == (N - 1) * 10_000_000 + len(TOPICS) - 1
    assert meta['relative_file_paths'] == ['flight_0.mcap']
    assert meta['files'][0]['message_count'] == N * len(TOPICS)
    assert meta['ros_distro'] == 'jazzy' and meta['custom_data'] is None
    assert 'compression_format: ""' in text
    for entry in meta['topics_with_message_count']:
        topic = entry['topic_metadata']
        assert list(topic) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                               'type_description_hash']
        assert isinstance(topic['offered_qos_profiles'], list)
        assert topic['offered_qos_profiles'][0]['deadline'] == {'sec': 9223372036,
                                                                'nsec': 854775807}
        assert topic['type_description_hash'] == installed_hash(topic['type'])
        assert topic['type_description_hash'].startswith('RIHS01_')
        assert entry['message_count'] == N


@pytest.mark.parametrize('value', [
    '', 'true', 'null', '123', '1e3', 'a: b', '#x', ' lead', 'x #y', "it's", '- a', '~',
    {'k': [], 'm': {}, 'n': None}, [[1, 2], {'a': [{'b': 'c'}]}], [], {}])
def test_yaml_dump_round_trips(value):
    assert yaml.safe_load(dump_yaml(value)) == value


def test_writer_refuses_an_existing_folder(tmp_path):
    (tmp_path / 'old').mkdir()
    (tmp_path / 'old' / 'x').write_text('keep')
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'old')


# --- crash safety ------------------------------------------------------------------------------

def test_flushed_messages_survive_without_close(tmp_path):
    """A snapshot of an open bag (what a kill leaves) holds everything up to the last flush."""
    now = [0.0]
    w = BagWriter(tmp_path / 'live', flush_interval_s=0.5, clock=lambda: now[0])
    w.add_topic('/imu', TOPICS['/imu'], [RELIABLE])
    for i in range(30):
        now[0] = i * 0.125
        w.write('/imu', serialize_message(sample('/imu', i)), T0 + i)
    snap = tmp_path / 'snap'
    shutil.copytree(tmp_path / 'live', snap)
    w.close()
    shutil.move(snap / 'live_0.mcap', snap / 'snap_0.mcap')
    meta = yaml.safe_load((snap / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    flushed = meta['message_count']
    assert flushed == 29  # flushed every 0.5 s of the clock: after i = 4, 8, ..., 28
    cuts = []
    msgs = list(read_messages(snap, on_truncated=cuts.append))
    assert len(msgs) == flushed and len(cuts) == 1 and not cuts[0].data_complete


def chunks(path: Path) -> list[tuple[int, int, list[int]]]:
    """(start offset, end offset, the file offsets where each of its messages ends) of each
    chunk, from the complete file's chunk index and the chunks' own record layout."""
    with open(path, 'rb') as f:
        indexes = make_reader(f).get_summary().chunk_indexes
        out = []
        for ci in indexes:
            f.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            data = _decompressed(chunk)
            start = ci.chunk_start_offset + 9 + 32 + len(chunk.compression) + 8
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                        [start + end for end in _message_ends(data)]))
    return out


def _decompressed(chunk) -> bytes:
    if chunk.compression == 'zstd':
        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    return lz4.frame.decompress(chunk.data) if chunk.compression == 'lz4' else chunk.data


def _message_ends(data: bytes) -> list[int]:
    """Offsets in a chunk's records where each message record ends."""
    ends, at = [], 0
    while at < len(data):
        end = at + 9 + int.from_bytes(data[at + 1:at + 9], 'little')
        if data[at] == 0x05:
            ends.append(end)
        at = end
    return ends


def cut_points(path: Path) -> list[tuple[int, int, bool]]:
    """(cut offset, complete messages before it, data complete) for cuts of several kinds."""
    layout = chunks(path)
    assert len(layout) >= 4
    ends = [e for _, _, message_ends in layout for e in message_ends]
    size = path.stat().st_size
    with open(path, 'rb') as f:
        header_end = 8 + 9 + int.from_bytes(f.read(18)[9:17], 'little')
    offsets = [
        header_end + 3,                                  # nothing but the header
        layout[1][1] - 40,                               # inside the second chunk
        layout[2][1],                                    # right after a chunk
        layout[2][1] + 5,                                # inside its message index
        (layout[-1][0] + layout[-1][1]) // 2,            # inside the last chunk
        layout[-1][0] + 20,                              # inside the last chunk's header
    ]
    cuts = [(o, sum(e <= o for e in ends), False) for o in offsets]
    return cuts + [(size - 10, len(ends), True)]          # inside the footer


def truncated_copy(src: Path, dst: Path, offset: int) -> Path:
    """A copy of bag ``src`` whose MCAP file is cut at ``offset``, as a kill leaves it."""
    shutil.copytree(src, dst)
    with open(dst / mcap_file(src).name, 'r+b') as f:
        f.truncate(offset)
    return dst


def test_truncated_files_read_to_the_last_chunk_and_repair(bag, tmp_path):
    path, written = bag
    for k, (offset, expected, complete) in enumerate(cut_points(mcap_file(path))):
        cut = truncated_copy(path, tmp_path / f'cut{k}', offset)
        cuts = []
        msgs = list(read_messages(cut, on_truncated=cuts.append))
        assert [m.log_time_ns for m in msgs] == [t for _, _, t in written[:expected]], offset
        assert len(cuts) == 1 and cuts[0].data_complete == complete, offset
        with pytest.warns(TruncatedBagWarning):
            assert sum(1 for _ in read_messages(cut)) == expected

        report = repair(cut)
        assert report.files[0].recovered and report.files[0].backup.is_file()
        assert report.metadata['message_count'] == expected
        got = rosbags_read(cut)
        assert sum(len(v) for v in got.values()) == expected, offset
        again = []
        assert len(list(read_messages(cut, on_truncated=again.append))) == expected
        assert again == []


def test_repair_rebuilds_deleted_metadata(bag, tmp_path):
    path, _ = bag
    original = yaml.safe_load((path / 'metadata.yaml').read_text())
    copy = tmp_path / 'flight'
    shutil.copytree(path, copy)
    (copy / 'metadata.yaml').unlink()
    report = repair(copy)
    assert not report.files[0].recovered and report.files[0].truncation is None
    assert yaml.safe_load((copy / 'metadata.yaml').read_text()) == original
    assert sum(len(v) for v in rosbags_read(copy).values()) == N * len(TOPICS)


def test_reads_and_repairs_a_bag_written_by_rosbags(tmp_path):
    """Another rosbag2 writer's bag: our reader, and repair's metadata, agree with rosbags."""
    path = tmp_path / 'other'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/odom', TOPICS['/odom'], typestore=TYPESTORE)
        for i in range(25):
            writer.write(conn, T0 + i, serialize_message(sample('/odom', i)))
    msgs = list(read_messages(path))
    assert [value_of('/odom', m.message) for m in msgs] == [float(i) for i in range(25)]
    (path / 'metadata.yaml').unlink()
    report = repair(path)
    assert [(t.name, t.type, t.message_count) for t in report.topics] == [
        ('/odom', TOPICS['/odom'], 25)]
    assert len(rosbags_read(path)['/odom']) == 25


# --- command line ------------------------------------------------------------------------------

def test_cli_repair(bag, tmp_path, capsys):
    path, _ = bag
    copy = truncated_copy(path, tmp_path / 'killed', chunks(mcap_file(path))[2][1] + 5)
    assert main_bag(['repair', str(copy)]) == 0
    out = capsys.readouterr().out
    assert 'truncated' in out and 'metadata.yaml' in out and '/odom' in out


def test_cli_rejects_what_is_not_a_bag(tmp_path, capsys):
    assert main_bag(['repair', str(tmp_path / 'missing')]) == 2
    (tmp_path / 'empty').mkdir()
    assert main_bag(['repair', str(tmp_path / 'empty')]) == 2
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'not an mcap file at all')
    assert main_bag(['repair', str(tmp_path / 'junk')]) == 2
    err = capsys.readouterr().err
    assert 'no *.mcap file' in err and 'bad magic' in err
    with pytest.raises(NotABagError):
        list(read_messages(tmp_path / 'junk'))


# --- a cut inside a compressed chunk -----------------------------------------------------------

def foreign_mcap(folder: Path, compression: str, n: int = 2500) -> tuple[Path, list[int]]:
    """A ``ros2 bag record``-style MCAP (no metadata.yaml) whose messages all sit in one
    compressed chunk, as a large chunk size gives; returns the file and the log times."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    from quad_tools.bag.metadata import TopicRecord
    from quad_tools.bag.schema import message_definition
    from quad_tools.bag.writer import channel_metadata

    folder.mkdir()
    path = folder / f'{folder.name}_0.mcap'
    rng = np.random.default_rng(0)
    times = []
    with open(path, 'wb') as f:
        writer = McapWriter(f, chunk_size=64 * 1024 * 1024,
                            compression=CompressionType[compression.upper()])
        writer.start('ros2', 'ros2 bag record (test)')
        ids = {}
        for topic in ('/imu', '/pose'):
            encoding, data = message_definition(TOPICS[topic])
            schema = writer.register_schema(TOPICS[topic], encoding, data)
            ids[topic] = writer.register_channel(topic, 'cdr', schema, channel_metadata(
                TopicRecord(topic, TOPICS[topic], [RELIABLE])))
        for i in range(n):
            topic = '/imu' if i % 4 else '/pose'
            msg = sample(topic, i)
            if topic == '/imu':  # noise, so that the chunk does not compress to nothing
                msg.angular_velocity.x, msg.angular_velocity.y = rng.normal(size=2).tolist()
            t = T0 + i * 2_000_000
            writer.add_message(ids[topic], t, serialize_message(msg), t)
            times.append(t)
        writer.finish()
    return path, times


def decodable_messages(path: Path, cut: int) -> int:
    """How many messages of the file's one chunk lie wholly in what its data decodes to when
    the file is cut at ``cut``: the messages' end offsets in the whole chunk, against a
    streaming decompression (the library's own) of the compressed bytes before the cut."""
    ((start, _, _),) = chunks(path)
    with open(path, 'rb') as f:
        f.seek(start)
        chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
    data_at = start + 9 + 32 + len(chunk.compression) + 8
    before = chunk.data[:max(0, cut - data_at)]
    if chunk.compression == 'zstd':
        decoded = zstandard.ZstdDecompressor().decompressobj().decompress(before)
    else:
        decoded = lz4.frame.LZ4FrameDecompressor().decompress(before)
    return sum(end <= len(decoded) for end in _message_ends(_decompressed(chunk)))


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_a_cut_compressed_chunk_keeps_every_complete_message(tmp_path, compression, capsys):
    path, times = foreign_mcap(tmp_path / 'robot', compression)
    ((start, end, _),) = chunks(path)
    kept_before = -1
    for fraction in (0.05, 0.3, 0.55, 0.8, 0.99):
        offset = start + int((end - start) * fraction)
        expected = decodable_messages(path, offset)
        cut = tmp_path / f'cut_{fraction}'
        shutil.copytree(path.parent, cut)
        (cut / path.name).rename(cut / f'{cut.name}_0.mcap')
        with open(cut / f'{cut.name}_0.mcap', 'r+b') as f:
            f.truncate(offset)
        cuts = []
        msgs = list(read_messages(cut, on_truncated=cuts.append))
        assert [m.log_time_ns for m in msgs] == times[:expected], fraction
        assert len(cuts) == 1 and cuts[0].chunk.compression == compression
        assert cuts[0].chunk.messages == expected
        assert cuts[0].chunk.last_log_time_ns == (times[expected - 1] if expected else None)
        assert expected >= kept_before and (fraction < 0.3 or expected > 0)
        kept_before = expected

        assert main_bag(['repair', str(cut)]) == 0
        out = capsys.readouterr().out
        assert f'inside a {compression} chunk' in out
        if expected:
            assert f'kept its first {expected} messages' in out
            assert f'kept {expected} messages, up to ' \
                   f'{(times[expected - 1] - times[0]) / 1e9:.3f} s after the first' in out
        assert sum(len(v) for v in rosbags_read(cut).values()) == expected
    assert kept_before > len(times) // 2  # cut at 99 %: all but the last block or so
