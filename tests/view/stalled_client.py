"""A Foxglove WebSocket viewer that subscribes to every channel and then stops reading, with
a small receive buffer, so the view's outbox for it fills: for tests/online/view.rs.
Standard library only (the protocol client in client.mjs cannot shrink its socket buffer).
It prints "subscribed N" once subscribed, then holds the connection for SECONDS.
Usage: python3 stalled_client.py PORT SECONDS"""

import json
import os
import socket
import struct
import sys
import time

port, seconds = int(sys.argv[1]), float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
s.settimeout(20)
s.connect(("127.0.0.1", port))
key = "dGhlIHNhbXBsZSBub25jZQ=="
s.sendall(
    (
        f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    ).encode()
)
buf = b""
while b"\r\n\r\n" not in buf:
    buf += s.recv(4096)
head, buf = buf.split(b"\r\n\r\n", 1)
assert head.startswith(b"HTTP/1.1 101"), head


def frame():
    """The next frame from the server (unmasked): (opcode, payload)."""
    global buf
    while True:
        if len(buf) >= 2:
            n, at = buf[1] & 0x7F, 2
            if n == 126 and len(buf) >= 4:
                n, at = struct.unpack(">H", buf[2:4])[0], 4
            elif n == 127 and len(buf) >= 10:
                n, at = struct.unpack(">Q", buf[2:10])[0], 10
            if n < 126 or at > 2:
                if len(buf) >= at + n:
                    op, payload, buf = buf[0] & 0x0F, buf[at : at + n], buf[at + n :]
                    return op, payload
        buf += s.recv(65536)


def send_text(text):
    """One masked text frame, as a client must send."""
    data, mask = text.encode(), os.urandom(4)
    n = len(data)
    head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


channels = []
while not channels:
    op, payload = frame()
    if op == 1:
        msg = json.loads(payload)
        if msg.get("op") == "advertise":
            channels = [c["id"] for c in msg["channels"]]
send_text(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c} for k, c in enumerate(channels)]}))
print(f"subscribed {len(channels)}", flush=True)
time.sleep(seconds)
s.close()
