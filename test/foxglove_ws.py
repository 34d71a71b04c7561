"""
A Foxglove WebSocket client of the tests' own: socket + RFC 6455, and a small protobuf reader.

It speaks what the Foxglove app speaks to a foxglove-sdk server (subprotocol
``foxglove.sdk.v1``; the SDK refuses the older ``foxglove.websocket.v1`` name): serverInfo,
advertise and status arrive as JSON text frames; ``subscribe`` / ``unsubscribe`` /
``getParameters`` / ``setParameters`` go as JSON; message data arrive as binary frames of opcode
0x01, subscription id (uint32 LE), log time (uint64 LE) and the payload.  The protobuf reader
decodes a message with the FileDescriptorSet the server advertised as its schema.
"""

import base64
import hashlib
import itertools
import json
import os
import socket
import struct
import threading
import time

SUBPROTOCOL = 'foxglove.sdk.v1'
_GUID = '258EAFA5-E914-47DA-95CA-C5AB0DC85B11'


class FoxgloveClient:
    """One connection; a reader thread keeps what the server sent."""

    def __init__(self, port, host='127.0.0.1', timeout=10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n'
            f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
            f'Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n'.encode())
        head = b''
        while b'\r\n\r\n' not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError(f'handshake closed: {head!r}')
            head += chunk
        lines = head.decode().split('\r\n')
        assert lines[0].startswith('HTTP/1.1 101'), lines[0]
        headers = {k.strip().lower(): v.strip() for k, _, v in
                   (line.partition(':') for line in lines[1:] if line)}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        assert headers['sec-websocket-accept'] == accept
        assert headers['sec-websocket-protocol'] == SUBPROTOCOL
        self.sock.settimeout(None)
        self.server_info = None
        self.channels = {}  # channel id -> advertised channel
        self.messages = {}  # subscription id -> [(log time ns, payload)]
        self.json = []  # every JSON message received
        self.closed = False
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    # -- frames ----------------------------------------------------------------------------
    def send_frame(self, opcode, payload, fin=True):
        """Send one masked frame (clients must mask, RFC 6455 5.3)."""
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([(0x80 if fin else 0) | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack('>H', n)
        else:
            head += bytes([0x80 | 127]) + struct.pack('>Q', n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        with self._lock:
            self.sock.sendall(head + mask + masked)

    def send_json(self, obj):
        self.send_frame(0x1, json.dumps(obj).encode())

    def _exact(self, n):
        data = b''
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError('closed')
            data += chunk
        return data

    def _read(self):
        partial, partial_op = b'', None
        try:
            while True:
                b0, b1 = self._exact(2)
                opcode, n = b0 & 0x0F, b1 & 0x7F
                if n == 126:
                    n = struct.unpack('>H', self._exact(2))[0]
                elif n == 127:
                    n = struct.unpack('>Q', self._exact(8))[0]
                payload = self._exact(n)
                if opcode == 0x8:
                    break
                if opcode == 0x9:
                    self.send_frame(0xA, payload)
                    continue
                if opcode == 0x0:
                    partial += payload
                else:
                    partial, partial_op = payload, opcode
                if b0 & 0x80:
                    self._handle(partial_op, partial)
                    partial = b''
        except (ConnectionError, OSError):
            pass
        self.closed = True

    def _handle(self, opcode, payload):
        if opcode == 0x2:
            if payload[0] == 0x01:
                sub, stamp = struct.unpack_from('<IQ', payload, 1)
                self.messages.setdefault(sub, []).append((stamp, payload[13:]))
            return
        msg = json.loads(payload)
        self.json.append(msg)
        if msg['op'] == 'serverInfo':
            self.server_info = msg
        elif msg['op'] == 'advertise':
            for channel in msg['channels']:
                self.channels[channel['id']] = channel
        elif msg['op'] == 'unadvertise':
            for channel_id in msg['channelIds']:
                self.channels.pop(channel_id, None)

    # -- protocol --------------------------------------------------------------------------
    def channel(self, topic, timeout=10.0):
        """Return the advertised channel of topic (waiting for it)."""
        def find():
            return next((c for c in list(self.channels.values()) if c['topic'] == topic), None)
        channel = wait(find, timeout)
        topics = [c['topic'] for c in self.channels.values()]
        assert channel, f'{topic} not advertised; have {topics}'
        return channel

    def subscribe(self, topic, timeout=10.0):
        """Subscribe to the channel of topic; return (subscription id, channel)."""
        channel = self.channel(topic, timeout)
        sub = next(self._ids)
        self.messages[sub] = []
        self.send_json({'op': 'subscribe',
                        'subscriptions': [{'id': sub, 'channelId': channel['id']}]})
        return sub, channel

    def unsubscribe(self, sub):
        self.send_json({'op': 'unsubscribe', 'subscriptionIds': [sub]})

    def request(self, op, timeout=10.0, **fields):
        """Send a getParameters / setParameters request; return the parameterValues answer."""
        request_id = f'r{next(self._ids)}'
        self.send_json({'op': op, 'id': request_id, **fields})
        answer = wait(lambda: next((m for m in list(self.json) if m.get('op') == 'parameterValues'
                                    and m.get('id') == request_id), None), timeout)
        assert answer, f'no answer to {op}'
        return {p['name']: p.get('value') for p in answer['parameters']}

    def statuses(self):
        return [m for m in list(self.json) if m.get('op') == 'status']

    def close(self):
        """Close as a client should (close frame), then the socket."""
        try:
            self.send_frame(0x8, struct.pack('>H', 1000))
        except OSError:
            pass
        self.sock.close()


def wait(predicate, timeout, step=0.02):
    """Poll predicate until it returns a true value or timeout s pass; return its last value."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > end:
            return value
        time.sleep(step)


# -- protobuf, read with a FileDescriptorSet ---------------------------------------------------
def _varint(data, pos):
    result = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


def _fields(data):
    """Yield (field number, wire type, value) of one protobuf message."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value, pos = data[pos:pos + 8], pos + 8
        elif wire == 2:
            n, pos = _varint(data, pos)
            value, pos = data[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = data[pos:pos + 4], pos + 4
        else:
            raise ValueError(f'unsupported wire type {wire}')
        yield number, wire, value


def _raw(data):
    out = {}
    for number, _, value in _fields(data):
        out.setdefault(number, []).append(value)
    return out


class ProtobufReader:
    """Decode messages of the types a FileDescriptorSet (a protobuf schema) defines."""

    def __init__(self, descriptor_set):
        self.types = {}
        for file_bytes in _raw(descriptor_set).get(1, []):
            file = _raw(file_bytes)
            package = file.get(2, [b''])[0].decode()
            for message in file.get(4, []):
                self._add(f'.{package}' if package else '', message)

    def _add(self, scope, message_bytes):
        message = _raw(message_bytes)
        name = f'{scope}.{message[1][0].decode()}'
        fields = {}
        for field_bytes in message.get(2, []):
            f = _raw(field_bytes)
            fields[f[3][0]] = (f[1][0].decode(), f[5][0], f.get(6, [b''])[0].decode(),
                               f.get(4, [1])[0] == 3)
        self.types[name] = fields
        for nested in message.get(3, []):
            self._add(name, nested)

    def decode(self, type_name, data):
        """Return the message as a dict (repeated fields as lists, absent fields left out)."""
        fields = self.types[type_name if type_name.startswith('.') else '.' + type_name]
        out = {}
        for number, wire, value in _fields(data):
            if number not in fields:
                continue
            name, kind, sub, repeated = fields[number]
            values = self._values(kind, sub, wire, value)
            if repeated:
                out.setdefault(name, []).extend(values)
            else:
                out[name] = values[-1]
        return out

    def _values(self, kind, sub, wire, value):
        if kind == 11:
            return [self.decode(sub, value)]
        if kind == 9:
            return [value.decode()]
        if kind == 12:
            return [bytes(value)]
        if kind in (1, 2) and wire == 2:  # packed doubles or floats
            fmt = '<d' if kind == 1 else '<f'
            return [v for v, in struct.iter_unpack(fmt, value)]
        if kind == 1:
            return [struct.unpack('<d', value)[0]]
        if kind == 2:
            return [struct.unpack('<f', value)[0]]
        if kind == 8:
            return [bool(value)]
        return [value]
