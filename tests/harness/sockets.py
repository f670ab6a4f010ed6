"""What a process has open on the network and in shared memory, read from /proc.

`/proc/<pid>/net/{udp,udp6,tcp,tcp6}` list every socket of the process's network
namespace; the process's own ones are those whose inode appears as ``socket:[inode]``
among the links in ``/proc/<pid>/fd``.
"""
from __future__ import annotations

from dataclasses import dataclass
import ipaddress
import os
import socket
import struct

_TABLES = ('udp', 'udp6', 'tcp', 'tcp6')


@dataclass(frozen=True)
class Bind:
    """One socket of a process: protocol table, local address and port."""

    table: str
    address: str
    port: int

    @property
    def loopback(self) -> bool:
        """True for 127.0.0.0/8 and ::1 (and IPv4-mapped 127/8); 0.0.0.0 and :: are not."""
        ip = ipaddress.ip_address(self.address)
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return ip.is_loopback

    def __str__(self) -> str:
        return f'{self.table} {self.address}:{self.port}'


def _decode_address(hex_address: str) -> str:
    """Kernel hex (host byte order per 32-bit word) to dotted or colon notation."""
    raw = bytes.fromhex(hex_address)
    words = struct.unpack(f'<{len(raw) // 4}I', raw)
    packed = struct.pack(f'>{len(words)}I', *words)
    family = socket.AF_INET if len(packed) == 4 else socket.AF_INET6
    return socket.inet_ntop(family, packed)


def fd_links(pid: int) -> list[str]:
    """Targets of the process's open file descriptors (vanished ones skipped)."""
    folder = f'/proc/{pid}/fd'
    links = []
    for fd in os.listdir(folder):
        try:
            links.append(os.readlink(os.path.join(folder, fd)))
        except OSError:
            continue
    return links


def socket_binds(pid: int) -> list[Bind]:
    """Local addresses of every UDP and TCP socket (IPv4 and IPv6) the process holds."""
    inodes = {link[len('socket:['):-1] for link in fd_links(pid) if link.startswith('socket:[')}
    binds = []
    for table in _TABLES:
        try:
            with open(f'/proc/{pid}/net/{table}') as f:
                rows = f.read().splitlines()[1:]
        except FileNotFoundError:  # no IPv6 in this kernel
            continue
        for row in rows:
            fields = row.split()
            if fields[9] in inodes:
                address, port = fields[1].split(':')
                binds.append(Bind(table, _decode_address(address), int(port, 16)))
    return binds


def shared_memory_files(pid: int) -> list[str]:
    """Fast DDS shared-memory segments, port files and data-sharing pools held open."""
    prefixes = ('/dev/shm/fastrtps_', '/dev/shm/sem.fastrtps_', '/dev/shm/fast_datasharing')
    held = set(fd_links(pid))
    try:
        with open(f'/proc/{pid}/maps') as f:  # segments are mapped, their fds may be closed
            held.update(line.split(maxsplit=5)[5].strip() for line in f
                        if len(line.split(maxsplit=5)) == 6)
    except OSError:
        pass
    return sorted(path for path in held if path.startswith(prefixes))
