"""Headers, enrolled keys, replay order: the checks made before a body is decompressed."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge_server.auth import Authenticator, Claim, KeyRing, ReplayGuard, enroll, read_claim
from edge_server.errors import HeaderError, ReplayError, StaleError, UnsignedError
from edge_server.settings import EdgeSettings
from fcooper.errors import SignatureError
from fcooper.signing import HEADERS, generate_keys

GOOD = {HEADERS.vehicle: "car0", HEADERS.seq: "7", HEADERS.time: "1.25", HEADERS.signature: "x"}


def test_read_claim() -> None:
    assert read_claim(GOOD, signed=True) == Claim("car0", 7, 1.25, "x")
    unsigned = {k: v for k, v in GOOD.items() if k != HEADERS.signature}
    assert read_claim(unsigned, signed=False).signature is None
    with pytest.raises(UnsignedError, match=HEADERS.signature):
        read_claim(unsigned, signed=True)
    for name, value in [
        (HEADERS.vehicle, "car/../0"),
        (HEADERS.seq, "1e3"),
        (HEADERS.seq, "٣"),  # a digit, but not an ASCII one
        (HEADERS.seq, str(1 << 64)),
        (HEADERS.time, "inf"),
        (HEADERS.time, "soon"),
    ]:
        with pytest.raises(HeaderError) as info:
            read_claim(GOOD | {name: value}, signed=True)
        assert info.value.field == name


def test_keys_enrol_and_are_found_without_a_restart(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car0")
    (tmp_path / "keys").mkdir()
    ring = KeyRing(tmp_path / "keys")
    assert ring.get("car0") is None
    target = enroll(tmp_path / "keys", "car0", pair.public)
    assert target.name == "car0.pub" and ring.get("car0") is not None and len(ring) == 1
    with pytest.raises(SignatureError, match="not a PEM"):
        enroll(tmp_path / "keys", "car1", pair.private)  # the private key is never enrolled
    with pytest.raises(SignatureError, match="vehicle id"):
        enroll(tmp_path / "keys", "../car1", pair.public)
    with pytest.raises(SignatureError, match="does not exist"):
        KeyRing(tmp_path / "nowhere")


def test_replay_guard_orders_seq_and_time() -> None:
    guard = ReplayGuard(max_entries=2)
    guard.commit(Claim("car0", 5, 10.0, None))
    for seq, t in ((5, 11.0), (4, 11.0), (6, 9.5)):
        with pytest.raises(ReplayError):
            guard.check(Claim("car0", seq, t, None))
    guard.commit(Claim("car0", 6, 10.0, None))  # the same capture time again is fine
    guard.commit(Claim("car1", 0, 0.0, None))
    guard.commit(Claim("car2", 0, 0.0, None))  # past max_entries: the oldest (car0) goes
    guard.check(Claim("car0", 0, 0.0, None))


def test_replay_state_survives_in_its_file(tmp_path: Path) -> None:
    path = tmp_path / "replay.json"
    guard = ReplayGuard(path=path)
    guard.save()  # nothing changed: nothing written
    assert not path.exists()
    before = guard.commit(Claim("car0", 5, 10.0, None))
    guard.rollback(Claim("car0", 5, 10.0, None), before)  # not taken after all: seq 5 free
    guard.commit(Claim("car0", 5, 10.0, None))
    guard.save()
    again = ReplayGuard(path=path)  # the edge restarted
    with pytest.raises(ReplayError):
        again.check(Claim("car0", 5, 10.0, None))
    again.check(Claim("car0", 6, 11.0, None))
    path.write_text('{"car0": [5]}')
    with pytest.raises(SignatureError, match=r"replay\.json: not a replay file"):
        ReplayGuard(path=path)


def test_the_clock_window_is_on_by_default() -> None:
    now = 1_700_000_000.0
    auth = Authenticator(
        KeyRing(None), ReplayGuard(), allow_unsigned=True, clock_window=30.0, wall_clock=lambda: now
    )
    auth.check(Claim("car0", 1, now - 29.0, None))
    with pytest.raises(StaleError):
        auth.check(Claim("car0", 1, now - 31.0, None))  # a frame recorded long ago
    assert EdgeSettings(allow_unsigned=True).clock_window == 30.0


def test_a_damaged_key_file_tells_the_client_nothing(tmp_path: Path) -> None:
    ring = KeyRing(tmp_path)
    (tmp_path / "car7.pub").write_text("-----BEGIN PUBLIC KEY-----\nnot a key\n")
    assert ring.get("car7") is None  # logged for the operator; answered as a forgery
