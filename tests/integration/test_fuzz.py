"""A stranger floods every key with hostile messages while a client holds the arm (the short CI run of
``vilc bench fuzz``), and the admission control answers what it refuses."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest
import zenoh

from vilc.protocol import codec, common_pb2, keys, robot_pb2, state_pb2
from vilc.tools import fuzz
from vilc.tools.embedded import EmbeddedServer

MESSAGES = 10_000
SEED = 11
#: server memory growth allowed after the warm-up over the short run [MiB]
RSS_BOUND_MIB = 48.0


@pytest.mark.realtime
@pytest.mark.timeout(240)
def test_ten_thousand_hostile_messages_on_every_key():
    r = fuzz.run(MESSAGES, seed=SEED, rate_hz=1000.0, hostile_window_s=0.0, rss_bound_mib=RSS_BOUND_MIB,
                 log=lambda m: None)
    detail = json.dumps({k: r[k] for k in ("unanswered_per_key", "unanswered_examples", "limits", "rss",
                                            "commander")}, indent=1)
    assert r["crashes"] == 0, r.get("server_log_tail", "")
    assert r["messages"] == MESSAGES
    # every key was hit, with every kind of message
    every = {k for k, _, _ in fuzz.key_table()}
    assert set(r["per_key"]) == every, sorted(every - set(r["per_key"]))
    assert set(r["kinds"]) == {k for k, _ in fuzz.Generator.KINDS}
    # every query answered: with a reply or a refusal, none left to Zenoh's timeout
    assert r["unanswered"] == 0, detail
    assert r["answered"] == r["queries"] > 0.6 * MESSAGES
    assert r["refused"] > 0.1 * r["queries"]  # the hostile ones were refused, not taken
    # the limits held on every tick of the run, read from the server's own history
    lim = r["limits"]
    assert lim["ticks"] >= 0.9 * r["wall_s"] * 1000 * 0.5, detail  # the run's ticks were fetched and checked
    assert lim["missing_ticks"] == 0, detail
    assert (lim["torque_limit"], lim["torque_rate_limit"], lim["joint_limit"]) == (0, 0, 0), detail
    assert r["rss"]["growth_mib"] <= RSS_BOUND_MIB, detail
    assert r["commander"]["skills"] >= 4  # the client kept commanding throughout
    # the client names itself, so the anonymous flood on the history key left it its own share
    assert r["history_fetch_retries"] == 0


@pytest.mark.timeout(180)
def test_hostile_messages_on_a_lockstep_server():
    """The lockstep clock answers on Zenoh's threads at once, and takes a stranger's steps: the same checks."""
    r = fuzz.run(3000, seed=SEED + 1, rate_hz=1000.0, hostile_window_s=0.0, warmup=1000, clock="lockstep",
                 log=lambda m: None)
    detail = json.dumps({k: r[k] for k in ("unanswered_per_key", "unanswered_examples", "limits", "rss")}, indent=1)
    assert r["crashes"] == 0, r.get("server_log_tail", "")
    assert r["per_key"]["sim/step"] > 0 and r["unanswered"] == 0, detail
    assert r["answered"] == r["queries"] and r["refused"] > 0.1 * r["queries"]
    lim = r["limits"]
    assert lim["ticks"] > 1000 and lim["missing_ticks"] == 0, detail
    assert (lim["torque_limit"], lim["torque_rate_limit"], lim["joint_limit"]) == (0, 0, 0), detail
    assert r["rss"]["growth_mib"] <= RSS_BOUND_MIB, detail


@pytest.fixture(scope="module")
def server():
    with EmbeddedServer(clock="realtime") as s:
        conf = keys.session_config(connect=[s.endpoint])
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        time.sleep(0.5)
        yield s, session, keys.Keys("panda")
        session.close()


def _ask(session, key: str, payload: bytes, n: int = 1, timeout: float = 10.0,
         attachment: bytes | None = None) -> list[list[tuple[str, bytes]]]:
    """``n`` queries sent at once (as the client ``attachment`` names); each one's replies as (ok|err, bytes)."""
    answers: list[list] = [[] for _ in range(n)]
    done = threading.Semaphore(0)
    for i in range(n):
        def on_reply(reply, i=i):
            ok = reply.ok is not None
            answers[i].append(("ok" if ok else "err", (reply.ok if ok else reply.err).payload.to_bytes()))
        session.get(key, payload=payload, timeout=timeout, handler=zenoh.handlers.Callback(on_reply, done.release),
                    consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE), attachment=attachment)
    for _ in range(n):
        assert done.acquire(timeout=timeout + 5)
    return answers


@pytest.mark.realtime
def test_a_burst_of_info_queries_is_answered_and_the_excess_refused_with_the_limit(server):
    s, session, k = server
    answers = _ask(session, k.info, b"", n=1000)
    assert all(len(a) == 1 for a in answers)  # every one answered, once
    ok = [a for (a,) in answers if a[0] == "ok"]
    refused = [codec.decode(common_pb2.Refusal, b) for kind, b in (a for (a,) in answers) if kind == "err"]
    # queries that name no sender share half the key's budget: a burst of 100, and 200/s refilled meanwhile
    assert 100 <= len(ok) < 600
    assert len(ok) + len(refused) == 1000
    assert refused[0].reason.startswith("rate limit 200/s per sender on key vilc/panda/info exceeded")
    assert s.alive()


@pytest.mark.realtime
def test_an_empty_history_range_gets_an_empty_batch(server):
    _, session, k = server
    (answer,) = _ask(session, k.history, codec.encode(state_pb2.HistoryRequest(since_seq=2**63)))
    assert len(answer) == 1 and answer[0][0] == "ok"  # was: no reply at all
    assert codec.state_batch_records(answer[0][1]).shape == (0, codec.LAYOUT.size)


@pytest.mark.realtime
def test_a_burst_of_history_queries_is_answered_and_the_excess_refused(server):
    _, session, k = server
    answers = _ask(session, k.history, codec.encode(state_pb2.HistoryRequest(seconds=2.0)), n=150, timeout=30.0)
    assert all(answers)  # every query answered
    served = [a for a in answers if a[-1][0] == "ok"]
    refused = [codec.decode(common_pb2.Refusal, a[-1][1]).reason for a in answers if a[-1][0] == "err"]
    assert len(served) >= 15 and refused  # the sender's share of the budgets passes, the rest is refused
    assert all(r.startswith("rate limit ") and "on key vilc/panda/history exceeded" in r for r in refused), refused
    assert all(codec.state_batch_records(b).shape[0] > 0 for a in served for _, b in a)


@pytest.mark.realtime
def test_a_second_gripper_command_while_one_runs_is_refused_as_busy(server):
    s, session, k = server
    # a commanding client: its id on every request, its lease token held (as vilc.client does)
    me = keys.make_client_id("fuzz-test", os.getpid(), str(session.zid()))
    token = session.liveliness().declare_token(k.lease_token(me))
    me = me.encode()
    far = codec.encode(robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=0.0, speed=0.05)))
    near = codec.encode(robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=0.08, speed=0.05)))
    first: list = []
    done = threading.Event()
    session.get(k.robot_ops, payload=far, timeout=30.0, attachment=me,
                handler=zenoh.handlers.Callback(lambda r: first.append(r.ok.payload.to_bytes()), done.set))
    time.sleep(0.3)  # the first move is under way (0.08 m at 0.05 m/s takes over a second)
    (second,) = _ask(session, k.robot_ops, near, attachment=me)
    assert second[0][0] == "err"
    reply = codec.decode(common_pb2.Refusal, second[0][1])
    assert reply.field == "gripper_move" and "busy with gripper_move" in reply.reason, reply
    assert done.wait(35.0) and first
    assert codec.decode(robot_pb2.RobotReply, first[0]).gripper_width < 0.002  # granted: the fingers closed
    # a speed so slow the move would outlast the gripper's timeout is refused at once (it held the
    # gripper 30 s, and every other command was refused as busy meanwhile)
    crawl = codec.encode(robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=0.04, speed=5e-324)))
    (slow,) = _ask(session, k.robot_ops, crawl, timeout=2.0, attachment=me)
    assert slow[0][0] == "err"
    reply = codec.decode(common_pb2.Refusal, slow[0][1])
    assert reply.field == "gripper_move.speed" and "below the slowest" in reply.reason, reply
    (third,) = _ask(session, k.robot_ops, near, timeout=30.0, attachment=me)  # free again once it ended
    assert third[0][0] == "ok"
    assert s.alive()
    assert np.isfinite(codec.decode(robot_pb2.RobotReply, third[0][1]).gripper_width)
    token.undeclare()
