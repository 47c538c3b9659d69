"""Seed and key of the simulated ECU: key = HMAC-SHA256(secret, resource byte + seed), 4 bytes.

A real ECU's algorithm comes from its supplier (a seed-and-key DLL, or a function); the
cell file names it (``[xcp] seed_n_key = "module:function"``, pyxcp calls it with the
resource bit and the seed). ``sim_ecu_key`` is that function for ``cellctl sim-xcp-ecu
--protect``, with the secret from the environment variable ``CELLCTL_XCP_SECRET``.
"""

from __future__ import annotations

import hashlib
import hmac
import os

SECRET_ENV = "CELLCTL_XCP_SECRET"


def key_for(secret: bytes, resource: int, seed: bytes) -> bytes:
    return hmac.new(secret, bytes([resource & 0xFF]) + bytes(seed), hashlib.sha256).digest()[:4]


def sim_ecu_key(resource: int, seed: bytes) -> bytes:
    """pyxcp's ``seed_n_key_function`` for the simulated ECU (secret from $CELLCTL_XCP_SECRET)."""
    secret = os.environ.get(SECRET_ENV)
    if not secret:
        raise RuntimeError(f"seed and key: set {SECRET_ENV} to the ECU's secret")
    return key_for(secret.encode(), resource, seed)
