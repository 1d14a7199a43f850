"""Read and write camera bags without ROS: ROS 1 ``.bag`` and ROS 2 (sqlite3 and MCAP).

Everything goes through ``rosbags`` (its typestore (de)serialises the messages; the bag's own
message definitions are used, falling back to the ROS 2 Kilted definitions), never rclpy.

Reading (:class:`BagReader`):

* images: ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``, decoded by
  :mod:`tcsfm_ros.data.images` into ``HxWx3`` uint8 RGB or ``HxW`` uint8/uint16 mono;
* ``sensor_msgs/CameraInfo``: each frame gets the latest CameraInfo whose stamp is at or before
  its own (K, or P when K is zero; distortion model and D are kept in ``camera_info``);
* ground truth: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
  ``TransformStamped``, ``nav_msgs/Odometry``, or a parent -> child chain through
  ``tf2_msgs/TFMessage`` topics (``/tf`` plus ``/tf_static``).

Stamps are the messages' ``header.stamp`` (the bag's receive time only where the header stamp
is zero). Decoding problems raise :class:`BagError` naming the bag, topic and message index,
after every earlier frame was delivered. An MCAP file cut short (rosbags refuses it: its
summary is gone) is read again record by record with the ``mcap`` stream reader; the complete
leading messages are delivered and then a :class:`BagError` says where the bag is truncated.
A sqlite3 file with a damaged page (rosbags refuses it: it counts every message on opening) is
read row by row the same way, up to the damaged page. A corrupt MCAP chunk (bad framing or
compression, a checksum mismatch where the writer stored one) ends reading the same way after
the chunks before it; rosbags writes no chunk checksums, so overwritten pixel bytes inside an
intact chunk are not detectable and are decoded as they are.

Writing (:func:`write_bag`): a rosbag2 folder (MCAP by default, sqlite3 optional, metadata
version 8, message definitions embedded) with ``sensor_msgs/msg/Image``,
``sensor_msgs/msg/CameraInfo``, the ground truth as ``geometry_msgs/msg/PoseStamped`` (default;
``nav_msgs/msg/Odometry`` on request) and ``/clock`` (``rosgraph_msgs/msg/Clock``), every
message stamped (header and bag time) with its frame's or pose's stamp. :class:`BagWriter`
writes any message message by message (builders for Odometry, Path, 32FC1 Image, CameraInfo
and TF; ``/clock`` as the stamps advance).

:meth:`BagReader.frames_with_errors` is :meth:`BagReader.frames` that yields a
:class:`FrameError` for a message it cannot deserialise or decode and goes on with the next.
"""

from bisect import bisect_right
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
import re
import shutil
import sqlite3
import struct
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore, Stores

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.images import COMPRESSED_MSGTYPE, decode_image, IMAGE_MSGTYPE, to_rgb

__all__ = ['BagError', 'BagReader', 'BagWriter', 'CameraFrame', 'CameraInfoData', 'FrameError',
           'PoseSample',
           'decode_image', 'to_rgb', 'write_bag']

CAMERA_INFO_MSGTYPE = 'sensor_msgs/msg/CameraInfo'
TF_MSGTYPE = 'tf2_msgs/msg/TFMessage'
CLOCK_MSGTYPE = 'rosgraph_msgs/msg/Clock'
POSE_STAMPED_MSGTYPE = 'geometry_msgs/msg/PoseStamped'
ODOMETRY_MSGTYPE = 'nav_msgs/msg/Odometry'
IMAGE_MSGTYPES = (IMAGE_MSGTYPE, COMPRESSED_MSGTYPE)
POSE_MSGTYPES = (POSE_STAMPED_MSGTYPE, 'geometry_msgs/msg/PoseWithCovarianceStamped',
                 'geometry_msgs/msg/TransformStamped', ODOMETRY_MSGTYPE)

_MCAP_MAGIC = b'\x89MCAP0\r\n'
# Errors the mcap stream reader raises on a file that ends early or holds garbage.
_STREAM_ERRORS = (McapError, EOFError, struct.error, ValueError, OverflowError, MemoryError,
                  UnicodeDecodeError)


def _newest_typestore():
    """Return the ROS 2 Kilted typestore (or the newest this rosbags has)."""
    store = getattr(Stores, 'ROS2_KILTED', None) or Stores.LATEST
    return get_typestore(store)


class BagError(RuntimeError):
    """A bag that cannot be opened or a message that cannot be decoded.

    The message names the bag path and, where known, the topic and message index (counted
    from 0 per topic); the same are attributes. ``partial`` holds what was read before the
    error where a list is returned instead of yielded (:meth:`BagReader.poses`).
    """

    def __init__(self, path, reason: str, topic: Optional[str] = None,
                 index: Optional[int] = None, partial=None):
        where = str(path)
        if topic is not None:
            where += f': topic {topic!r}'
        if index is not None:
            where += f', message index {index}'
        super().__init__(f'{where}: {reason}')
        self.path = path
        self.topic = topic
        self.index = index
        self.reason = reason
        self.partial = partial


@dataclass
class CameraInfoData:
    """The calibration of a ``sensor_msgs/CameraInfo`` (row-major arrays as numpy)."""

    k: np.ndarray                      # 3x3 camera matrix
    p: np.ndarray                      # 3x4 projection matrix
    d: np.ndarray                      # distortion coefficients (any length)
    distortion_model: str
    width: int
    height: int
    r: np.ndarray = field(default_factory=lambda: np.eye(3))   # 3x3 rectification
    frame_id: str = ''
    stamp_ns: int = 0

    def intrinsics(self, width: Optional[int] = None,
                   height: Optional[int] = None) -> Optional[Intrinsics]:
        """Build pinhole Intrinsics from K, or from P when K is zero; None if neither is usable.

        ``width``/``height`` stand in for a CameraInfo that leaves its size at zero.
        """
        w = self.width or width
        h = self.height or height
        if not w or not h:
            return None
        try:
            return Intrinsics.from_camera_info(self.k.reshape(-1), self.p.reshape(-1), w, h)
        except ValueError:
            return None

    @classmethod
    def from_intrinsics(cls, intrinsics: Intrinsics, frame_id: str = '',
                        stamp_ns: int = 0) -> 'CameraInfoData':
        """Describe an undistorted pinhole camera (plumb_bob, D = 0, R = I, P = [K | 0])."""
        k = np.array([[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy],
                      [0.0, 0.0, 1.0]])
        return cls(k=k, p=np.hstack([k, np.zeros((3, 1))]), d=np.zeros(5),
                   distortion_model='plumb_bob', width=intrinsics.width,
                   height=intrinsics.height, frame_id=frame_id, stamp_ns=stamp_ns)


@dataclass
class CameraFrame:
    """One decoded image.

    ``image`` is ``HxWx3`` uint8 RGB (``encoding == 'rgb8'``) or ``HxW`` uint8 / uint16
    (``'mono8'`` / ``'mono16'``); ``source_encoding`` is what the message carried (``'bgr8'``,
    ``'bayer_rggb8'``, ``'jpeg'`` ...). ``index`` counts the image topic's messages from 0.
    ``intrinsics`` come from the latest CameraInfo at or before ``stamp_ns`` (None if there
    is none yet, or it has neither a usable K nor P).
    """

    index: int
    stamp_ns: int
    image: np.ndarray
    encoding: str
    frame_id: str
    intrinsics: Optional[Intrinsics]
    camera_info: Optional[CameraInfoData] = None
    source_encoding: str = ''


@dataclass
class PoseSample:
    """A pose ``parent_T_child`` (4x4 float64, maps child-frame points into the parent)."""

    stamp_ns: int
    parent_T_child: np.ndarray
    frame_id: str
    child_frame_id: str


# --- small rigid-transform helpers (numpy, quaternions x, y, z, w) ---------------------------

def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Return the unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    m = rot
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def _transform(translation, quat) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _quat_to_matrix(np.asarray(quat, dtype=np.float64))
    out[:3, 3] = translation
    return out


def _inverse(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def _slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def _stamp_ns(stamp) -> int:
    nanosec = getattr(stamp, 'nanosec', None)
    if nanosec is None:
        nanosec = getattr(stamp, 'nsec', 0)
    return int(stamp.sec) * 1_000_000_000 + int(nanosec)


def _header_stamp(msg, bag_time_ns: int) -> int:
    stamp = _stamp_ns(msg.header.stamp)
    return stamp if stamp != 0 else int(bag_time_ns)


def _field(msg, *names):
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(f'message has none of the fields {names}')


def _camera_info_from_msg(msg, bag_time_ns: int) -> CameraInfoData:
    """Convert a ROS 2 (``k``, ``p``, ``d``, ``r``) or ROS 1 (``K``...) CameraInfo."""
    return CameraInfoData(
        k=np.asarray(_field(msg, 'k', 'K'), dtype=np.float64).reshape(3, 3).copy(),
        p=np.asarray(_field(msg, 'p', 'P'), dtype=np.float64).reshape(3, 4).copy(),
        d=np.asarray(_field(msg, 'd', 'D'), dtype=np.float64).reshape(-1).copy(),
        distortion_model=str(msg.distortion_model), width=int(msg.width),
        height=int(msg.height),
        r=np.asarray(_field(msg, 'r', 'R'), dtype=np.float64).reshape(3, 3).copy(),
        frame_id=str(msg.header.frame_id), stamp_ns=_header_stamp(msg, bag_time_ns))


def _pose_matrix(pose) -> np.ndarray:
    """Convert a geometry_msgs Pose or Transform to a 4x4 matrix."""
    if hasattr(pose, 'position'):
        t, q = pose.position, pose.orientation
    else:
        t, q = pose.translation, pose.rotation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    norm = np.linalg.norm(quat)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'quaternion {quat.tolist()} is not a rotation')
    return _transform([t.x, t.y, t.z], quat)


def _strip(frame: str) -> str:
    return frame[1:] if frame.startswith('/') else frame


def _natural_key(path: Path):
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', path.name)]


# --- message sources --------------------------------------------------------------------------

class _RosbagsSource:
    """All messages of a bag through ``rosbags.highlevel.AnyReader``."""

    truncation = None

    def __init__(self, path: Path):
        self._reader = AnyReader([path], default_typestore=_newest_typestore())
        self._reader.open()
        self.topics = [(c.topic, c.msgtype) for c in self._reader.connections]

    def messages(self, topics: Sequence[str]) -> Iterator[Tuple[str, str, int, bytes]]:
        connections = [c for c in self._reader.connections if c.topic in topics]
        if not connections:
            return
        for connection, bag_time, raw in self._reader.messages(connections=connections):
            yield connection.topic, connection.msgtype, bag_time, raw

    def deserialize(self, raw, msgtype: str):
        return self._reader.deserialize(raw, msgtype)

    def close(self):
        self._reader.close()


class _McapStreamSource:
    """Record-by-record reading of MCAP files whose end (summary, footer) is missing.

    The files are scanned once on construction: schemas, channels, the number of complete
    messages, and where (and why) the data stops. ``messages`` re-reads them the same way.
    """

    def __init__(self, files: Sequence[Path]):
        self.files = list(files)
        self._channels: Dict[Tuple[int, int], Tuple[str, str]] = {}
        self.message_count = 0
        self.truncation: Optional[str] = None
        self.valid = False
        self._last_file = len(self.files) - 1
        schemas: Dict[Tuple[int, int], Schema] = {}
        for number, path in enumerate(self.files):
            with open(path, 'rb') as handle:
                if handle.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
                    self.truncation = f'{path.name} is not an MCAP file (no magic bytes)'
                    self._last_file = number - 1
                    break
                handle.seek(0)
                self.valid = True
                try:
                    for record in StreamReader(handle, record_size_limit=2 ** 31).records:
                        if isinstance(record, Schema):
                            schemas[(number, record.id)] = record
                        elif isinstance(record, Channel):
                            schema = schemas.get((number, record.schema_id))
                            msgtype = schema.name if schema is not None else ''
                            if record.message_encoding == 'cdr' and msgtype:
                                self._channels[(number, record.id)] = (record.topic, msgtype)
                        elif isinstance(record, Message):
                            self.message_count += 1
                except _STREAM_ERRORS as err:
                    reason = f'{type(err).__name__}: {err}' if str(err) else type(err).__name__
                    self.truncation = (f'{path.name} ends or breaks at byte {handle.tell()} '
                                       f'({reason})')
                    self._last_file = number
                    break
        self.topics = sorted(set(self._channels.values()))
        self.typestore = self._build_typestore(schemas)

    def _build_typestore(self, schemas):
        definitions = {schema.name: (schema.encoding,
                                     schema.data.decode('utf-8', errors='replace'))
                       for schema in schemas.values()}
        return _typestore(definitions, [msgtype for _, msgtype in self.topics])

    def messages(self, topics: Sequence[str]) -> Iterator[Tuple[str, str, int, bytes]]:
        for number, path in enumerate(self.files[:self._last_file + 1]):
            with open(path, 'rb') as handle:
                try:
                    for record in StreamReader(handle, record_size_limit=2 ** 31).records:
                        if isinstance(record, Message):
                            channel = self._channels.get((number, record.channel_id))
                            if channel is not None and channel[0] in topics:
                                yield channel[0], channel[1], record.log_time, record.data
                except _STREAM_ERRORS:
                    return

    def deserialize(self, raw, msgtype: str):
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self):
        pass


class _Sqlite3StreamSource:
    """Row-by-row reading of rosbag2 sqlite3 files that SQLite reports as damaged.

    rosbags counts every message when it opens a ``.db3``, so one damaged page makes the whole
    bag unreadable. This reads the ``topics`` table, then the messages in the order they were
    written (rowid) up to the first damaged page: the leading messages are delivered and
    ``truncation`` says where and why reading stopped. The files are scanned once on
    construction; ``messages`` re-reads them the same way.
    """

    _QUERY = 'SELECT topic_id, timestamp, data FROM messages ORDER BY id'

    def __init__(self, files: Sequence[Path]):
        self.files = list(files)
        self._topics: Dict[Tuple[int, int], Tuple[str, str]] = {}
        self.message_count = 0
        self.truncation: Optional[str] = None
        self.valid = False
        self._last_file = len(self.files) - 1
        definitions = {}
        for number, path in enumerate(self.files):
            try:
                with closing(self._connect(path)) as db:
                    for topic_id, name, msgtype, serialization in db.execute(
                            'SELECT id, name, type, serialization_format FROM topics'):
                        if serialization == 'cdr':
                            self._topics[(number, topic_id)] = (name, msgtype)
                    self.valid = True
                    tables = {row[0] for row in db.execute(
                        "SELECT name FROM sqlite_master WHERE type = 'table'")}
                    if 'message_definitions' in tables:
                        for name, encoding, text in db.execute(
                                'SELECT topic_type, encoding, encoded_message_definition '
                                'FROM message_definitions'):
                            definitions[name] = (encoding, text)
                    for _ in db.execute(self._QUERY):
                        self.message_count += 1
            except sqlite3.DatabaseError as err:
                self.truncation = (f'{path.name} is damaged after message {self.message_count} '
                                   f'({type(err).__name__}: {err})')
                self._last_file = number
                break
        self.topics = sorted(set(self._topics.values()))
        self.typestore = _typestore(definitions, [m for _, m in self.topics])

    @staticmethod
    def _connect(path: Path):
        return sqlite3.connect(f'file:{path}?mode=ro&immutable=1', uri=True)

    def messages(self, topics: Sequence[str]) -> Iterator[Tuple[str, str, int, bytes]]:
        for number, path in enumerate(self.files[:self._last_file + 1]):
            try:
                with closing(self._connect(path)) as db:
                    for topic_id, stamp, data in db.execute(self._QUERY):
                        topic = self._topics.get((number, topic_id))
                        if topic is not None and topic[0] in topics:
                            yield topic[0], topic[1], int(stamp), bytes(data)
            except sqlite3.DatabaseError:
                return

    def deserialize(self, raw, msgtype: str):
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self):
        pass


def _typestore(definitions: Dict[str, Tuple[str, str]], msgtypes: Sequence[str]):
    """Build a typestore from ``{msgtype: (encoding, text)}`` message definitions.

    ``ros2msg`` and ``ros2idl`` definitions are used; the newest ROS 2 definitions fill in any
    message type the bag does not define.
    """
    typs = {}
    for name, (encoding, text) in definitions.items():
        if encoding == 'ros2msg':
            typs.update(get_types_from_msg(text, name))
        elif encoding == 'ros2idl':
            separator = '=' * 80 + '\n'
            parts = text.split(separator)[1:] if text.startswith(separator + 'IDL: ') \
                else ['IDL: \n' + text]
            for part in parts:
                typs.update(get_types_from_idl(part.split('\n', 1)[1]))
    if any(msgtype not in typs for msgtype in msgtypes):
        typs = {**_newest_typestore().fielddefs, **typs}
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    return store


def _storage_files(path: Path, suffix: str) -> List[Path]:
    if path.is_file():
        return [path] if path.suffix == suffix else []
    return sorted(path.glob('*' + suffix), key=_natural_key)


def _open_source(path: Path):
    """Open ``path`` with rosbags, or recover a truncated MCAP; raise BagError otherwise."""
    if not path.exists():
        raise BagError(path, 'no such bag file or rosbag2 folder')
    target = path
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        # A folder without metadata: open its single storage file directly.
        files = _storage_files(path, '.mcap') + _storage_files(path, '.db3')
        bags = sorted(path.glob('*.bag'))
        if len(files) == 1 and not bags:
            target = files[0]
        elif len(bags) == 1 and not files:
            target = bags[0]
        else:
            raise BagError(path, 'folder has no metadata.yaml and not exactly one .mcap, .db3 '
                           f'or .bag file: {sorted(p.name for p in files + bags)}')
    try:
        return _RosbagsSource(target)
    except Exception as err:  # noqa: B902 - rosbags raises many error types for a bad file
        first_error = f'{type(err).__name__}: {err}'
    mcap_files = _storage_files(target, '.mcap')
    if mcap_files:
        source = _McapStreamSource(mcap_files)
        if source.valid and source.truncation is not None and source.topics:
            return source
    sqlite_files = _storage_files(target, '.db3')
    if sqlite_files:
        source = _Sqlite3StreamSource(sqlite_files)
        if source.valid and source.truncation is not None and source.topics:
            return source
    raise BagError(path, f'cannot read bag ({first_error})')


# --- reading ----------------------------------------------------------------------------------

class BagReader:
    """Read camera frames and poses from a ROS 1 or ROS 2 bag; a context manager.

    Args:
        path: a ROS 1 ``.bag`` file, a rosbag2 folder (with ``metadata.yaml``) or a bare
            ``.mcap`` / ``.db3`` file.

    Raises:
        BagError: missing or unreadable bag (naming the path).

    """

    def __init__(self, path):
        self.path = Path(path)
        self._source = _open_source(self.path)

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._source is not None:
            self._source.close()
            self._source = None

    @property
    def truncated(self) -> bool:
        """Whether the bag was cut short (only its leading messages can be read)."""
        return self._open().truncation is not None

    def _open(self):
        if self._source is None:
            raise BagError(self.path, 'bag reader is closed')
        return self._source

    def topics(self) -> Dict[str, str]:
        """Return topic name -> message type (``'sensor_msgs/msg/Image'``...)."""
        return dict(self._open().topics)

    def _topics_of(self, msgtypes) -> List[str]:
        return sorted(t for t, m in self._open().topics if m in msgtypes)

    def _messages(self, topic: str, raise_on_truncation: bool = True,
                  raise_on_storage_error: bool = True):
        """Yield ``(index, msgtype, bag_time_ns, msg)`` for one topic, in bag order.

        A storage error (a corrupt chunk or page) raises :class:`BagError`, or just ends the
        messages without ``raise_on_storage_error``.
        """
        source = self._open()
        index = 0
        stream = source.messages([topic])
        while True:
            try:
                item = next(stream)
            except StopIteration:
                break
            except Exception as err:  # noqa: B902 - storage errors of any kind
                if not raise_on_storage_error:
                    return
                raise BagError(self.path, f'bag unreadable after the previous message '
                               f'({type(err).__name__}: {err})', topic, index) from err
            _, msgtype, bag_time, raw = item
            try:
                msg = source.deserialize(raw, msgtype)
            except Exception as err:  # noqa: B902 - serde errors of any kind
                raise BagError(self.path, f'cannot deserialise {msgtype} ({err})', topic,
                               index) from err
            yield index, msgtype, bag_time, msg
            index += 1
        if raise_on_truncation and source.truncation is not None:
            raise BagError(self.path, f'the bag is truncated or damaged after message '
                           f'{source.message_count} ({source.truncation}); the {index} '
                           'earlier messages of this topic were delivered', topic, index)

    def _require_topic(self, topic: str, msgtypes) -> str:
        topics = self.topics()
        if topic not in topics:
            raise BagError(self.path, f'no topic {topic!r}; topics of type '
                           f'{"/".join(msgtypes)}: {self._topics_of(msgtypes)}')
        if topics[topic] not in msgtypes:
            raise BagError(self.path, f'topic {topic!r} is {topics[topic]}, not one of '
                           f'{list(msgtypes)}')
        return topic

    def _pick_image_topic(self, image_topic: Optional[str]) -> str:
        if image_topic is not None:
            return self._require_topic(image_topic, IMAGE_MSGTYPES)
        candidates = self._topics_of(IMAGE_MSGTYPES)
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            raise BagError(self.path, f'no Image or CompressedImage topic (topics: '
                           f'{self.topics()})')
        raise BagError(self.path, f'several image topics, pass image_topic= one of {candidates}')

    def _pick_info_topic(self, image_topic: str, info_topic: Optional[str]) -> Optional[str]:
        if info_topic is not None:
            return self._require_topic(info_topic, (CAMERA_INFO_MSGTYPE,))
        candidates = self._topics_of((CAMERA_INFO_MSGTYPE,))
        base = image_topic[:-len('/compressed')] if image_topic.endswith('/compressed') \
            else image_topic
        sibling = base.rsplit('/', 1)[0] + '/camera_info'
        if sibling in candidates:
            return sibling
        if len(candidates) <= 1:
            return candidates[0] if candidates else None
        raise BagError(self.path, f'several CameraInfo topics and none next to {image_topic!r}; '
                       f'pass info_topic= one of {candidates}')

    def camera_infos(self, topic: str) -> List[CameraInfoData]:
        """Return every CameraInfo of ``topic`` that was recorded, in bag order."""
        return self._camera_infos(topic, complete=True)

    def _camera_infos(self, topic: str, complete: bool) -> List[CameraInfoData]:
        """Return the CameraInfos of ``topic``; without ``complete``, those before a break.

        The image iterators read the CameraInfos first: where the bag breaks (a corrupt chunk
        or page) they keep those before the break, so that the frames before it are still
        delivered and the image stream reports the break itself.
        """
        self._require_topic(topic, (CAMERA_INFO_MSGTYPE,))
        infos = []
        for index, _, bag_time, msg in self._messages(topic, raise_on_truncation=False,
                                                      raise_on_storage_error=complete):
            try:
                infos.append(_camera_info_from_msg(msg, bag_time))
            except (AttributeError, ValueError) as err:
                raise BagError(self.path, f'malformed CameraInfo ({err})', topic, index) from err
        return infos

    def frames(self, image_topic: Optional[str] = None,
               info_topic: Optional[str] = None) -> Iterator[CameraFrame]:
        """Iterate over the decoded images of one topic, in bag order.

        Args:
            image_topic: an Image or CompressedImage topic; None picks the bag's only one.
            info_topic: its CameraInfo topic; None picks the sibling ``.../camera_info`` or
                the bag's only CameraInfo topic (none: frames carry no intrinsics).

        Returns:
            An iterator of :class:`CameraFrame`. Topic choice is checked now; a message that
            cannot be decoded raises :class:`BagError` (topic, index) when reached, after
            all earlier frames, and so does the end of a truncated bag.

        """
        image_topic = self._pick_image_topic(image_topic)
        info_topic = self._pick_info_topic(image_topic, info_topic)
        infos = self._camera_infos(info_topic, complete=False) if info_topic else []
        # Latest CameraInfo at or before a stamp: stable sort keeps bag order among equals.
        infos = sorted(infos, key=lambda info: info.stamp_ns)
        return self._frames(image_topic, infos)

    def _frames(self, topic: str, infos: List[CameraInfoData]) -> Iterator[CameraFrame]:
        info_stamps = [info.stamp_ns for info in infos]
        for index, msgtype, bag_time, msg in self._messages(topic):
            try:
                image, kind = decode_image(msgtype, msg)
                stamp = _header_stamp(msg, bag_time)
                source_encoding = msg.encoding if msgtype == IMAGE_MSGTYPE else msg.format
            except (AttributeError, ValueError) as err:
                raise BagError(self.path, str(err), topic, index) from err
            position = bisect_right(info_stamps, stamp)
            info = infos[position - 1] if position else None
            intrinsics = info.intrinsics(image.shape[1], image.shape[0]) if info else None
            yield CameraFrame(index=index, stamp_ns=stamp, image=image, encoding=kind,
                              frame_id=str(msg.header.frame_id), intrinsics=intrinsics,
                              camera_info=info, source_encoding=str(source_encoding))

    def frames_with_errors(self, image_topic: Optional[str] = None,
                           info_topic: Optional[str] = None) -> Iterator:
        """Iterate over one image topic like :meth:`frames`, yielding errors instead of raising.

        Each image message gives either a :class:`CameraFrame` or a :class:`FrameError` (it
        cannot be deserialised or decoded); reading goes on with the next message. A storage
        error or the end of a truncated bag gives a last, ``fatal`` :class:`FrameError`. Topic
        choice and the CameraInfo topic are checked now (``BagError``), as in :meth:`frames`.
        """
        image_topic = self._pick_image_topic(image_topic)
        info_topic = self._pick_info_topic(image_topic, info_topic)
        infos = self._camera_infos(info_topic, complete=False) if info_topic else []
        infos = sorted(infos, key=lambda info: info.stamp_ns)
        return _iterate_with_errors(self, image_topic, infos)

    def message_count(self, topic: str) -> Optional[int]:
        """Return how many messages ``topic`` has according to the bag's index (None: unknown)."""
        reader = getattr(self._open(), '_reader', None)
        if reader is None:
            return None
        counts = [c.msgcount for c in reader.connections if c.topic == topic]
        return int(sum(counts)) if counts else 0

    def poses(self, topic: Optional[str] = None, parent: Optional[str] = None,
              child: Optional[str] = None) -> List[PoseSample]:
        """Read a trajectory.

        Args:
            topic: a PoseStamped / PoseWithCovarianceStamped / TransformStamped / Odometry
                topic, or a TFMessage topic. None: with ``parent`` and ``child`` the TF
                topics, otherwise the bag's only pose topic.
            parent: TF chain parent frame (TF only).
            child: TF chain child frame (TF only).

        Returns:
            Samples in bag order. PoseStamped and PoseWithCovarianceStamped carry no child
            frame (``child_frame_id == ''``). A TF chain ``parent -> ... -> child`` (through
            their common ancestor; ``/tf_static`` edges are constant) is sampled at the
            stamps of its dynamic edge nearest the child; the other dynamic edges are
            interpolated (linear / slerp) and stamps outside their time span are dropped,
            as tf2 refuses to extrapolate. An all-static chain gives one sample stamped 0.

        Raises:
            BagError: unknown or ambiguous topic, no chain, malformed message, or a
                truncated bag (``partial`` holds the samples read before the end).

        """
        tf_topics = self._topics_of((TF_MSGTYPE,))
        if topic is None and parent is None and child is None:
            candidates = self._topics_of(POSE_MSGTYPES)
            if len(candidates) != 1:
                hint = (f'several pose topics, pass topic= one of {candidates}' if candidates
                        else 'no pose topic')
                if tf_topics:
                    hint += f' (or parent= and child= for a chain through {tf_topics})'
                raise BagError(self.path, hint)
            topic = candidates[0]
        if topic is not None and self.topics().get(topic) != TF_MSGTYPE:
            self._require_topic(topic, POSE_MSGTYPES)
            if parent is not None or child is not None:
                raise BagError(self.path, 'parent/child select a TF chain; they do not apply '
                               f'to the {self.topics()[topic]} topic {topic!r}', topic)
            return self._pose_topic(topic)
        if parent is None or child is None:
            raise BagError(self.path, 'a TF trajectory needs both parent= and child= frames',
                           topic)
        if topic is None:
            if not tf_topics:
                raise BagError(self.path, f'no TFMessage topic (topics: {self.topics()})')
            chain_topics = tf_topics
        else:
            chain_topics = sorted({topic} | {t for t in tf_topics if t.endswith('tf_static')})
        return self._tf_chain(chain_topics, _strip(parent), _strip(child))

    def _pose_topic(self, topic: str) -> List[PoseSample]:
        samples: List[PoseSample] = []
        try:
            for index, msgtype, bag_time, msg in self._messages(topic):
                try:
                    if msgtype == 'geometry_msgs/msg/TransformStamped':
                        matrix = _pose_matrix(msg.transform)
                    elif msgtype == POSE_STAMPED_MSGTYPE:
                        matrix = _pose_matrix(msg.pose)
                    else:
                        matrix = _pose_matrix(msg.pose.pose)
                except (AttributeError, ValueError) as err:
                    raise BagError(self.path, f'malformed {msgtype} ({err})', topic,
                                   index) from err
                samples.append(PoseSample(
                    stamp_ns=_header_stamp(msg, bag_time), parent_T_child=matrix,
                    frame_id=str(msg.header.frame_id),
                    child_frame_id=str(getattr(msg, 'child_frame_id', ''))))
        except BagError as err:
            err.partial = samples
            raise
        return samples

    def _tf_chain(self, topics: List[str], parent: str, child: str) -> List[PoseSample]:
        # (parent, child) -> {stamp: (translation, quaternion)}; static edges keep one value.
        dynamic: Dict[Tuple[str, str], Dict[int, Tuple[np.ndarray, np.ndarray]]] = {}
        static: Dict[Tuple[str, str], np.ndarray] = {}
        error = None
        for topic in topics:
            is_static = topic.endswith('tf_static')
            try:
                for index, _, bag_time, msg in self._messages(topic):
                    for transform in msg.transforms:
                        edge = (_strip(str(transform.header.frame_id)),
                                _strip(str(transform.child_frame_id)))
                        try:
                            matrix = _pose_matrix(transform.transform)
                        except (AttributeError, ValueError) as err:
                            raise BagError(self.path, f'malformed transform {edge} ({err})',
                                           topic, index) from err
                        if is_static:
                            static[edge] = matrix
                        else:
                            stamp = _header_stamp(transform, bag_time)
                            dynamic.setdefault(edge, {})[stamp] = matrix
            except BagError as err:
                if err.reason.startswith('the bag is truncated'):
                    error = err
                else:
                    raise
        parent_of = {c: p for (p, c) in list(static) + list(dynamic)}
        frames = sorted(set(parent_of) | set(parent_of.values()))
        for frame in (parent, child):
            if frame not in frames:
                raise BagError(self.path, f'frame {frame!r} is not in the TF tree of {topics} '
                               f'(frames: {frames})')

        def ancestors(frame):
            chain = [frame]
            while chain[-1] in parent_of and parent_of[chain[-1]] not in chain:
                chain.append(parent_of[chain[-1]])
            return chain

        up_child, up_parent = ancestors(child), ancestors(parent)
        common = next((f for f in up_child if f in up_parent), None)
        if common is None:
            raise BagError(self.path, f'no TF chain between {parent!r} and {child!r} '
                           f'(their roots are {up_parent[-1]!r} and {up_child[-1]!r})')
        # Edges from the common ancestor down to each end, as (parent, child) pairs.
        child_edges = [(parent_of[f], f) for f in up_child[:up_child.index(common)]][::-1]
        parent_edges = [(parent_of[f], f) for f in up_parent[:up_parent.index(common)]][::-1]
        tables = {}
        for edge in child_edges + parent_edges:
            if edge in dynamic:
                stamps = np.array(sorted(dynamic[edge]), dtype=np.int64)
                matrices = [dynamic[edge][int(s)] for s in stamps]
                quats = np.array([_matrix_to_quat(m[:3, :3]) for m in matrices])
                trans = np.array([m[:3, 3] for m in matrices])
                tables[edge] = (stamps, quats, trans)
        driving = next((e for e in child_edges[::-1] + parent_edges[::-1] if e in tables), None)

        def at(edge, stamp):
            if edge not in tables:
                return static[edge]
            stamps, quats, trans = tables[edge]
            i = int(np.searchsorted(stamps, stamp))
            if i < len(stamps) and stamps[i] == stamp:
                return _transform(trans[i], quats[i])
            if i == 0 or i == len(stamps):
                return None
            alpha = (stamp - stamps[i - 1]) / float(stamps[i] - stamps[i - 1])
            return _transform(trans[i - 1] + alpha * (trans[i] - trans[i - 1]),
                              _slerp(quats[i - 1], quats[i], alpha))

        samples = []
        sample_stamps = tables[driving][0] if driving is not None else [0]
        for stamp in sample_stamps:
            common_T = {}
            for side, edges in (('child', child_edges), ('parent', parent_edges)):
                total = np.eye(4)
                for edge in edges:
                    step = at(edge, int(stamp))
                    if step is None:
                        total = None
                        break
                    total = total @ step
                common_T[side] = total
            if common_T['child'] is None or common_T['parent'] is None:
                continue
            samples.append(PoseSample(int(stamp), _inverse(common_T['parent']) @ common_T['child'],
                                      parent, child))
        if error is not None:
            error.partial = samples
            raise error
        return samples


# --- writing ----------------------------------------------------------------------------------

_WRITE_ENCODINGS = {  # encoding -> (dtype, channels, bytes per pixel)
    'mono8': (np.uint8, 1, 1), 'mono16': (np.uint16, 1, 2), 'rgb8': (np.uint8, 3, 3),
    'bgr8': (np.uint8, 3, 3), 'rgba8': (np.uint8, 4, 4), 'bgra8': (np.uint8, 4, 4),
}


def _image_fields(frame: CameraFrame) -> Tuple[str, int, int, int, np.ndarray]:
    """Return ``(encoding, height, width, step, data)`` for an Image message of a frame."""
    image = np.asarray(frame.image)
    encoding = frame.encoding
    if not encoding:
        encoding = {(2, 'uint8'): 'mono8', (2, 'uint16'): 'mono16',
                    (3, 'uint8'): 'rgb8'}.get((image.ndim, image.dtype.name), '')
    if encoding not in _WRITE_ENCODINGS:
        raise ValueError(f'frame {frame.index}: cannot write encoding {encoding!r} '
                         f'({image.dtype} {image.shape}); write one of {list(_WRITE_ENCODINGS)}')
    dtype, channels, bpp = _WRITE_ENCODINGS[encoding]
    if channels == 1:
        shape_ok = image.ndim == 2
    else:
        shape_ok = image.ndim == 3 and image.shape[2] == channels
    if image.dtype != dtype or not shape_ok or image.size == 0:
        raise ValueError(f'frame {frame.index}: a {encoding} image must be a non-empty '
                         f'{np.dtype(dtype).name} array with {channels} channel(s), got '
                         f'{image.dtype} {image.shape}')
    height, width = image.shape[:2]
    data = np.ascontiguousarray(image.astype('<u2') if dtype == np.uint16 else image)
    return encoding, height, width, width * bpp, data.reshape(-1).view(np.uint8)


def _frame_camera_info(frame: CameraFrame) -> CameraInfoData:
    height, width = np.asarray(frame.image).shape[:2]
    info = frame.camera_info
    if info is not None and (frame.intrinsics is None or info.intrinsics() == frame.intrinsics):
        chosen = info
    elif frame.intrinsics is not None:
        if info is not None and np.any(np.asarray(info.d) != 0):
            raise ValueError(f'frame {frame.index}: intrinsics differ from its distorted '
                             'camera_info; drop one of them')
        chosen = CameraInfoData.from_intrinsics(frame.intrinsics)
    else:
        raise ValueError(f'frame {frame.index} has no intrinsics (nor camera_info); a bag '
                         'needs them for its CameraInfo')
    if (chosen.width, chosen.height) != (width, height):
        raise ValueError(f'frame {frame.index}: calibration is for {chosen.width}x'
                         f'{chosen.height} but the image is {width}x{height}')
    return chosen


def write_bag(path, frames: Iterable[CameraFrame], poses: Iterable[PoseSample] = (), *,
              image_topic: str = '/camera/image_raw', info_topic: str = '/camera/camera_info',
              gt_topic: str = '/ground_truth/pose', frame_id: str = 'camera_optical_frame',
              storage: str = 'mcap', clock: bool = True,
              gt_msgtype: str = POSE_STAMPED_MSGTYPE) -> int:
    """Write frames (+ ground truth) to a new rosbag2 folder.

    Args:
        path: the bag folder to create (must not exist); MCAP writes ``<path>/<name>.mcap``.
        frames: frames in non-decreasing stamp order, each with ``intrinsics`` or
            ``camera_info`` (written as CameraInfo: the frame's ``camera_info`` verbatim when
            it agrees with ``intrinsics``, else plumb_bob with D = 0, R = I, P = [K | 0]).
            Images are written raw in their ``encoding`` (``mono8``, ``mono16`` little
            endian, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``) with ``step = width * bpp``.
            Each frame's CameraInfo is written just before its image (same stamp).
        poses: ground truth; written in stamp order, interleaved with the frames.
        image_topic: Image topic.
        info_topic: CameraInfo topic.
        gt_topic: ground-truth topic (only created when there are poses).
        frame_id: header frame of Image and CameraInfo for frames whose ``frame_id`` is
            empty.
        storage: ``'mcap'`` or ``'sqlite3'``.
        clock: also write ``/clock`` (rosgraph_msgs/msg/Clock) once per distinct stamp,
            before the messages of that stamp.
        gt_msgtype: ``'geometry_msgs/msg/PoseStamped'`` (header frame = ``frame_id`` of the
            sample; the child frame is not stored) or ``'nav_msgs/msg/Odometry'`` (keeps
            ``child_frame_id``; twist and covariances are left zero: not known).

    Returns:
        The number of frames written.

    Raises:
        FileExistsError: ``path`` exists.
        ValueError: bad arguments or a frame/pose that cannot be written (naming it); the
            partial output folder is removed.

    """
    path = Path(path)
    plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise ValueError(f'storage must be one of {sorted(plugins)}, got {storage!r}')
    if gt_msgtype not in (POSE_STAMPED_MSGTYPE, ODOMETRY_MSGTYPE):
        raise ValueError(f'gt_msgtype must be {POSE_STAMPED_MSGTYPE} or {ODOMETRY_MSGTYPE}, '
                         f'got {gt_msgtype!r}')
    if path.exists():
        raise FileExistsError(f'{path} exists; write_bag creates a new bag folder')
    poses = sorted(poses, key=lambda pose: int(pose.stamp_ns))
    store = _newest_typestore()
    try:
        with Writer(path, version=8, storage_plugin=plugins[storage]) as writer:
            count = _write(writer, store, frames, poses, image_topic, info_topic, gt_topic,
                           frame_id, clock, gt_msgtype)
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    return count


def _write(writer, store, frames, poses, image_topic, info_topic, gt_topic, frame_id, clock,
           gt_msgtype) -> int:
    types = store.types
    time_type, header_type = types['builtin_interfaces/msg/Time'], types['std_msgs/msg/Header']
    connections = {}

    def connection(topic, msgtype):
        if topic not in connections:
            connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
        return connections[topic]

    state = {'clock': None}

    def put(topic, msgtype, msg, stamp):
        if clock and (state['clock'] is None or stamp > state['clock']):
            clock_msg = types[CLOCK_MSGTYPE](clock=_time(time_type, stamp))
            writer.write(connection('/clock', CLOCK_MSGTYPE), stamp,
                         store.serialize_cdr(clock_msg, CLOCK_MSGTYPE))
            state['clock'] = stamp
        writer.write(connection(topic, msgtype), stamp, store.serialize_cdr(msg, msgtype))

    def header(stamp, frame):
        return header_type(stamp=_time(time_type, stamp), frame_id=frame)

    pose_index = 0
    last_stamp = None
    count = 0
    for frame in frames:
        stamp = int(frame.stamp_ns)
        if stamp < 0 or (last_stamp is not None and stamp < last_stamp):
            raise ValueError(f'frame {frame.index}: stamp {stamp} ns is negative or earlier '
                             f'than the previous frame ({last_stamp} ns)')
        last_stamp = stamp
        encoding, height, width, step, data = _image_fields(frame)
        info = _frame_camera_info(frame)
        while pose_index < len(poses) and int(poses[pose_index].stamp_ns) <= stamp:
            put(gt_topic, gt_msgtype, _pose_msg(types, header, poses[pose_index], gt_msgtype),
                int(poses[pose_index].stamp_ns))
            pose_index += 1
        frame_name = frame.frame_id or frame_id
        roi = types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                        width=0, do_rectify=False)
        info_msg = types[CAMERA_INFO_MSGTYPE](
            header=header(stamp, frame_name), height=info.height, width=info.width,
            distortion_model=info.distortion_model,
            d=np.asarray(info.d, dtype=np.float64).reshape(-1),
            k=np.asarray(info.k, dtype=np.float64).reshape(9),
            r=np.asarray(info.r, dtype=np.float64).reshape(9),
            p=np.asarray(info.p, dtype=np.float64).reshape(12), binning_x=0, binning_y=0,
            roi=roi)
        # CameraInfo before its image: a live subscriber (tcsfm play into vo_node) then has
        # the camera model when the first image arrives.
        put(info_topic, CAMERA_INFO_MSGTYPE, info_msg, stamp)
        image_msg = types[IMAGE_MSGTYPE](
            header=header(stamp, frame_name), height=height, width=width, encoding=encoding,
            is_bigendian=0, step=step, data=data)
        put(image_topic, IMAGE_MSGTYPE, image_msg, stamp)
        count += 1
    for pose in poses[pose_index:]:
        put(gt_topic, gt_msgtype, _pose_msg(types, header, pose, gt_msgtype),
            int(pose.stamp_ns))
    return count


def _time(time_type, stamp_ns: int):
    return time_type(sec=int(stamp_ns) // 1_000_000_000, nanosec=int(stamp_ns) % 1_000_000_000)


def _pose_msg(types, header, pose: PoseSample, gt_msgtype: str):
    matrix = np.asarray(pose.parent_T_child, dtype=np.float64)
    rot = matrix[:3, :3] if matrix.shape == (4, 4) else None
    if rot is None or not np.all(np.isfinite(matrix)) or \
            not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise ValueError(f'pose at {pose.stamp_ns} ns is not a finite 4x4 rigid transform')
    q = _matrix_to_quat(rot)
    geometry = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=matrix[0, 3], y=matrix[1, 3],
                                                  z=matrix[2, 3]),
        orientation=types['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))
    stamp = int(pose.stamp_ns)
    if gt_msgtype == POSE_STAMPED_MSGTYPE:
        return types[POSE_STAMPED_MSGTYPE](header=header(stamp, pose.frame_id), pose=geometry)
    vector = types['geometry_msgs/msg/Vector3']
    twist = types['geometry_msgs/msg/Twist'](linear=vector(x=0.0, y=0.0, z=0.0),
                                             angular=vector(x=0.0, y=0.0, z=0.0))
    return types[ODOMETRY_MSGTYPE](
        header=header(stamp, pose.frame_id), child_frame_id=pose.child_frame_id,
        pose=types['geometry_msgs/msg/PoseWithCovariance'](pose=geometry,
                                                           covariance=np.zeros(36)),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                             covariance=np.zeros(36)))


# --- reading with per-message errors, message counts -----------------------------------------

@dataclass
class FrameError:
    """An image message that did not give a frame (see :meth:`BagReader.frames_with_errors`).

    ``stamp_ns`` is the header stamp where the message could be deserialised, else the bag's
    receive time; ``fatal`` says that nothing after it can be read (storage error, truncation).
    """

    index: int
    stamp_ns: int
    topic: str
    reason: str
    fatal: bool = False


def _iterate_with_errors(reader, topic: str, infos: List[CameraInfoData]) -> Iterator:
    source = reader._open()
    info_stamps = [info.stamp_ns for info in infos]
    stream = source.messages([topic])
    index, bag_time = 0, 0
    while True:
        try:
            item = next(stream)
        except StopIteration:
            break
        except Exception as err:  # noqa: B902 - storage errors of any kind
            yield FrameError(index, int(bag_time), topic, f'bag unreadable after the previous '
                             f'message ({type(err).__name__}: {err})', fatal=True)
            return
        _, msgtype, bag_time, raw = item
        try:
            msg = source.deserialize(raw, msgtype)
        except Exception as err:  # noqa: B902 - serde errors of any kind
            yield FrameError(index, int(bag_time), topic,
                             f'cannot deserialise {msgtype} ({type(err).__name__}: {err})')
            index += 1
            continue
        try:
            stamp = _header_stamp(msg, bag_time)
        except (AttributeError, TypeError, ValueError) as err:
            stamp = int(bag_time)
            yield FrameError(index, stamp, topic, f'malformed {msgtype} ({err})')
            index += 1
            continue
        try:
            image, kind = decode_image(msgtype, msg)
            source_encoding = msg.encoding if msgtype == IMAGE_MSGTYPE else msg.format
        except (AttributeError, ValueError) as err:
            yield FrameError(index, stamp, topic, str(err))
            index += 1
            continue
        position = bisect_right(info_stamps, stamp)
        info = infos[position - 1] if position else None
        intrinsics = info.intrinsics(image.shape[1], image.shape[0]) if info else None
        yield CameraFrame(index=index, stamp_ns=stamp, image=image, encoding=kind,
                          frame_id=str(msg.header.frame_id), intrinsics=intrinsics,
                          camera_info=info, source_encoding=str(source_encoding))
        index += 1
    if source.truncation is not None:
        yield FrameError(index, int(bag_time), topic, f'the bag is truncated or damaged after '
                         f'message {source.message_count} ({source.truncation})', fatal=True)


# --- writing arbitrary messages ---------------------------------------------------------------

DEPTH_ENCODING = '32FC1'
PATH_MSGTYPE = 'nav_msgs/msg/Path'


class BagWriter:
    """Write a new rosbag2 folder message by message through the rosbags typestore.

    Builders for the messages the VO node publishes (Odometry, Path, 32FC1 depth Image,
    CameraInfo, TF) plus :meth:`write` for any message object built from :attr:`types`.
    Every message is written with its stamp as bag time; with ``clock`` a
    ``rosgraph_msgs/msg/Clock`` is written on ``/clock`` whenever the stamp advances. A context
    manager; the folder must not exist, and it is removed if writing fails inside ``with``.

    Args:
        path: the bag folder to create.
        storage: ``'mcap'`` (default) or ``'sqlite3'``.
        clock: also write ``/clock``.

    """

    def __init__(self, path, storage: str = 'mcap', clock: bool = True):
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f'storage must be one of {sorted(plugins)}, got {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists; BagWriter creates a new bag folder')
        self.store = _newest_typestore()
        self.types = self.store.types
        self._writer = Writer(self.path, version=8, storage_plugin=plugins[storage])
        self._writer.open()
        self._connections = {}
        self._clock = clock
        self._clock_ns = None
        self.counts: Dict[str, int] = {}

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, *exc_info) -> None:
        self.close()
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)

    def close(self) -> None:
        """Finish the bag (writes metadata.yaml); idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # -- generic ------------------------------------------------------------------------
    def write(self, topic: str, msgtype: str, msg, stamp_ns: int) -> None:
        """Serialise ``msg`` (a :attr:`types` object of ``msgtype``) to ``topic`` at a stamp."""
        self.write_serialized(topic, msgtype, None, stamp_ns, msg)

    def write_serialized(self, topic: str, msgtype: str, data: Optional[bytes], stamp_ns: int,
                         msg=None) -> None:
        """Write CDR bytes ``data`` of ``msgtype`` (as received off the wire) at a stamp.

        ``/clock`` is written as by :meth:`write`; with ``data`` None, ``msg`` is serialised.
        """
        if self._writer is None:
            raise ValueError(f'{self.path}: BagWriter is closed')
        stamp_ns = int(stamp_ns)
        if self._clock and (self._clock_ns is None or stamp_ns > self._clock_ns):
            clock_msg = self.types[CLOCK_MSGTYPE](clock=self.time(stamp_ns))
            self._put('/clock', CLOCK_MSGTYPE, self.store.serialize_cdr(clock_msg,
                                                                        CLOCK_MSGTYPE), stamp_ns)
            self._clock_ns = stamp_ns
        self._put(topic, msgtype, bytes(data) if data is not None else
                  self.store.serialize_cdr(msg, msgtype), stamp_ns)

    def _put(self, topic, msgtype, data: bytes, stamp_ns):
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=self.store)
        self._writer.write(self._connections[topic], stamp_ns, data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def time(self, stamp_ns: int):
        """Return a ``builtin_interfaces/msg/Time``."""
        return _time(self.types['builtin_interfaces/msg/Time'], stamp_ns)

    def header(self, stamp_ns: int, frame_id: str):
        """Return a ``std_msgs/msg/Header``."""
        return self.types['std_msgs/msg/Header'](stamp=self.time(stamp_ns), frame_id=frame_id)

    def pose(self, transform: np.ndarray):
        """Return a ``geometry_msgs/msg/Pose`` of a 4x4 rigid transform."""
        matrix = np.asarray(transform, dtype=np.float64)
        q = _matrix_to_quat(matrix[:3, :3])
        types = self.types
        return types['geometry_msgs/msg/Pose'](
            position=types['geometry_msgs/msg/Point'](x=matrix[0, 3], y=matrix[1, 3],
                                                      z=matrix[2, 3]),
            orientation=types['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))

    def _vector(self, values):
        x, y, z = (float(v) for v in values)
        return self.types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)

    # -- the VO node's messages -----------------------------------------------------------
    def write_odometry(self, topic: str, stamp_ns: int, frame_id: str, child_frame_id: str,
                       parent_T_child: np.ndarray, pose_covariance: Sequence[float],
                       linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0),
                       twist_covariance: Optional[Sequence[float]] = None) -> None:
        """Write a ``nav_msgs/msg/Odometry`` (36-value row-major covariances)."""
        types = self.types
        twist_covariance = pose_covariance if twist_covariance is None else twist_covariance
        twist = types['geometry_msgs/msg/Twist'](linear=self._vector(linear),
                                                 angular=self._vector(angular))
        msg = types[ODOMETRY_MSGTYPE](
            header=self.header(stamp_ns, frame_id), child_frame_id=child_frame_id,
            pose=types['geometry_msgs/msg/PoseWithCovariance'](
                pose=self.pose(parent_T_child),
                covariance=np.asarray(pose_covariance, dtype=np.float64).reshape(36)),
            twist=types['geometry_msgs/msg/TwistWithCovariance'](
                twist=twist,
                covariance=np.asarray(twist_covariance, dtype=np.float64).reshape(36)))
        self.write(topic, ODOMETRY_MSGTYPE, msg, stamp_ns)

    def write_path(self, topic: str, stamp_ns: int, frame_id: str,
                   poses: Sequence[Tuple[int, np.ndarray]]) -> None:
        """Write a ``nav_msgs/msg/Path`` of ``(stamp_ns, frame_T_pose)`` pairs."""
        stamped = [self.types[POSE_STAMPED_MSGTYPE](header=self.header(stamp, frame_id),
                                                    pose=self.pose(matrix))
                   for stamp, matrix in poses]
        msg = self.types[PATH_MSGTYPE](header=self.header(stamp_ns, frame_id), poses=stamped)
        self.write(topic, PATH_MSGTYPE, msg, stamp_ns)

    def write_image(self, topic: str, stamp_ns: int, frame_id: str, image: np.ndarray,
                    encoding: Optional[str] = None) -> None:
        """Write a raw ``sensor_msgs/msg/Image``: 32FC1 for float32 ``HxW``, else as write_bag."""
        image = np.asarray(image)
        if image.dtype == np.float32 and image.ndim == 2:
            encoding, step = encoding or DEPTH_ENCODING, 4 * image.shape[1]
            if encoding != DEPTH_ENCODING:
                raise ValueError(f'a float32 image is written as 32FC1, not {encoding!r}')
            data = np.ascontiguousarray(image.astype('<f4')).reshape(-1).view(np.uint8)
            height, width = image.shape
        else:
            frame = CameraFrame(0, stamp_ns, image, encoding or '', frame_id, None)
            encoding, height, width, step, data = _image_fields(frame)
        msg = self.types[IMAGE_MSGTYPE](header=self.header(stamp_ns, frame_id), height=height,
                                        width=width, encoding=encoding, is_bigendian=0,
                                        step=step, data=data)
        self.write(topic, IMAGE_MSGTYPE, msg, stamp_ns)

    def write_camera_info(self, topic: str, stamp_ns: int, frame_id: str,
                          camera: 'Intrinsics | CameraInfoData') -> None:
        """Write a ``sensor_msgs/msg/CameraInfo`` (pinhole, D = 0 for plain intrinsics)."""
        info = camera if isinstance(camera, CameraInfoData) else \
            CameraInfoData.from_intrinsics(camera)
        types = self.types
        roi = types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                        width=0, do_rectify=False)
        msg = types[CAMERA_INFO_MSGTYPE](
            header=self.header(stamp_ns, frame_id), height=int(info.height),
            width=int(info.width), distortion_model=info.distortion_model,
            d=np.asarray(info.d, dtype=np.float64).reshape(-1),
            k=np.asarray(info.k, dtype=np.float64).reshape(9),
            r=np.asarray(info.r, dtype=np.float64).reshape(9),
            p=np.asarray(info.p, dtype=np.float64).reshape(12), binning_x=0, binning_y=0,
            roi=roi)
        self.write(topic, CAMERA_INFO_MSGTYPE, msg, stamp_ns)

    def write_transform(self, topic: str, stamp_ns: int, parent: str, child: str,
                        parent_T_child: np.ndarray) -> None:
        """Write a ``tf2_msgs/msg/TFMessage`` holding one transform."""
        matrix = np.asarray(parent_T_child, dtype=np.float64)
        q = _matrix_to_quat(matrix[:3, :3])
        types = self.types
        transform = types['geometry_msgs/msg/TransformStamped'](
            header=self.header(stamp_ns, parent), child_frame_id=child,
            transform=types['geometry_msgs/msg/Transform'](
                translation=self._vector(matrix[:3, 3]),
                rotation=types['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2],
                                                               w=q[3])))
        self.write(topic, TF_MSGTYPE, types[TF_MSGTYPE](transforms=[transform]), stamp_ns)
