"""What the record-by-record readers of damaged bags share (:mod:`.mcap_recovery`, sqlite3).

rosbags refuses a bag whose MCAP summary is gone or whose sqlite3 file has a damaged page; the
two readers then scan the files themselves. Both keep the same state and answer the same way
(:mod:`.storage`'s *source*): the topics, the complete messages before the damage, and why and
where the data stops.
"""

from pathlib import Path
from typing import Iterator, List, Optional, Sequence, Tuple


class RecoveredFiles:
    """The files of a damaged bag, read record by record up to where the data stops.

    A subclass scans ``files`` once on construction: it counts the complete messages
    (``message_count``), sets ``valid`` once a file is of its format, collects ``topics``
    (``[(topic, msgtype)]``) and the ``typestore`` of the bag's definitions, and calls
    :meth:`_stop` where the data stops; ``messages`` re-reads :meth:`_readable_files`.
    """

    def __init__(self, files: Sequence[Path]):
        self.files = list(files)
        self.message_count = 0
        self.truncation: Optional[str] = None
        self.valid = False
        self.topics: List[Tuple[str, str]] = []
        self.typestore = None
        self._last_file = len(self.files) - 1

    def _stop(self, last_file: int, reason: str) -> None:
        """Record that the data stops: ``reason``, and the last file that holds messages."""
        self.truncation = reason
        self._last_file = last_file

    def _readable_files(self) -> Iterator[Tuple[int, Path]]:
        """Yield ``(number, path)`` of the files that hold messages, in order."""
        return enumerate(self.files[:self._last_file + 1])

    def deserialize(self, raw, msgtype: str):
        """Deserialise CDR bytes of ``msgtype`` with the bag's (or the newest) definitions."""
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self):
        """Do nothing: the files are opened per pass."""
