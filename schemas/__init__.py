"""Message contracts: pydantic models of every message family and their key expressions."""

from schemas.base import N_JOINTS, SCHEMA_VERSION, FrozenModel, Message
from schemas.keys import Keys

__all__ = ["N_JOINTS", "SCHEMA_VERSION", "FrozenModel", "Keys", "Message"]
