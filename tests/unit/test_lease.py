"""The commander lease's rules, without a network (server/lease.py)."""

from __future__ import annotations

import time

import pytest

from vilc.protocol import keys, lease_pb2
from vilc.server.errors import Refusal
from vilc.server.lease import MAX_TOKENS, Lease

A = keys.make_client_id("ws1", 101, "a6be424eb31e009851eb904b88720b14")
B = keys.make_client_id("ws2.lab", 202, "b")


@pytest.fixture
def lease():
    events = []
    lz = Lease("panda", lambda e, prev, new: events.append((e, prev and prev.client_id, new and new.client_id)),
               token_grace_s=0.1)
    lz.events = events
    return lz


def test_the_first_commander_takes_the_lease_and_others_are_refused_by_name(lease):
    lease.token(A, True)
    lease.check(A, "skill command")
    lease.check(A, "skill command")  # the holder again: fine, no new event
    assert lease.events == [(lease_pb2.LEASE_ACQUIRED, None, A)]
    with pytest.raises(Refusal) as r:
        lease.check(B, "stream message")
    assert r.value.field == "lease" and "host ws1, pid 101" in r.value.reason and "force=True" in r.value.reason
    with pytest.raises(Refusal, match="no client id"):
        lease.check(None, "skill command")
    assert lease.refused == 2


def test_the_holders_token_going_frees_the_lease_and_reports_it_lost(lease):
    lease.token(A, True)
    lease.check(A, "skill command")
    lease.token(B, False)  # somebody else's token: nothing happens
    assert lease.holder.client_id == A
    lease.token(A, False)
    assert lease.holder is None and lease.events[-1] == (lease_pb2.LEASE_LOST, A, None)
    lease.check(B, "skill command")
    assert lease.holder.client_id == B


def test_a_commander_whose_token_never_comes_loses_the_lease_after_the_grace(lease):
    lease.check(A, "skill command")
    assert lease.holder.client_id == A
    time.sleep(0.3)
    assert lease.holder is None and lease.events[-1] == (lease_pb2.LEASE_LOST, A, None)
    # a token that arrives within the grace keeps it
    lease.check(B, "skill command")
    lease.token(B, True)
    time.sleep(0.3)
    assert lease.holder.client_id == B


def test_take_with_force_and_release(lease):
    lease.token(A, True)
    lease.token(B, True)
    lease.check(A, "skill command")
    ok, reason, holder = lease.take(B, force=False)
    assert not ok and "pid 101" in reason and holder.client_id == A
    ok, _, holder = lease.take(B, force=True)
    assert ok and holder.client_id == B and lease.events[-1] == (lease_pb2.LEASE_TAKEN_OVER, A, B)
    assert lease.release(A) == (False, "this client does not hold the lease")
    assert lease.release(B) == (True, "")
    assert lease.holder is None and lease.events[-1] == (lease_pb2.LEASE_RELEASED, B, None)


def test_a_flood_of_tokens_cannot_grow_the_servers_memory(lease):
    for i in range(MAX_TOKENS * 4):
        lease.token(keys.make_client_id("x", i, f"{i:08x}"), True)
    assert len(lease._tokens) == MAX_TOKENS


def test_the_holders_last_link_closing_frees_the_lease(lease):
    lease.token(A, True)
    lease.check(A, "skill command")
    lease.link_gone("b")  # another session's link
    assert lease.holder.client_id == A
    lease.link_gone("a6be424eb31e009851eb904b88720b14")
    assert lease.holder is None and lease.events[-1] == (lease_pb2.LEASE_LOST, A, None)
    assert A not in lease._tokens


@pytest.mark.parametrize("bad", ["", "a/b.1.00000000", "host.1.", "host.x.00000000", "h*.1.00000000",
                                 "h.1.0000000g", "h.1." + "0" * 33, "h" * 70 + ".1.00000000"])
def test_client_ids_are_checked(bad):
    with pytest.raises(ValueError):
        keys.check_client_id(bad)
    assert keys.Keys("panda").client_of_token(f"vilc/panda/lease/{bad}") is None
