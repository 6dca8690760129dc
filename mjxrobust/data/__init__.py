"""Demonstration data: the on-disk demonstration store."""

from mjxrobust.data.store import (
    MANIFEST_NAME,
    STORE_VERSION,
    DemoStore,
    StoreError,
    StoreWriter,
    load_store,
    save_store,
)

__all__ = [
    "MANIFEST_NAME",
    "STORE_VERSION",
    "DemoStore",
    "StoreError",
    "StoreWriter",
    "load_store",
    "save_store",
]
