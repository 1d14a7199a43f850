"""Record-by-record reading of MCAP files that rosbags refuses (summary or footer missing).

An MCAP file cut short, or with a corrupt chunk, is read with the ``mcap`` stream reader: the
complete leading messages are delivered and ``truncation`` says where and why the data stops.
"""

from pathlib import Path
import struct
from typing import Dict, Iterator, Sequence, Tuple

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from tcsfm_ros.data.bags.recovery import RecoveredFiles
from tcsfm_ros.data.bags.typestores import typestore_from_definitions

MCAP_MAGIC = b'\x89MCAP0\r\n'
# Errors the mcap stream reader raises on a file that ends early or holds garbage.
STREAM_ERRORS = (McapError, EOFError, struct.error, ValueError, OverflowError, MemoryError,
                 UnicodeDecodeError)


class McapStreamSource(RecoveredFiles):
    """Record-by-record reading of MCAP files whose end (summary, footer) is missing.

    The files are scanned once on construction: schemas, channels, the number of complete
    messages, and where (and why) the data stops. ``messages`` re-reads them the same way.
    """

    def __init__(self, files: Sequence[Path]):
        super().__init__(files)
        self._channels: Dict[Tuple[int, int], Tuple[str, str]] = {}
        schemas: Dict[Tuple[int, int], Schema] = {}
        for number, path in enumerate(self.files):
            with open(path, 'rb') as handle:
                if handle.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    self._stop(number - 1, f'{path.name} is not an MCAP file (no magic bytes)')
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
                except STREAM_ERRORS as err:
                    reason = f'{type(err).__name__}: {err}' if str(err) else type(err).__name__
                    self._stop(number, f'{path.name} ends or breaks at byte {handle.tell()} '
                               f'({reason})')
                    break
        self.topics = sorted(set(self._channels.values()))
        self.typestore = self._build_typestore(schemas)

    def _build_typestore(self, schemas):
        definitions = {schema.name: (schema.encoding,
                                     schema.data.decode('utf-8', errors='replace'))
                       for schema in schemas.values()}
        return typestore_from_definitions(definitions, [msgtype for _, msgtype in self.topics])

    def messages(self, topics: Sequence[str]) -> Iterator[Tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` up to where the data stops."""
        for number, path in self._readable_files():
            with open(path, 'rb') as handle:
                try:
                    for record in StreamReader(handle, record_size_limit=2 ** 31).records:
                        if isinstance(record, Message):
                            channel = self._channels.get((number, record.channel_id))
                            if channel is not None and channel[0] in topics:
                                yield channel[0], channel[1], record.log_time, record.data
                except STREAM_ERRORS:
                    return
