"""The live Foxglove view, read by a real WebSocket client speaking the Foxglove protocol."""

from __future__ import annotations

import io
import json

import pytest
from _io_helpers import smooth_trial
from _ws_client import WebSocketClient, foxglove_message, foxglove_subscribe

from revertive.exceptions import ValidationError
from revertive.introspection.alarms import AlarmTracker
from revertive.io.live_view import LiveView, parse_address
from revertive.io.stream import StreamMonitor, parse_sample, verdict_dict


def test_parse_address():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:0") == ("::1", 0)
    for bad in ("http", "70000", ":80", "host:"):
        with pytest.raises(ValidationError, match="expected PORT or HOST:PORT"):
            parse_address(bad)


def test_live_view_publishes_a_session_to_a_websocket_client(small_library):
    library, _, _ = small_library
    rec = smooth_trial(18)
    rec.X[90:100] += 3.0
    lines = [json.dumps({"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])})
             for i in range(len(rec))]
    with LiveView(port=0) as view:
        assert view.host == "127.0.0.1"
        client = WebSocketClient("127.0.0.1", view.port, "foxglove.sdk.v1")
        subs = foxglove_subscribe(client, ["/introspection/verdict", "/introspection/alarm"])
        stream = StreamMonitor(library.monitor(), alarms=AlarmTracker(), observers=[view])
        client.sock.settimeout(0.05)
        received, sent_verdicts, sent_alarms = [], [], []
        n_pushed = 0
        for line in lines:  # samples go out until the server has the subscription
            n_pushed += 1
            for _, v, events in stream.push(parse_sample(line)):
                sent_verdicts.append(verdict_dict(v))
                sent_alarms += [e.kind.value for e in events]
            try:
                received.append(foxglove_message(client))
                break
            except TimeoutError:
                continue
        assert received, "no message reached the subscribed client"
        out = io.StringIO()
        stream.run_jsonl(lines[n_pushed:], out)
        rows = [json.loads(r) for r in out.getvalue().splitlines()]
        sent_verdicts += [r for r in rows if "anomalous" in r]
        sent_alarms += [r["alarm"] for r in rows if "alarm" in r]
        client.sock.settimeout(10)
        last_t = sent_verdicts[-1]["t"]

        def complete() -> bool:
            topics = [(subs[sub], m.get("t")) for sub, _, m in received]
            return (("/introspection/verdict", last_t) in topics
                    and sum(t == "/introspection/alarm" for t, _ in topics) == len(sent_alarms))

        while not complete():
            received.append(foxglove_message(client))
        client.close()
    verdicts = [m for sub, _, m in received if subs[sub] == "/introspection/verdict"]
    alarms = [m["kind"] for sub, _, m in received if subs[sub] == "/introspection/alarm"]
    assert len(sent_alarms) >= 2 and alarms == sent_alarms
    assert len(verdicts) >= len(lines) - n_pushed  # every sample after the subscription
    assert [{key: m[key] for key in sent_verdicts[0]} for m in verdicts] == \
        sent_verdicts[-len(verdicts):]
    assert all(ns == round(m["t"] * 1e9) for _, ns, m in received)  # log time: the sample's t
