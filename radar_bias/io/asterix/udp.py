"""UDP sockets for live ASTERIX: a receiver that joins a multicast group, and a sender.

``open_receiver(group, port, interface)`` binds a non-blocking UDP socket to ``port``;
when ``group`` is a multicast address (224.0.0.0/4) it binds to the group (so that only
that group's datagrams arrive, as several feeds often share a port) and joins it with
``IP_ADD_MEMBERSHIP`` on ``interface`` (an interface address such as 10.1.2.3, a name
such as eth1 — joined by index with ``ip_mreqn`` — or "" for the system's choice); a
unicast ``group`` (e.g. 127.0.0.1) is simply the local address bound. ``receive(sock)``
drains what is queued, each payload with its arrival time (the receiving clock, UNIX s).

``open_sender(host, port, interface, ttl, loop)`` sets, for a multicast destination,
``IP_MULTICAST_TTL`` (hops; 1 keeps the datagrams on the local network),
``IP_MULTICAST_IF`` (the outgoing interface) and ``IP_MULTICAST_LOOP`` (whether this host's
own receivers get a copy). Both take a ``socket_factory`` so that the options can be
checked without a network (the tests never send to a group).
"""
from __future__ import annotations

import ipaddress
import socket
import struct
import time

from radar_bias.io.asterix.errors import AsterixError

MAX_DATAGRAM = 65535


def parse_endpoint(text: str) -> tuple[str, int]:
    """"GROUP:PORT" (or "HOST:PORT") -> (address, port)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise AsterixError(f"{text!r}: expected ADDRESS:PORT, e.g. 232.1.1.31:21131")
    try:
        port_n = int(port)
        ipaddress.IPv4Address(host)
    except ValueError:
        raise AsterixError(f"{text!r}: expected an IPv4 address and a port number") from None
    if not 0 < port_n < 65536:
        raise AsterixError(f"{text!r}: port must be 1..65535")
    return host, port_n


def is_multicast(address: str) -> bool:
    try:
        return ipaddress.IPv4Address(address).is_multicast
    except ValueError:
        return False


def membership_request(group: str, interface: str = "") -> tuple[int, bytes]:
    """(option, value) for IP_ADD_MEMBERSHIP / IP_DROP_MEMBERSHIP: ``ip_mreq`` (group,
    interface address) or, for an interface name, ``ip_mreqn`` (group, any, index)."""
    g = socket.inet_aton(group)
    if not interface:
        return socket.IP_ADD_MEMBERSHIP, g + socket.inet_aton("0.0.0.0")
    try:
        return socket.IP_ADD_MEMBERSHIP, g + socket.inet_aton(str(ipaddress.IPv4Address(interface)))
    except ValueError:
        pass
    try:
        index = socket.if_nametoindex(interface)
    except OSError:
        raise AsterixError(f"interface {interface!r}: neither an IPv4 address nor an interface name") from None
    return socket.IP_ADD_MEMBERSHIP, g + socket.inet_aton("0.0.0.0") + struct.pack("@i", index)


def open_receiver(group: str, port: int, interface: str = "", rcvbuf_bytes: int = 4 << 20,
                  socket_factory=socket.socket):
    """Bound, non-blocking UDP socket (module docstring); joined to ``group`` if multicast."""
    sock = socket_factory(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        if rcvbuf_bytes:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
        multicast = is_multicast(group)
        sock.bind((group if group else "0.0.0.0", int(port)))
        if multicast:
            option, value = membership_request(group, interface)
            sock.setsockopt(socket.IPPROTO_IP, option, value)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise AsterixError(f"cannot listen on {group or '0.0.0.0'}:{port}"
                           f"{' via ' + interface if interface else ''}: {exc}") from None
    return sock


def receive(sock, max_datagrams: int = 10_000) -> list:
    """[(payload, arrival UNIX s)] of the datagrams queued on ``sock`` (non-blocking)."""
    out = []
    for _ in range(max_datagrams):
        try:
            payload = sock.recv(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            break
        out.append((payload, time.time()))
    return out


def open_sender(host: str, port: int, interface: str = "", ttl: int = 1, loop: bool = False,
                socket_factory=socket.socket):
    """UDP socket for sending to (host, port), with the multicast options where the
    destination is a group. Returns (socket, destination)."""
    if not 0 <= int(ttl) <= 255:
        raise AsterixError("ttl must be 0..255")
    sock = socket_factory(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        if is_multicast(host):
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, int(ttl))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1 if loop else 0)
            if interface:
                try:
                    addr = str(ipaddress.IPv4Address(interface))
                except ValueError:
                    raise AsterixError(f"interface {interface!r}: give the interface's IPv4 address "
                                       "for sending") from None
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(addr))
    except OSError as exc:
        sock.close()
        raise AsterixError(f"cannot set up sending to {host}:{port}: {exc}") from None
    return sock, (host, int(port))


def datagrams_of_blocks(blocks, max_bytes: int = 1400) -> list:
    """Concatenate whole data blocks into datagrams of at most ``max_bytes`` (a block
    larger than that goes alone)."""
    out, cur = [], b""
    for b in blocks:
        if cur and len(cur) + len(b) > max_bytes:
            out.append(cur)
            cur = b""
        cur += b
    if cur:
        out.append(cur)
    return out
