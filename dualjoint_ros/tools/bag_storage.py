"""
The recorder's storage: a rosbag2 MCAP bag, complete after every flush, and its repair.

Written through the ``rosbags`` writer (rosbag2 metadata version 8, MCAP storage, as Jazzy's
``ros2 bag`` writes them).  ``BagWriter.flush`` closes the current chunk and writes it followed
by an MCAP end (Data End, a Footer without summary, the magic) in one ``pwrite`` at the offset
where the previous end began, then replaces ``metadata.yaml`` atomically; ``repair`` cuts a
file torn inside that write back to its last complete record, ends it and recounts the
metadata.  See tools/recorder.py for the recording node and its crash-safety promise.
"""

from io import BytesIO
import os
from pathlib import Path
import time

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v8
from rosbags.rosbag2.storage_mcap import McapReader, McapWriter
import yaml

BAG_VERSION = 8  # rosbag2 metadata version of Jazzy's ros2 bag
ROS_DISTRO = 'jazzy'
MCAP_MAGIC = b'\x89MCAP0\r\n'
# Data End (crc 0), Footer without summary (summary_start 0, offset 0, crc 0), magic.
MCAP_END = (b'\x0f' + (4).to_bytes(8, 'little') + bytes(4)
            + b'\x02' + (20).to_bytes(8, 'little') + bytes(20) + MCAP_MAGIC)
_FOOTER_AND_MAGIC = 37
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_DATA_END_OR_FOOTER = (0x0F, 0x02)


class RecorderError(ValueError):
    """A recording or repair request that cannot be carried out (names what is wrong)."""


# -- storage ------------------------------------------------------------------------------------
class _StagedFile:
    """
    The MCAP file as rosbags' writer sees it: writes are staged in memory until commit.

    ``tell()`` is the logical file position (what is committed plus what is staged), so the
    offsets that rosbags puts in its indexes stay true.  ``commit(end)`` writes the staged
    bytes and ``end`` in one ``pwrite`` where the previous end began.
    """

    def __init__(self, raw):
        raw.flush()
        self._raw = raw
        self._fd = raw.fileno()
        self._committed = raw.tell()
        self._staged = BytesIO()
        self.commits = 0
        self.longest_commit = 0.0

    @property
    def staged(self):
        """Return the number of bytes written but not yet committed."""
        return self._staged.tell()

    def write(self, data):
        return self._staged.write(data)

    def tell(self):
        return self._committed + self._staged.tell()

    def commit(self, end=b''):
        """Write the staged bytes followed by end to the file in one call."""
        started = time.perf_counter()
        data = memoryview(self._staged.getvalue() + end)
        offset = self._committed
        while data:
            written = os.pwrite(self._fd, data, offset)
            data, offset = data[written:], offset + written
        self._committed += self._staged.tell()
        self._staged = BytesIO()
        self.commits += 1
        self.longest_commit = max(self.longest_commit, time.perf_counter() - started)

    def close(self):
        """Commit the staged bytes, cut what an earlier end left beyond them, close."""
        self.commit()
        os.ftruncate(self._fd, self._committed)
        self._raw.close()


class _FlushingMcapStorage(McapWriter):
    """rosbags' MCAP storage whose file on disk is a complete MCAP file after every flush."""

    def __init__(self, path, compression):
        super().__init__(path, compression)
        self.bio = _StagedFile(self.bio)
        self._closing = False

    def close_chunk(self):
        """Close the pending chunk; unless closing the bag, write it out with an MCAP end."""
        super().close_chunk()
        if not self._closing:
            self.bio.commit(MCAP_END)

    def flush(self):
        """Write every message so far to the file, which then ends as a complete MCAP."""
        if self.chunk.msgs:
            self.close_chunk()
            return
        if self.chunk.bio.tell():
            # Only schema and channel records: they go to the data section, not into a chunk.
            self.bio.write(self.chunk.bio.getbuffer())
            self.chunk.bio = BytesIO()
        if self.bio.staged or not self.bio.commits:
            self.bio.commit(MCAP_END)

    def close(self, version, metadata):
        """Close with the full summary and index, replacing the provisional MCAP end."""
        self._closing = True
        super().close(version, metadata)


def _yaml_text(document):
    # libyaml through PyYAML (an rclpy dependency): ~1 ms, where ruamel takes ~20 ms.
    return yaml.dump(document, Dumper=_DUMPER, default_flow_style=False)


def _write_atomically(path, text):
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, 'utf8')
    os.replace(tmp, path)


def metadata_document(file_name, topics, start, end, custom_data):
    """
    Return the rosbag2 (version 8) metadata.yaml document of a one-file MCAP bag.

    ``topics`` holds one dict per topic with name, type, offered_qos_profiles (the v8 YAML
    string), type_description_hash and message_count; start and end are the first and last
    receive stamps in ns (start > end for an empty bag).
    """
    count = sum(topic['message_count'] for topic in topics)
    start, duration = (start, end - start) if count else (0, 0)
    return {'rosbag2_bagfile_information': {
        'version': BAG_VERSION,
        'storage_identifier': 'mcap',
        'relative_file_paths': [file_name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {key: topic[key] for key in (
                'name', 'type', 'serialization_format', 'offered_qos_profiles',
                'type_description_hash')},
             'message_count': topic['message_count']}
            for topic in topics],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': dict(custom_data),
        'ros_distro': ROS_DISTRO,
    }}


class BagWriter(Writer):
    """
    A rosbags rosbag2 writer (version 8, MCAP) that can flush: ``checkpoint()``.

    After ``open()`` and ``add_connection()`` for every topic, call ``checkpoint()``: from then
    on the bag directory always holds a readable bag (MCAP file and metadata.yaml) with every
    message written before the last checkpoint.
    """

    STORAGE_PLUGINS = {StoragePlugin.MCAP: _FlushingMcapStorage}

    def __init__(self, path):
        """Prepare a new bag directory at path (which must not exist)."""
        super().__init__(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.mcap_path = None
        self.file = None
        self._topic_metadata = []

    def open(self):
        """Create the bag directory and its MCAP file."""
        super().open()
        self.mcap_path, self.file = self.storage.path, self.storage.bio

    def _topics(self):
        for c in self.connections[len(self._topic_metadata):]:
            self._topic_metadata.append({
                'name': c.topic, 'type': c.msgtype,
                'serialization_format': c.ext.serialization_format,
                'offered_qos_profiles': dump_qos_v8(c.ext.offered_qos_profiles),
                'type_description_hash': c.digest})
        return [{**topic, 'message_count': self.counts[c.id]}
                for topic, c in zip(self._topic_metadata, self.connections, strict=True)]

    def _write_metadata(self):
        document = metadata_document(self.mcap_path.name, self._topics(), self.min_timestamp,
                                     self.max_timestamp, self.custom_data)
        _write_atomically(self.metapath, _yaml_text(document))

    def checkpoint(self):
        """Write every message so far to the MCAP file, then replace metadata.yaml."""
        self.storage.flush()
        self._write_metadata()

    def close(self):
        """Close with the MCAP summary and index and write the final metadata.yaml."""
        super().close()
        self._write_metadata()


# -- repair -------------------------------------------------------------------------------------
def _read_at(stream, offset, size):
    stream.seek(offset)
    return stream.read(size)


def _ends_complete(stream, size, data_end):
    """Return True if a Data End record is at data_end and the file ends with a Footer."""
    if size < data_end + len(MCAP_END):
        return False
    tail = _read_at(stream, size - _FOOTER_AND_MAGIC, _FOOTER_AND_MAGIC)
    return (_read_at(stream, data_end, 9) == MCAP_END[:9] and tail[-8:] == MCAP_MAGIC
            and tail[:9] == MCAP_END[13:22])


def _chunk_is_whole(stream, offset, length):
    """Return True if a Chunk record's own sizes agree with its record length."""
    head = _read_at(stream, offset + 9, 32)
    if len(head) < 32:
        return False
    name_length = int.from_bytes(head[28:32], 'little')
    compressed = _read_at(stream, offset + 9 + 32 + name_length, 8)
    return len(compressed) == 8 and 40 + name_length + int.from_bytes(
        compressed, 'little') == length


def complete_records_end(stream, size):
    """
    Return the offset after the last whole record of an MCAP data section.

    Scans from the header record to the first record that is an MCAP end (Data End, Footer),
    runs past the end of the file or is an inconsistent chunk.
    """
    if _read_at(stream, 0, 8) != MCAP_MAGIC:
        raise RecorderError('mcap: the file does not start with the MCAP magic')
    offset = 8
    while offset + 9 <= size:
        head = _read_at(stream, offset, 9)
        opcode, length = head[0], int.from_bytes(head[1:], 'little')
        if opcode in _DATA_END_OR_FOOTER or offset + 9 + length > size:
            break
        if opcode == 0x06 and not _chunk_is_whole(stream, offset, length):
            break
        offset += 9 + length
    if offset == 8:
        raise RecorderError('mcap: not even the header record is complete')
    return offset


def repair(bag):
    """
    Make a bag whose recorder died readable: end a torn MCAP file, recount metadata.yaml.

    Returns (bytes cut from the MCAP file, messages readable).  A file whose data section
    ends with a Data End record and which ends with a Footer is left as it is; metadata.yaml
    is recounted in either case.
    """
    bag = Path(bag)
    metapath = bag / 'metadata.yaml'
    if not metapath.is_file():
        raise RecorderError(f'repair: {metapath} does not exist (not a recorder bag)')
    try:
        info = yaml.load(metapath.read_text(), Loader=_LOADER)['rosbag2_bagfile_information']
        single_mcap = (info['storage_identifier'] == 'mcap'
                       and len(info['relative_file_paths']) == 1)
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise RecorderError(f'repair: {metapath} is not rosbag2 metadata ({error})') from None
    if not single_mcap:
        raise RecorderError('repair: only single-file MCAP bags can be repaired')
    mcap_path = bag / info['relative_file_paths'][0]
    with open(mcap_path, 'r+b') as stream:
        size = stream.seek(0, os.SEEK_END)
        end = complete_records_end(stream, size)
        cut = 0
        if not _ends_complete(stream, size, end):
            stream.truncate(end)
            stream.seek(end)
            stream.write(MCAP_END)
            cut = size - end
    storage = McapReader(mcap_path)
    storage.open()
    try:
        counts = {c.topic: c.msgcount for c in storage.connections}
        start, end = storage.metadata.start_time, storage.metadata.end_time - 1
    finally:
        storage.close()
    topics = [{**entry['topic_metadata'],
               'message_count': counts.get(entry['topic_metadata']['name'], 0)}
              for entry in info['topics_with_message_count']]
    repaired = metadata_document(mcap_path.name, topics, start, end,
                                 info.get('custom_data') or {})
    _write_atomically(metapath, _yaml_text(repaired))
    return cut, sum(counts.values())
