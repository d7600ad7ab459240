"""Encode and decode typed messages: JSON for headers, raw bytes for image payloads."""

from __future__ import annotations

from typing import TypeVar

from pydantic import ValidationError

from schemas.base import Message
from schemas.errors import MessageError

M = TypeVar("M", bound=Message)

MAX_HEADER_BYTES = 64 * 1024
"""No message header is larger than this; a bigger one is rejected before parsing."""


_NO_SESSION = {"session"}


def encode(msg: Message) -> bytes:
    """Serialise a message to UTF-8 JSON.

    Session 0 (a message built without an emitter) is left out: an older build, which
    knows no session field, still reads it.
    """
    if msg.session == 0:
        return msg.model_dump_json(exclude=_NO_SESSION).encode()
    return msg.model_dump_json().encode()


def decode(cls: type[M], data: bytes) -> M:
    """Parse and validate ``data`` as ``cls``.

    Raises:
        MessageError: naming the message type and the first validation problem.
    """
    if len(data) > MAX_HEADER_BYTES:
        raise MessageError(f"{cls.__name__}: {len(data)} bytes exceeds {MAX_HEADER_BYTES}")
    try:
        return cls.model_validate_json(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise MessageError(f"{cls.__name__}: {where}: {first.get('msg')}") from exc
    except (ValueError, UnicodeDecodeError) as exc:  # pragma: no cover - pydantic wraps most
        raise MessageError(f"{cls.__name__}: {exc}") from exc
