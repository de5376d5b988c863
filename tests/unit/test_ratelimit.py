"""Admission control before decoding: token buckets per key and per sender, payload sizes, history cost."""

import pytest

from vilc.protocol import codec, common_pb2, limits
from vilc.server import ratelimit as rl
from vilc.server.errors import Refusal


def frozen() -> float:
    """A clock that stands still: no bucket refills however slow the machine is."""
    return 100.0


def _reason(data: bytes) -> str:
    return codec.decode(common_pb2.Refusal, data).reason


def test_a_bucket_passes_its_burst_then_refills_at_its_rate():
    b = rl.TokenBucket(rate=10.0, burst=3.0)
    t = 50.0  # the first take starts the bucket's clock
    assert [b.take(t) for _ in range(4)] == [True, True, True, False]
    assert not b.take(t + 0.05)  # half a token
    assert b.take(t + 0.11)  # one more token after 1/rate
    assert not b.take(t + 0.11)
    assert [b.take(t + 100.0) for _ in range(4)] == [True, True, True, False]  # never more than the burst


def test_a_key_is_refused_beyond_its_burst_with_the_limit_named():
    now = [100.0]
    adm = rl.Admission("vilc/panda", clock=lambda: now[0])  # time stands still: no refill, however slow the machine
    burst = int(rl.DEFAULT_LIMITS["info"].burst)
    # three senders, each within its share: the key's own bucket refuses
    answers = [adm.check("info", 0, b"abc"[i % 3:i % 3 + 1]) for i in range(burst + 5)]
    assert all(a is None for a in answers[:burst])
    refused = [a for a in answers[burst:] if a is not None]
    assert len(refused) == 5
    assert _reason(refused[0]).startswith("rate limit 400/s on key vilc/panda/info exceeded")
    assert codec.decode(common_pb2.Refusal, refused[0]).field == "rate"
    assert adm.refused_rate == len(refused)
    assert adm.check("skill", 0) is None  # another key has its own bucket
    now[0] += 1.5 / rl.DEFAULT_LIMITS["info"].rate  # a token and a half later: one more passes
    assert adm.check("info", 0, b"d") is None
    assert adm.check("info", 0, b"e") is not None


def test_a_flooding_sender_leaves_the_others_their_share():
    adm = rl.Admission("vilc/panda", clock=frozen)
    share = int(rl.DEFAULT_LIMITS["history"].burst * rl.PER_SENDER_FRACTION)
    flood = [adm.check("history", 0, b"attacker") for _ in range(share + 5)]
    assert all(a is None for a in flood[:share])
    assert "per sender" in _reason(flood[share])
    assert adm.check("history", 0, b"honest") is None  # the key's bucket still has tokens for it
    assert adm.check("history", 0) is None  # and for the queries that name no sender, as one


def test_senders_are_remembered_within_a_bound():
    adm = rl.Admission("vilc/panda", {"skill": rl.Limit(1e6, 1e6)}, clock=frozen)
    for i in range(rl.MAX_SENDERS * 3):
        adm.check("skill", 0, f"id{i}".encode())
    assert len(adm._keys["skill"].senders) == rl.MAX_SENDERS


def test_an_oversized_payload_is_refused_before_decoding():
    adm = rl.Admission("vilc/panda", clock=frozen)
    assert adm.check("sim/reset", limits.MAX_BYTES_SIM_REQUEST) is None
    big = adm.check("sim/reset", limits.MAX_BYTES_SIM_REQUEST + 1)
    assert _reason(big) == f"{limits.MAX_BYTES_SIM_REQUEST + 1} bytes is over the {limits.MAX_BYTES_SIM_REQUEST}-byte " \
                           "limit of vilc/panda/sim/reset"
    assert adm.check("info", rl.INFO_MAX_BYTES + 1) is not None
    assert adm.check("skill", limits.MAX_BYTES_SKILL_COMMAND + 1) is not None
    assert adm.refused_size == 3


def test_history_is_charged_by_the_states_it_asks_for_from_the_senders_share():
    adm = rl.Admission("vilc/panda", clock=frozen)
    cost, unit = rl.DEFAULT_COSTS["history"]
    share = cost.burst * rl.PER_SENDER_FRACTION
    assert share >= 30_000  # one sender may fetch a whole 30 s ring at once
    with pytest.raises(Refusal, match="ask in parts"):
        adm.charge("history", share + 1, b"a")
    adm.charge("history", share, b"a")
    with pytest.raises(Refusal, match="rate limit 6000 states/s per sender on key vilc/panda/history exceeded"):
        adm.charge("history", 1000, b"a")
    adm.charge("history", share, b"b")  # another sender has its own share...
    with pytest.raises(Refusal, match="rate limit 12000 states/s on key vilc/panda/history exceeded"):
        adm.charge("history", 1000, b"c")  # ...and the key's whole budget is spent now
    adm.charge("skill", 1e9)  # no cost budget on other keys


def test_a_vector_of_the_wrong_length_is_refused_before_it_is_copied():
    """A hostile repeated field of 100 000 values cost 2 ms of GIL to list before its length was checked."""
    from vilc.server.skills import validate

    class Huge:  # a repeated field that must not be walked
        def __len__(self):
            return 100_000

        def __iter__(self):
            raise AssertionError("iterated before the length check")

    with pytest.raises(Refusal, match="has 100000 values; expected 7"):
        validate.vector("q", Huge(), 7)


def test_an_empty_history_decodes_to_empty_columns():
    """arm.history() of a range with no ticks raised ValueError (strides) in the client (found by the fuzzer)."""
    import numpy as np

    cols = codec.state_columns(codec.state_batch_records(codec.state_batch(np.zeros((0, codec.LAYOUT.size), np.uint8))))
    assert cols["seq"].shape == (0,) and cols["q"].shape == (0, 7) and cols["O_T_EE"].shape == (0, 16)
