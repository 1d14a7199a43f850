"""Row-by-row reading of rosbag2 sqlite3 files that SQLite reports as damaged."""

from contextlib import closing
from pathlib import Path
import sqlite3
from typing import Dict, Iterator, Sequence, Tuple

from tcsfm_ros.data.bags.recovery import RecoveredFiles
from tcsfm_ros.data.bags.typestores import typestore_from_definitions


class Sqlite3StreamSource(RecoveredFiles):
    """Row-by-row reading of rosbag2 sqlite3 files that SQLite reports as damaged.

    rosbags counts every message when it opens a ``.db3``, so one damaged page makes the whole
    bag unreadable. This reads the ``topics`` table, then the messages in the order they were
    written (rowid) up to the first damaged page: the leading messages are delivered and
    ``truncation`` says where and why reading stopped. The files are scanned once on
    construction; ``messages`` re-reads them the same way.
    """

    _QUERY = 'SELECT topic_id, timestamp, data FROM messages ORDER BY id'

    def __init__(self, files: Sequence[Path]):
        super().__init__(files)
        self._topics: Dict[Tuple[int, int], Tuple[str, str]] = {}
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
                self._stop(number, f'{path.name} is damaged after message {self.message_count} '
                           f'({type(err).__name__}: {err})')
                break
        self.topics = sorted(set(self._topics.values()))
        self.typestore = typestore_from_definitions(definitions, [m for _, m in self.topics])

    @staticmethod
    def _connect(path: Path):
        return sqlite3.connect(f'file:{path}?mode=ro&immutable=1', uri=True)

    def messages(self, topics: Sequence[str]) -> Iterator[Tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, bag_time_ns, cdr_bytes)`` up to the first damaged page."""
        for number, path in self._readable_files():
            try:
                with closing(self._connect(path)) as db:
                    for topic_id, stamp, data in db.execute(self._QUERY):
                        topic = self._topics.get((number, topic_id))
                        if topic is not None and topic[0] in topics:
                            yield topic[0], topic[1], int(stamp), bytes(data)
            except sqlite3.DatabaseError:
                return
