"""Who sent a frame: enrolled Ed25519 keys, the signature headers, replay and clock checks.

DSRC is a broadcast radio: anything sent in clear is heard by every car in range, so a bearer
token would be too. Each vehicle signs each frame (:mod:`fcooper.signing`, as IEEE 1609.2 signs
every V2X message) and the operator enrols its public key as ``<keys_dir>/<vehicle_id>.pub``
(:func:`enroll`, ``edge-server enroll``). Everything here runs before the body is decompressed:

1. :func:`read_claim` parses the headers (vehicle, seq, capture time, signature);
2. :meth:`Authenticator.precheck` refuses unsigned frames (401) and unknown vehicles before
   the body is even read; an unknown vehicle gets the very answer of a forgery (403
   ``forged``, same detail), so that answers do not tell which ids are enrolled;
3. :meth:`Authenticator.verify_signature` checks the signature over the body and its
   Content-Encoding (403: a forgery, or a frame signed with another vehicle's key),
   :meth:`Authenticator.check` the optional wall-clock window (409 ``stale``) and the order:
   seq must increase and capture time must not go back (409 ``replay``);
   :meth:`Authenticator.commit` records them and :meth:`Authenticator.rollback` takes that
   back when the body then fails to decode or to agree with its headers. Only a verified
   frame moves a vehicle's seq, so nobody can lock a vehicle out by sending frames in its
   name, and a seq is used up only by a frame that was taken: a listener who re-sends a
   captured frame damaged on the way costs the genuine copy nothing. Header values past the
   wire's ranges (seq above 2**63-1) are refused before anything is recorded.
   The replay table outlives the store's TTL (a frame replayed after its vehicle was evicted
   is still refused) and holds one entry per vehicle ever verified, so it is bounded by the
   enrolled keys (unsigned mode: by ``max_entries``, oldest forgotten first). With
   ``replay_file`` it survives a restart; without, a frame recorded before the restart could
   be taken once more after it, if its capture time is still within ``clock_window`` (30 s by
   default) of the edge's clock.

Enrolment takes effect without a restart (an unknown id is looked up in ``keys_dir`` on a
miss); removing a key takes a restart. With ``allow_unsigned`` the signature is not checked at
all (local demos): vehicle, seq and time headers are still required and still checked.
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from edge_server.errors import (
    HeaderError,
    ReplayError,
    StaleError,
    UnknownVehicleError,
    UnsignedError,
)
from fcooper.errors import SignatureError
from fcooper.signing import HEADERS, MAX_SEQ, load_public_key, verify_frame, verify_read

__all__ = [
    "UNSIGNED_WARNING",
    "Authenticator",
    "Claim",
    "KeyRing",
    "ReplayGuard",
    "enroll",
    "read_claim",
]

log = logging.getLogger(__name__)

UNSIGNED_WARNING = (
    "frame signatures are OFF (allow_unsigned): any host that reaches this edge can send "
    "frames in any vehicle's name; use only for local demos"
)

# The wire's vehicle ids (fcooper.codec): no "/" or NUL, so "<id>.pub" is always a file name.
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")


@dataclass(frozen=True)
class Claim:
    """What a frame's headers say about it; the decoded frame must agree."""

    vehicle_id: str
    seq: int
    t: float
    signature: str | None


def read_claim(headers: Mapping[str, str], *, signed: bool) -> Claim:
    """The claim in ``headers``. Missing headers are :class:`UnsignedError` when signatures are
    required (401), :class:`HeaderError` otherwise (400); malformed ones :class:`HeaderError`."""
    names = (HEADERS.vehicle, HEADERS.seq, HEADERS.time) + ((HEADERS.signature,) if signed else ())
    missing = [name for name in names if not headers.get(name)]
    if missing:
        if signed:
            raise UnsignedError(f"frame is not signed: missing {', '.join(missing)}")
        raise HeaderError(missing[0], "missing")
    vehicle_id = headers[HEADERS.vehicle]
    if not _VEHICLE_ID.fullmatch(vehicle_id):
        raise HeaderError(HEADERS.vehicle, "must match [A-Za-z0-9_.-]{1,64}")
    raw_seq = headers[HEADERS.seq]
    if not raw_seq.isascii() or not raw_seq.isdigit() or len(raw_seq) > 20:
        raise HeaderError(HEADERS.seq, f"{raw_seq[:32]!r} is not an integer >= 0")
    seq = int(raw_seq)
    if seq > MAX_SEQ:
        raise HeaderError(HEADERS.seq, "must be in 0..2**63-1 (the wire's range)")
    try:
        t = float(headers[HEADERS.time])
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise HeaderError(HEADERS.time, f"{headers[HEADERS.time][:32]!r} is not a finite number")
    return Claim(vehicle_id, seq, t, headers.get(HEADERS.signature))


def enroll(keys_dir: Path, vehicle_id: str, keyfile: Path) -> Path:
    """Enrol ``keyfile`` (a vehicle's PEM public key) as ``keys_dir/<vehicle_id>.pub``.

    The key is parsed first, so a private key, another algorithm or a damaged file is refused
    (:class:`SignatureError` naming the file), and an id the wire cannot carry too."""
    if not _VEHICLE_ID.fullmatch(vehicle_id):
        raise SignatureError(f"vehicle id {vehicle_id!r} must match [A-Za-z0-9_.-]{{1,64}}")
    load_public_key(keyfile)
    keys_dir.mkdir(parents=True, exist_ok=True)
    target = keys_dir / f"{vehicle_id}.pub"
    tmp = keys_dir / f".{vehicle_id}.pub.tmp"
    shutil.copyfile(keyfile, tmp)
    tmp.replace(target)
    return target


class KeyRing:
    """The enrolled public keys of ``keys_dir``, one ``<vehicle_id>.pub`` per vehicle."""

    def __init__(self, keys_dir: Path | None) -> None:
        self._dir = keys_dir
        self._keys: dict[str, Ed25519PublicKey] = {}
        if keys_dir is None:
            return
        if not keys_dir.is_dir():
            raise SignatureError(f"{keys_dir}: keys directory does not exist")
        for path in sorted(keys_dir.glob("*.pub")):
            if _VEHICLE_ID.fullmatch(path.stem):
                self._keys[path.stem] = load_public_key(path)
        log.info("%d vehicle keys enrolled in %s", len(self._keys), keys_dir)

    def __len__(self) -> int:
        return len(self._keys)

    def get(self, vehicle_id: str) -> Ed25519PublicKey | None:
        """The vehicle's key; looked up on disk on a miss, so an enrolment is seen at once. A
        key file that does not load is logged and taken as no key (the client gets the
        answer of a forgery, never the file's path)."""
        key = self._keys.get(vehicle_id)
        if key is None and self._dir is not None and _VEHICLE_ID.fullmatch(vehicle_id):
            path = self._dir / f"{vehicle_id}.pub"
            if path.is_file():
                try:
                    key = self._keys[vehicle_id] = load_public_key(path)
                except SignatureError as exc:  # the operator's to mend; the client learns nothing
                    log.error("vehicle %s: enrolled key unreadable: %s", vehicle_id, exc)
                    return None
                log.info("vehicle %s enrolled from %s", vehicle_id, path)
        return key


class ReplayGuard:
    """The last verified (seq, t) per vehicle; seq must increase, t must not go back.

    With ``path`` the table is read from it at start and written to it (atomically, when it
    changed) by :meth:`save`, which the edge calls every second and at shutdown: a frame
    taken before a restart is refused after it (frames of the last second before a crash
    excepted: the clock window bounds those)."""

    def __init__(self, max_entries: int | None = None, path: Path | None = None) -> None:
        self._last: OrderedDict[str, tuple[int, float]] = OrderedDict()
        self._max = max_entries
        self._path = path
        self._dirty = False
        self._lock = threading.Lock()
        if path is not None and path.exists():
            self._last.update(_read_replay(path))
            log.info("replay state of %d vehicles from %s", len(self._last), path)

    def save(self) -> None:
        """Write the table to ``path`` if it changed since the last save (from any thread)."""
        if self._path is None or not self._dirty:
            return
        with self._lock:
            self._dirty = False
            snapshot = {vid: [seq, t] for vid, (seq, t) in list(self._last.items())}
        tmp = self._path.with_name(self._path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(snapshot))
            tmp.replace(self._path)
        except OSError as exc:  # the edge goes on serving; the next change tries again
            self._dirty = True
            log.warning("replay state not saved to %s: %s", self._path, exc)

    def check(self, claim: Claim) -> None:
        last = self._last.get(claim.vehicle_id)
        if last is None:
            return
        seq, t = last
        if claim.seq <= seq:
            raise ReplayError(
                f"seq {claim.seq} of {claim.vehicle_id} is not above its last {seq}", HEADERS.seq
            )
        if claim.t < t:
            raise ReplayError(
                f"capture time {claim.t} of {claim.vehicle_id} goes back from {t}", HEADERS.time
            )

    def commit(self, claim: Claim) -> tuple[int, float] | None:
        """Check again (another request may have committed meanwhile), then record; returns
        what the vehicle's entry was (for :meth:`rollback`)."""
        self.check(claim)
        before = self._last.get(claim.vehicle_id)
        self._record(claim.vehicle_id, claim.seq, claim.t)
        return before

    def advance(self, vehicle_id: str, seq: int, t: float) -> None:
        """Record a frame another edge took (:mod:`edge_server.shared`) unless this table is
        past it already: its replays are then refused here before their body is read."""
        last = self._last.get(vehicle_id)
        if last is None or last[0] < seq:
            self._record(vehicle_id, seq, t)

    def _record(self, vehicle_id: str, seq: int, t: float) -> None:
        with self._lock:
            self._last[vehicle_id] = (seq, t)
            self._last.move_to_end(vehicle_id)
            while self._max is not None and len(self._last) > self._max:
                self._last.popitem(last=False)
            self._dirty = True

    def rollback(self, claim: Claim, before: tuple[int, float] | None) -> None:
        """Undo :meth:`commit` of ``claim`` (its frame was not taken), unless a later frame
        of the vehicle has been recorded since."""
        if self._last.get(claim.vehicle_id) != (claim.seq, claim.t):
            return
        with self._lock:
            if before is None:
                del self._last[claim.vehicle_id]
            else:
                self._last[claim.vehicle_id] = before
            self._dirty = True


class Authenticator:
    """The checks of the module docstring, in that order."""

    def __init__(
        self,
        keys: KeyRing,
        replay: ReplayGuard,
        *,
        allow_unsigned: bool,
        clock_window: float | None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.keys = keys
        self.replay = replay
        self.signed = not allow_unsigned
        self._window = clock_window
        self._wall_clock = wall_clock

    def precheck(self, claim: Claim) -> Ed25519PublicKey | None:
        """Before reading the body: the vehicle's key (None when unsigned), or 401; replays of
        a seq already seen are refused here too (409), without spending a verification."""
        key = None
        if self.signed:
            key = self.keys.get(claim.vehicle_id)
            if key is None:
                log.info("frame for vehicle %r, which has no key enrolled", claim.vehicle_id)
                raise UnknownVehicleError(_refused(claim.vehicle_id))
        self.replay.check(claim)
        return key

    def verify_signature(
        self, key: Ed25519PublicKey | None, claim: Claim, body: bytes, compression: str
    ) -> None:
        """Raise :class:`SignatureError` (403) unless the signature is the vehicle's over the
        body sent with Content-Encoding ``compression``. CPU-bound (SHA-256 of the body):
        callers run it off the event loop."""
        if key is None:
            return
        assert claim.signature is not None  # read_claim requires it when signed
        try:
            verify_frame(
                key, claim.signature, claim.vehicle_id, claim.seq, claim.t, body, compression
            )
        except SignatureError as exc:
            log.info("vehicle %s: %s", claim.vehicle_id, exc)
            raise SignatureError(_refused(claim.vehicle_id)) from None

    def check_read(self, vehicle_id: str, headers: Mapping[str, str], path: str) -> None:
        """A vehicle's signed read of ``path`` (:func:`fcooper.signing.read_headers`): the
        signature of ``vehicle_id``'s key, at a time inside the clock window; else 403 (one
        answer for a forgery, an unknown id and another vehicle's) or 409 ``stale``."""
        claimed = headers.get(HEADERS.vehicle, "")
        key = self.keys.get(vehicle_id) if claimed == vehicle_id else None
        try:
            t = float(headers.get(HEADERS.time, "nan"))
            if key is None or not math.isfinite(t):
                raise SignatureError("no key for the claimed reader, or no time")
            verify_read(key, headers.get(HEADERS.signature, ""), vehicle_id, t, path)
        except (SignatureError, ValueError) as exc:
            log.info("read of %s by %r: %s", path, claimed, exc)
            raise SignatureError(_refused(vehicle_id)) from None
        if self._window is not None and abs(t - self._wall_clock()) > self._window:
            raise StaleError(f"read signed {t - self._wall_clock():+.1f} s from the edge's clock")

    def check(self, claim: Claim) -> None:
        """After the signature: the clock window and the replay check (nothing recorded)."""
        if self._window is not None:
            skew = claim.t - self._wall_clock()
            if abs(skew) > self._window:
                raise StaleError(
                    f"capture time is {skew:+.1f} s from the edge's clock, window "
                    f"{self._window:g} s",
                    HEADERS.time,
                )
        self.replay.check(claim)

    def commit(self, claim: Claim) -> tuple[int, float] | None:
        """Record the frame's seq and time: the same frame is refused from now on. Returns
        what :meth:`rollback` needs."""
        return self.replay.commit(claim)

    def rollback(self, claim: Claim, before: tuple[int, float] | None) -> None:
        """The committed frame was not taken after all (it failed to decode, or disagreed
        with its headers): its seq is free again."""
        self.replay.rollback(claim, before)


def _read_replay(path: Path) -> dict[str, tuple[int, float]]:
    """The replay file's table, or :class:`SignatureError` naming the file."""
    try:
        raw = json.loads(path.read_text())
        table = {str(vid): (int(seq), float(t)) for vid, (seq, t) in raw.items()}
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise SignatureError(f"{path}: not a replay file ({exc})") from None
    if not all(
        _VEHICLE_ID.fullmatch(vid) and 0 <= seq <= MAX_SEQ for vid, (seq, _) in table.items()
    ):
        raise SignatureError(f"{path}: not a replay file (an id or seq out of range)")
    return table


def _refused(vehicle_id: str) -> str:
    """One answer for a forged signature and an unknown vehicle (the log says which)."""
    return (
        f"vehicle {vehicle_id}: the signature does not verify with a key enrolled for this vehicle"
    )
