"""Source locking and the allowlist (SPEC.md §8)."""

import pytest

from cafe.errors import ConfigError
from cafe.io.source_lock import SourceLock

A = ("127.0.0.1", 5000)
A2 = ("127.0.0.1", 5001)  # same host, other port: another sender
B = ("10.0.0.2", 5000)


def test_timeline():
    lock = SourceLock(timeout=1.0)
    events = [
        (0.0, A, True),  # first sender takes the lock
        (0.1, B, False),
        (0.5, A2, False),
        (0.9, A, True),  # refreshes
        (1.8, B, False),  # A silent 0.9 s only
        (1.9, A, True),
        (2.9, B, False),  # exactly the timeout: not yet released
        (2.9001, B, True),  # A silent for longer than 1 s: B takes over
        (3.0, A, False),
        (3.5, B, True),
    ]
    got = [(t, addr, lock.accept(addr, t)) for t, addr, _ in events]
    assert got == events
    assert lock.rejected == 5
    assert lock.locked == B
    assert lock.generation == 2


def test_release():
    lock = SourceLock(timeout=1.0)
    assert lock.accept(A, 0.0)
    lock.release()
    assert lock.accept(B, 0.1) and lock.locked == B


@pytest.mark.parametrize(
    ("allowlist", "addr", "ok"),
    [
        pytest.param([], ("192.168.1.7", 1), True, id="empty-allows-any"),
        pytest.param(["127.0.0.1"], ("127.0.0.1", 1), True, id="exact"),
        pytest.param(["127.0.0.1"], ("127.0.0.2", 1), False, id="other"),
        pytest.param(["192.168.1.0/24"], ("192.168.1.77", 1), True, id="network"),
        pytest.param(["192.168.1.0/24"], ("192.168.2.1", 1), False, id="outside-network"),
        pytest.param(["127.0.0.1"], ("::ffff:127.0.0.1", 1, 0, 0), True, id="v4-mapped"),
        pytest.param(["::1"], ("::1", 1, 0, 0), True, id="ipv6"),
        pytest.param(["127.0.0.1"], ("localhost", 1), False, id="hostname-never-matches"),
    ],
)
def test_allowlist(allowlist, addr, ok):
    lock = SourceLock(allowlist, timeout=1.0)
    assert lock.accept(addr, 0.0) is ok
    assert lock.rejected == (0 if ok else 1)


def test_not_allowlisted_sender_never_takes_the_lock():
    lock = SourceLock(["127.0.0.1"], timeout=1.0)
    assert not lock.accept(B, 0.0)
    assert lock.locked is None
    assert lock.accept(A, 0.1)


@pytest.mark.parametrize("entry", ["localhost", "300.1.1.1", "", "1.2.3.4/99"])
def test_bad_allowlist_entry_is_a_config_error(entry):
    with pytest.raises(ConfigError):
        SourceLock([entry])


def test_bad_timeout():
    with pytest.raises(ConfigError):
        SourceLock(timeout=0)


@pytest.mark.parametrize("addr", [None, (), ("127.0.0.1",), ("127.0.0.1", "x")])
def test_malformed_address_is_rejected(addr):
    lock = SourceLock()
    assert not lock.accept(addr, 0.0)
    assert lock.rejected == 1 and lock.locked is None
