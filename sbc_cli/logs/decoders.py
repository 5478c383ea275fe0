"""Payload decoders per channel: JSON (``json.loads``, faster for the usual UTF-8 payload) and ROS 2
CDR (mcap_ros2's DecoderFactory, one decoder per schema), shared by :func:`.reader.read_log` and
:func:`.reader.iter_log_messages`."""

from __future__ import annotations

import json
from typing import Any

from .scan import Scan

__all__ = ["Decoders", "json_loads"]

_JSON_SCAN = json.JSONDecoder().scan_once  # what json.loads runs, minus its wrapping


def json_loads(data: bytes):
    """``json.loads(data)``, faster for the usual UTF-8 payload (same result, same errors)."""
    try:
        s = data.decode()
        obj, end = _JSON_SCAN(s, 0)
        if end == len(s):
            return obj
    except Exception:  # noqa: BLE001 - BOM, UTF-16/32, surrogates, whitespace, bad JSON
        pass
    return json.loads(data)  # json.loads decides (and words the error)


class Decoders:
    """Payload decoders per channel: JSON, and CDR through mcap_ros2's DecoderFactory."""

    def __init__(self, scan: Scan):
        self._scan = scan
        self._by_channel: dict[int, Any] = {}
        self._ros = None

    def decode(self, channel_id: int, data: bytes) -> Any:
        """Decode one message; raise ValueError if it cannot be."""
        try:
            return self.decoder(channel_id)(data)
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            raise ValueError(f"cannot decode: {exc!r}") from exc

    def decoder(self, channel_id: int):
        """The raw decoder of a channel (it raises whatever it raises on a broken payload)."""
        decoder = self._by_channel.get(channel_id)
        if decoder is None:
            decoder = self._by_channel[channel_id] = self._make(channel_id)
        return decoder

    def _make(self, channel_id: int):
        channel = self._scan.channels[channel_id]
        schema = self._scan.schemas.get(channel.schema_id)
        if channel.message_encoding == "json":
            return json_loads
        if channel.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
            if self._ros is None:
                from mcap_ros2.decoder import DecoderFactory

                self._ros = DecoderFactory()
            try:
                return self._ros.decoder_for("cdr", schema)
            except Exception as exc:  # noqa: BLE001
                msg = f"cannot parse ROS 2 schema {schema.name!r}: {exc}"

                def fail(_data, msg=msg):
                    raise ValueError(msg)

                return fail

        def unknown(_data):
            raise ValueError(f"no decoder for encoding {channel.message_encoding!r}")

        return unknown
