"""The episode log: an MCAP file of the bus messages as recorded, plus Foxglove JSON views.

Raw channels are named by their bus topic (``sim/frame``, no leading slash), message encoding
``msgpack``: the payload exactly as it travelled, a msgpack map whose numpy arrays are msgpack
ext type 42 holding msgpack ``[dtype, shape]`` and the C-order bytes (:mod:`shared.codec`);
``shared.schema.decode(data)`` turns it back into its message. Each raw channel's metadata says
so (``decoder``, ``codec``), and its schema, named as on the wire (``sim/frame@1``), is a
``jsonschema`` describing the fields. Foxglove does not decode msgpack: it shows the view
channels (``/map``, ``/scan``, ``/tf`` ...), JSON in Foxglove's schemas
(:mod:`services.recorder.foxglove`).

Log time and publish time are sim time in nanoseconds, so two runs of one episode line up.
Chunks are closed and written at least every ``flush_period_s`` of sim time: a crash loses at
most that much; :func:`read_mcap` reads such a file without its summary up to the last
complete record. Once the file holds ``max_bytes``, nothing more is logged (counted in
:attr:`McapLog.capped`); the file ends at most a chunk past it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import typing
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services.recorder import foxglove as fx
from shared.params import Params, param
from shared.schema import registered

log = logging.getLogger(__name__)

LIBRARY = "doorway-explorer recorder"
RAW_ENCODING = "msgpack"
# What a raw channel's metadata says about reading it.
RAW_METADATA = {"decoder": "shared.schema.decode",
                "codec": "msgpack map; numpy arrays as ext type 42: msgpack [dtype, shape] then "
                         "the C-order bytes (shared.codec)"}
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


@dataclass(frozen=True)
class McapParams(Params):
    """How the episode log is written."""

    compression: str = param("zstd", "chunk compression: zstd, lz4 or none", source="mcap",
                             choices=_COMPRESSION)
    chunk_size_bytes: int = param(
        1024 * 1024, "a chunk is closed once its records exceed this size", source="mcap Writer",
        gt=0)
    flush_period_s: float = param(
        1.0, "sim time between explicit chunk flushes: what a crash may lose at most",
        source="doorway-explorer", gt=0)
    exclude_topics: tuple[str, ...] = param(
        (), "bus topics not logged raw, besides those recorder.profile leaves out",
        source="doorway-explorer")
    max_bytes: int = param(
        2**31, "the log takes no more messages once its file holds this many bytes (0: no cap); "
        "metrics.json's problems then say from when on", source="doorway-explorer", ge=0)


def sim_time_ns(sim_time_s: float) -> int:
    """Log time of a message: its sim time in integer nanoseconds."""
    return int(round(float(sim_time_s) * 1e9))


def message_jsonschema(schema_name: str) -> dict:
    """A JSON schema describing the fields of a registered bus message type (documentation for
    readers of the log; the payload itself is msgpack)."""
    cls = registered()[schema_name]
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("array")
        if spec is not None:
            props[f.name] = {
                "type": "object", "x-ndarray": True, "x-dtypes": list(spec.dtypes),
                "x-shape": [-1 if s is None else s for s in spec.shape],
                "description": "numpy array: msgpack ext 42 holding msgpack [dtype, shape] and "
                               "the C-order bytes"}
        else:
            props[f.name] = _json_type(hints[f.name])
    doc = (cls.__doc__ or "").strip()
    return {"title": schema_name, "type": "object", "properties": props,
            "description": f"{doc} Encoding msgpack, decoded by {RAW_METADATA['decoder']}: "
                           f"{RAW_METADATA['codec']}."}


def _json_type(hint: Any) -> dict:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        h = typing.get_type_hints(hint)
        return {"type": "object", "properties": {f.name: _json_type(h[f.name])
                                                 for f in dataclasses.fields(hint)}}
    if origin in (list, tuple):
        items = [_json_type(a) for a in args if a is not Ellipsis]
        out: dict[str, Any] = {"type": "array"}
        if origin is list and items:
            out["items"] = items[0]
        elif items:
            out["prefixItems"] = items
        return out
    return {bool: {"type": "boolean"}, int: {"type": "integer"}, float: {"type": "number"},
            str: {"type": "string"}, bytes: {"type": "string"}}.get(hint, {})


class _CountedFile:
    """A binary file written from its start that counts the bytes written, so that ``tell``
    needs no system call: ``BufferedWriter.tell`` asks the OS every time, and the log's cap
    is looked at for every message. What the MCAP writer uses of a stream, nothing more."""

    def __init__(self, path: Path):
        self._f = open(path, "wb")
        self._n = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        n = self._f.write(data)
        self._n += n
        return n

    def tell(self) -> int:
        return self._n

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class McapLog:
    """Writes one episode's MCAP file; call :meth:`close` at the end (a crash keeps what the
    last flush wrote)."""

    def __init__(self, path: str | Path, params: McapParams | None = None):
        self.params = params if params is not None else McapParams()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _CountedFile(self.path)
        self._writer = Writer(self._file, chunk_size=self.params.chunk_size_bytes,
                              compression=_COMPRESSION[self.params.compression])
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: Counter[int] = Counter()
        self.counts: Counter[str] = Counter()
        self.bytes: Counter[str] = Counter()
        self.excluded: Counter[str] = Counter()
        self.capped: Counter[str] = Counter()  # messages not logged once the file was full
        self.capped_at_ns: int | None = None
        self.flushes = 0
        self._next_flush_s: float | None = None
        self.closed = False

    # ------------------------------------------------------------------ writing
    def raw(self, topic: str, schema_name: str, log_time_ns: int, data: bytes) -> bool:
        """Log one bus message's payload as received; False when its topic is excluded."""
        if topic in self.params.exclude_topics:
            self.excluded[topic] += 1
            return False
        return self._add(topic, schema_name, RAW_ENCODING, log_time_ns, data)

    def view(self, topic: str, schema_name: str, log_time_ns: int, data: bytes) -> bool:
        """Log one JSON view message (``data``: :func:`~services.recorder.foxglove.to_json`
        of an object of schema ``schema_name``); False when the file is full."""
        return self._add(topic, schema_name, "json", log_time_ns, data)

    def json(self, topic: str, schema_name: str, log_time_ns: int, obj: dict) -> bool:
        """Log one JSON message of a Foxglove schema."""
        return self.view(topic, schema_name, log_time_ns, fx.to_json(obj))

    @property
    def file_bytes(self) -> int:
        """Bytes written to the file so far (the open chunk is not among them)."""
        return self._file.tell() if not self.closed else self.path.stat().st_size

    def metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record (string values), e.g. the episode's identity."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def tick(self, sim_time_s: float) -> bool:
        """Flush when ``flush_period_s`` of sim time has passed since the last flush."""
        if self._next_flush_s is None:
            self._next_flush_s = sim_time_s + self.params.flush_period_s
            return False
        if sim_time_s < self._next_flush_s:
            return False
        self.flush()
        self._next_flush_s = sim_time_s + self.params.flush_period_s
        return True

    def flush(self) -> None:
        """Close the open chunk and write it to the file now."""
        if not self.closed:
            self._writer.flush()
            self.flushes += 1

    def close(self) -> None:
        """Write the summary and close the file."""
        if self.closed:
            return
        self._writer.finish()
        self._file.close()
        self.closed = True

    def _add(self, topic: str, schema_name: str, encoding: str, t_ns: int, data: bytes) -> bool:
        if self.closed:
            raise ValueError(f"MCAP log {self.path} is closed")
        cap = self.params.max_bytes
        if cap and self._file.tell() >= cap:
            if self.capped_at_ns is None:
                self.capped_at_ns = int(t_ns)
                log.warning("%s holds %d bytes, recorder.mcap.max_bytes: logging nothing more",
                            self.path, self._file.tell())
            self.capped[topic] += 1
            return False
        cid = self._channels.get((topic, schema_name))
        if cid is None:
            sid = self._schema(schema_name, encoding)
            cid = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=sid,
                metadata=dict(RAW_METADATA) if encoding == RAW_ENCODING else {})
            self._channels[(topic, schema_name)] = cid
        self._writer.add_message(channel_id=cid, log_time=int(t_ns), data=data,
                                 publish_time=int(t_ns), sequence=self._seq[cid])
        self._seq[cid] += 1
        self.counts[topic] += 1
        self.bytes[topic] += len(data)
        return True

    def _schema(self, name: str, encoding: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            if encoding == "json":
                body = fx.schema(name)
            elif name in registered():
                body = message_jsonschema(name)
            else:
                body = {"title": name}
            data = json.dumps(body, separators=(",", ":")).encode()
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            self._schemas[name] = sid
        return sid


# ---------------------------------------------------------------------------- reading
class LoggedMessage(NamedTuple):
    topic: str
    schema: str
    log_time_ns: int
    data: bytes


def read_mcap(path: str | Path, *, strict: bool = False, quiet: bool = False) -> Iterator[LoggedMessage]:
    """Every message of an MCAP file in file order (= the order recorded).

    A file without its summary (the writer crashed, or is still writing) is read up to its
    last complete chunk, with a warning unless ``quiet``; ``strict`` raises instead.
    """
    with open(path, "rb") as f:
        reader = StreamReader(f)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        complete = False
        n = 0
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, Message):
                    topic, schema = channels[rec.channel_id]
                    n += 1
                    yield LoggedMessage(topic, schema, rec.log_time, bytes(rec.data))
                elif isinstance(rec, Footer):
                    complete = True
        except Exception as exc:  # a cut-off record or chunk fails in the parser or decompressor
            if strict or complete:
                raise
            if not quiet:
                log.warning("%s ends early (%r) after %d messages: read up to the last complete chunk",
                        path, exc, n)


def topic_counts(path: str | Path) -> dict[str, int]:
    """Messages per channel topic of an MCAP file."""
    return dict(Counter(m.topic for m in read_mcap(path)))


class Recovered(NamedTuple):
    messages: int
    channels: int
    had_summary: bool  # every source was complete already
    last_log_time_ns: int | None


MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_complete(path: str | Path) -> bool:
    """Whether an MCAP file ends with its footer's magic: its writer closed it."""
    p = Path(path)
    if p.stat().st_size < 2 * len(MCAP_MAGIC):
        return False
    with open(p, "rb") as f:
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


def recover_mcap(src: str | Path, dest: str | Path, params: McapParams | None = None) -> Recovered:
    """Rewrite an MCAP file whose writer was killed (no summary, perhaps a cut-off last chunk)
    as a complete one at ``dest`` that the standard reader (``mcap.reader.make_reader``) opens:
    every schema, channel, message and metadata record up to the last complete chunk, in file
    order. A complete file is copied the same way."""
    return concat_mcap([src], dest, params)


def concat_mcap(sources: list[str | Path], dest: str | Path,
                params: McapParams | None = None) -> Recovered:
    """One complete MCAP file at ``dest`` holding every record of ``sources`` in turn (each read
    up to its last complete chunk, as :func:`recover_mcap`): the segments of an episode whose
    recorder restarted become one log. Schemas and channels equal in name, encoding and topic
    are written once."""
    p = params if params is not None else McapParams()
    srcs, dest = [Path(x) for x in sources], Path(dest)
    if any(x.resolve() == dest.resolve() for x in srcs):
        raise ValueError(f"recover writes a new file; {dest} is a file being read")
    dest.parent.mkdir(parents=True, exist_ok=True)
    n, last, all_complete = 0, None, True
    schemas: dict[tuple, int] = {}
    channels: dict[tuple, int] = {}
    with open(dest, "wb") as out:
        writer = Writer(out, chunk_size=p.chunk_size_bytes, compression=_COMPRESSION[p.compression])
        writer.start(profile="", library=LIBRARY)
        for src in srcs:
            schema_ids: dict[int, int] = {}
            schema_keys: dict[int, tuple] = {}
            channel_ids: dict[int, int] = {}
            complete = False
            with open(src, "rb") as f:
                try:
                    for rec in StreamReader(f).records:
                        if isinstance(rec, Schema):
                            k = (rec.name, rec.encoding, bytes(rec.data))
                            if k not in schemas:
                                schemas[k] = writer.register_schema(rec.name, rec.encoding, rec.data)
                            schema_ids[rec.id], schema_keys[rec.id] = schemas[k], k
                        elif isinstance(rec, Channel):
                            k = (rec.topic, rec.message_encoding, schema_keys.get(rec.schema_id),
                                 tuple(sorted(rec.metadata.items())))
                            if k not in channels:
                                channels[k] = writer.register_channel(
                                    rec.topic, rec.message_encoding,
                                    schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
                            channel_ids[rec.id] = channels[k]
                        elif isinstance(rec, Message):
                            writer.add_message(channel_ids[rec.channel_id], rec.log_time,
                                               bytes(rec.data), rec.publish_time, rec.sequence)
                            n, last = n + 1, rec.log_time
                        elif isinstance(rec, Metadata):
                            writer.add_metadata(rec.name, dict(rec.metadata))
                        elif isinstance(rec, Footer):
                            complete = True
                except Exception as exc:  # a cut-off record or chunk: keep what came before it
                    if complete:
                        raise
                    log.warning("%s ends early (%r) after %d messages", src, exc, n)
            all_complete = all_complete and complete
        writer.finish()
    return Recovered(n, len(channels), all_complete, last)
