"""Network elements between the bench's processes, for fault campaigns: the radio between the
vehicle and the app (a UDP relay that drops a share of the packets or cuts the link), and the
network between the bridge and the app (a TCP relay that can stop carrying bytes, as a cable
pulled and plugged back: the connections stay open, nothing flows meanwhile).

Both run in threads of the process that owns them (the campaign), not in the app.
"""

from __future__ import annotations

import random
import selectors
import socket
import threading


class UdpRelay:
    """Vehicle (``slung sim --mavlink-port PORT``: :attr:`port`) <-> app (its MAVSDK ``udpin``
    port). ``loss`` is the probability each packet is dropped, either way; ``cut`` drops all;
    ``cut_up`` only the app's packets (the vehicle stops getting setpoints, the app still hears
    it), ``cut_down`` only the vehicle's. ``vehicle_port``: the port the vehicle sends to, when
    the vehicle's is fixed (a real PX4 sends its offboard link to 14540 + instance); 0: any."""

    def __init__(self, app_port: int, *, seed: int = 0, vehicle_port: int = 0):
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", vehicle_port))
        self.port = self.vehicle_side.getsockname()[1]
        self.app_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.app_side.bind(("127.0.0.1", 0))
        self.app_addr = ("127.0.0.1", app_port)
        self.vehicle_addr = None
        self.loss = 0.0
        self.cut = threading.Event()
        self.cut_up = threading.Event()
        self.cut_down = threading.Event()
        self.passed = self.dropped = 0
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()

    def _drop(self, one_way: threading.Event) -> bool:
        if self.cut.is_set() or one_way.is_set() or (self.loss > 0.0 and self._rng.random() < self.loss):
            self.dropped += 1
            return True
        self.passed += 1
        return False

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.vehicle_side, selectors.EVENT_READ)
        sel.register(self.app_side, selectors.EVENT_READ)
        while not self._stop.is_set():
            for key, _ in sel.select(0.1):
                try:
                    data, addr = key.fileobj.recvfrom(65536)
                except OSError:
                    continue
                try:
                    if key.fileobj is self.vehicle_side:
                        self.vehicle_addr = addr
                        if not self._drop(self.cut_down):
                            self.app_side.sendto(data, self.app_addr)
                    elif self.vehicle_addr is not None and not self._drop(self.cut_up):
                        self._to_vehicle(data, addr)
                        self.vehicle_side.sendto(data, self.vehicle_addr)
                except OSError:
                    pass  # the other end is not there (yet): a radio drops it too
        sel.close()

    def _to_vehicle(self, data: bytes, addr) -> None:
        """Each app -> vehicle datagram that is forwarded, just before it is (a hook: nothing here)."""

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle_side.close()
        self.app_side.close()


class TcpRelay:
    """Listens on :attr:`port` of 127.0.0.1 and carries each connection to ``target``;
    while :attr:`cut` is set no byte moves either way (the sockets stay open)."""

    def __init__(self, target: tuple[str, int]):
        self.target = target
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(8)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.cut = threading.Event()
        self.connections = 0
        self._pairs: dict[socket.socket, socket.socket] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tcp-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.listener, selectors.EVENT_READ)
        registered: set = set()
        while not self._stop.is_set():
            # while cut, the connections are not read: the kernel buffers fill, TCP holds the rest
            want = set() if self.cut.is_set() else set(self._pairs)
            for s in registered - want:
                sel.unregister(s)
            for s in want - registered:
                sel.register(s, selectors.EVENT_READ)
            registered = want
            for key, _ in sel.select(0.05):
                s = key.fileobj
                if s is self.listener:
                    try:
                        a, _ = self.listener.accept()
                        b = socket.create_connection(self.target, timeout=2.0)
                    except OSError:
                        continue
                    for x in (a, b):
                        x.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        x.setblocking(True)
                    self._pairs[a], self._pairs[b] = b, a
                    self.connections += 1
                    continue
                if s not in self._pairs:
                    continue
                try:
                    data = s.recv(65536)
                    if data:
                        self._pairs[s].sendall(data)
                except OSError:
                    data = b""
                if not data:
                    other = self._pairs.pop(s, None)
                    self._pairs.pop(other, None)
                    for x in (s, other):
                        if x is None:
                            continue
                        if x in registered:
                            sel.unregister(x)
                            registered.discard(x)
                        x.close()
        sel.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in list(self._pairs):
            s.close()
        self.listener.close()
