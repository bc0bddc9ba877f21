"""The gateway's WebSocket front (``nodes/fox_relay.py``) in front of a bare foxglove-sdk
server: negotiation, the close handshake, messages on channels a client never advertised, and
malformed frames that must not cost the client its connection."""
from __future__ import annotations

import json

import pytest

foxglove = pytest.importorskip('foxglove')

from backhoe_dob.nodes.fox_relay import Relay, choose_subprotocol  # noqa: E402


def test_the_newest_offered_subprotocol_is_chosen_and_a_foreign_offer_refused():
    assert choose_subprotocol(['foxglove.websocket.v1', 'foxglove.sdk.v1']) == 'foxglove.sdk.v1'
    assert choose_subprotocol(['foxglove.websocket.v1']) == 'foxglove.websocket.v1'
    assert choose_subprotocol([]) is None
    with pytest.raises(ValueError, match='offer foxglove.sdk.v1 or foxglove.websocket.v1'):
        choose_subprotocol(['mqtt'])


@pytest.fixture
def relay():
    from foxglove.websocket import Capability
    ctx = foxglove.Context()
    server = foxglove.start_server(name='t', host='127.0.0.1', port=0, context=ctx,
                                   capabilities=[Capability.ClientPublish],
                                   supported_encodings=['json'])
    events = []
    front = Relay('127.0.0.1', 0, server.port, lambda kind, detail: events.append((kind, detail)),
                  encodings=['json'])
    try:
        yield front, events
    finally:
        front.stop()
        server.stop()


def test_malformed_frames_keep_the_connection_and_unknown_channels_are_reported(relay):
    from websockets.sync.client import connect
    front, events = relay
    with connect(f'ws://127.0.0.1:{front.port}', subprotocols=['foxglove.websocket.v1'],
                 open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))['op'] == 'serverInfo'
        for frame in ('not json', '[1, 2]', '{"op": "advertise", "channels": 5}',
                      '{"op": "unadvertise", "channelIds": "x"}', b'\xff', b'\x01\x00'):
            ws.send(frame)
        ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': 7, 'topic': '/t', 'encoding': 'json', 'schemaName': 's'},
            {'id': 8, 'topic': '/u', 'encoding': 'protobuf', 'schemaName': 's'}]}))
        ws.send(b'\x01' + (7).to_bytes(4, 'little') + b'{}')   # advertised: passed on
        ws.send(b'\x01' + (8).to_bytes(4, 'little') + b'{}')   # an encoding not served
        ws.send(b'\x01' + (9).to_bytes(4, 'little') + b'{}')   # never advertised
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': []}))
        ws.ping().wait(10)  # the connection is still up after all of it
    assert ws.close_code == 1000
    reported = [d for k, d in events if k == 'message']
    assert len(reported) == 2 and 'channel 8' in reported[0] and 'channel 9' in reported[1]
    assert [k for k, _ in events].count('open') == 1
