"""A vehicle's signing keys: made by ``vehicle-client keygen``, loaded for a run.

Keys are :mod:`fcooper.signing`'s PEM files: ``<vehicle>.key`` (private, mode 0600) and
``<vehicle>.key.pub``, which the operator enrols at the edge (``edge-server enroll``).
A fleet takes one key per vehicle from a directory (``<keys_dir>/<vehicle>.key``); a single
car may name its key file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.errors import ConfigError
from fcooper.signing import KeyPair, generate_keys, load_private_key

__all__ = ["enroll_command", "keygen", "load_keys"]


def keygen(vehicle_id: str, out: Path, *, overwrite: bool = False) -> KeyPair:
    """A new key pair ``out/<vehicle_id>.key`` + ``.key.pub``."""
    return generate_keys(out / f"{vehicle_id}.key", overwrite=overwrite)


def enroll_command(vehicle_id: str, pair: KeyPair, keys_dir: str = "EDGE_KEYS_DIR") -> str:
    """The ``edge-server enroll`` line an operator runs for ``pair``."""
    return f"edge-server enroll {vehicle_id} {pair.public} --keys-dir {keys_dir}"


def load_keys(
    vehicle_ids: Sequence[str], *, key: Path | None, keys_dir: Path | None
) -> dict[str, Ed25519PrivateKey]:
    """Each vehicle's private key; ``{}`` when neither ``key`` nor ``keys_dir`` is given.

    Raises :class:`ConfigError` for one key and several vehicles, and
    :class:`~fcooper.errors.SignatureError` naming a missing or malformed key file.
    """
    if key is not None:
        if len(vehicle_ids) != 1:
            raise ConfigError(
                f"key: one key file for {len(vehicle_ids)} vehicles; use --keys-dir DIR "
                "(DIR/<vehicle>.key each) or --vehicles to pick one"
            )
        return {vehicle_ids[0]: load_private_key(key)}
    if keys_dir is None:
        return {}
    if not keys_dir.is_dir():
        raise ConfigError(f"keys_dir: {keys_dir} is not a directory")
    return {vid: load_private_key(keys_dir / f"{vid}.key") for vid in vehicle_ids}
