"""The XCP-on-Ethernet slave beside the live session (`hilbench serve --xcp PORT`): TCP and UDP on one
port, on a thread with its own event loop, so that masters never hold up the session. Commands of each
connection are answered in order (protocol.Connection); the DAQ pump takes the session's rows from the
feed's bounded queue and sends each running list's DTOs."""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import queue
import socket
import threading

import numpy as np

from server.errors import UserInputError
from server.service.session import Session
from server.xcp.a2l import a2l_text
from server.xcp.daq import event_occurrences
from server.xcp.description import description_of_truck
from server.xcp.ecu import XcpEcu
from server.xcp.feed import RowFeed, RunView
from server.xcp.memory import FLOAT64, MemoryMap
from server.xcp.protocol import Connection
from server.xcp.transport import BAD_FRAME, Link, read_frame, split_datagram

log = logging.getLogger("hilbench.xcp")

# the DAQ sender's wake-ups: every one asks the session thread for the GIL, so DTOs leave in batches, at most
# PUMP_BUSY_S after their task, rather than one wake-up per task (timestamps are the tasks' own)
PUMP_IDLE_S = 0.05
PUMP_BUSY_S = 0.02
MAX_UDP_PEERS = 32
MAX_UDP_BACKLOG = 256  # packets of one UDP master waiting for their answers; beyond, they are dropped
START_TIMEOUT_S = 10.0


def _default_view() -> RunView:
    description = description_of_truck()
    return RunView(None, description, MemoryMap(description))


class XcpServer:
    """See the module docstring. `start()` binds (or raises OSError), `stop()` ends it and its
    connections; the session keeps running either way."""

    def __init__(self, session: Session, host: str, port: int) -> None:
        self.session, self.host, self.port = session, host, port
        self.feed = RowFeed()
        self._builder = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hilbench-xcp-a2l")
        self.ecu = XcpEcu(session, self.feed, self._builder.submit(_default_view))
        self.links: dict[Connection, Link] = {}
        self._a2l: tuple[str | None, str, bytes] | None = None
        self._previous: tuple[str, np.ndarray] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._tcp_writers: set[asyncio.StreamWriter] = set()
        self._thread = threading.Thread(target=self._main, name="hilbench-xcp", daemon=True)

    # --- from the owner's thread ---------------------------------------------------------------------
    def start(self) -> XcpServer:
        self.session.row_listeners.append(self.feed)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S) or self._error is not None:
            self.stop()
            raise OSError(f"XCP server could not listen on {self.host}:{self.port}: {self._error}")
        return self

    def stop(self) -> None:
        if self.feed in self.session.row_listeners:
            self.session.row_listeners.remove(self.feed)
        if self._loop is not None and self._stopped is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread.is_alive():
            self._thread.join(START_TIMEOUT_S)
        self._builder.shutdown(wait=False, cancel_futures=True)

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # --- the thread -------------------------------------------------------------------------------------
    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # bind failures are reported by start()
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        tcp = await asyncio.start_server(self._serve_tcp, self.host, self.port)
        udp, _ = await self._loop.create_datagram_endpoint(lambda: UdpEndpoint(self), local_addr=(self.host,
                                                                                                   self.port))
        self._ready.set()
        pump = asyncio.create_task(self._pump())
        try:
            await self._stopped.wait()
        finally:
            pump.cancel()
            udp.close()
            tcp.close()
            for link_writer in list(self._tcp_writers):
                link_writer.close()
            await tcp.wait_closed()

    def connection(self, label: str) -> Connection:
        """A master's connection, a client of the session's lease with an id the server issued (its public
        name `label-N`), as an HTTP client's."""
        client, _ = self.ecu.session.lease.register(label)
        return Connection(self.ecu, client, self.a2l, self._connections_changed)

    async def a2l(self) -> tuple[str, bytes]:
        """The present run's A2L (name, text), made once per run."""
        view = await self.ecu.view()
        if self._a2l is None or self._a2l[0] != view.run_id:
            text = a2l_text(view.description, host=self.host, port=self.port).encode("ascii", "replace")
            self._a2l = (view.run_id, view.description.name, text)
        return self._a2l[1], self._a2l[2]

    def _connections_changed(self) -> None:
        attached = any(c.connected for c in self.links)
        if attached and not self.feed.attached:
            self.feed.params = None  # the copy kept from an earlier master is stale
        self.feed.attached = attached
        self.feed.daq_active = any(c.daq.running for c in self.links)

    async def _serve_tcp(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = self.connection("xcp-tcp")
        link = Link(writer.write, writer.transport.get_write_buffer_size)
        self.links[conn] = link
        self._tcp_writers.add(writer)
        try:
            while True:
                try:
                    packet = await read_frame(reader)
                except (asyncio.IncompleteReadError, ConnectionError):
                    return
                answer = await conn.handle(packet)
                if answer is not None:
                    link.send(answer)
        finally:
            self.links.pop(conn, None)
            self._tcp_writers.discard(writer)
            conn.close()
            self.ecu.session.lease.forget(conn.client)
            writer.close()

    # --- DAQ ---------------------------------------------------------------------------------------------
    async def _pump(self) -> None:
        """Drain the feed's rows and send every running list's DTOs (sleeping less while DAQ runs)."""
        while True:
            await asyncio.sleep(PUMP_BUSY_S if self.feed.daq_active else PUMP_IDLE_S)
            while True:
                try:
                    run_id, rows = self.feed.batches.get_nowait()
                except queue.Empty:
                    break
                try:
                    self._sample(run_id, rows)
                except Exception:  # the pump goes on for the other masters and the next rows
                    log.exception("XCP DAQ sampling failed")

    def _sample(self, run_id: str, rows: np.ndarray) -> None:
        view = self.feed.view
        if view is None or view.run_id != run_id:
            return
        names = view.description.signals
        previous = self._previous[1] if self._previous and self._previous[0] == run_id else None
        crank = names.index("crank_angle_deg") if "crank_angle_deg" in names else -1
        occurrences = event_occurrences(rows, previous, view.task_s, crank, view.description.firing_tdc_deg)
        self._previous = (run_id, rows[-1].copy())
        row_bytes = rows.astype(FLOAT64).view(np.uint8).reshape(rows.shape[0], -1)
        for conn, link in list(self.links.items()):
            if not conn.daq.running:
                continue
            if conn.daq.widest_offset() >= row_bytes.shape[1]:  # a run of fewer signals than its set-up
                conn.daq.synch(0)
                self._connections_changed()
                continue
            link.send_dtos(conn.daq.sample(row_bytes, occurrences))


class UdpEndpoint(asyncio.DatagramProtocol):
    """XCP on UDP: a connection per master's address, its packets answered in order by a task of its own."""

    def __init__(self, server: XcpServer) -> None:
        self.server = server
        self.peers: dict[tuple, tuple[Connection, asyncio.Queue, asyncio.Task]] = {}
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        peer = self.peers.get(addr)
        if peer is None:
            peer = self._add_peer(addr)
        for packet in split_datagram(data):
            if not peer[1].full():  # a flood is dropped, as a UDP network would drop it
                peer[1].put_nowait(packet)

    def _add_peer(self, addr) -> tuple[Connection, asyncio.Queue, asyncio.Task]:
        if len(self.peers) >= MAX_UDP_PEERS:  # forget masters that are not connected
            for old in [a for a, (c, _) in self.peers.items() if not c.connected]:
                self._drop(old)
        conn = self.server.connection("xcp-udp")
        self.server.links[conn] = Link(lambda frame: self.transport.sendto(frame, addr))
        packets: asyncio.Queue = asyncio.Queue(MAX_UDP_BACKLOG)
        task = asyncio.get_running_loop().create_task(self._answer(conn, packets))
        self.peers[addr] = (conn, packets, task)
        return self.peers[addr]

    def _drop(self, addr) -> None:
        conn, _, task = self.peers.pop(addr)
        task.cancel()
        self.server.links.pop(conn, None)
        self.server.ecu.session.lease.forget(conn.client)

    async def _answer(self, conn: Connection, packets: asyncio.Queue) -> None:
        while True:
            packet = await packets.get()
            answer = BAD_FRAME if packet is None else await conn.handle(packet)
            link = self.server.links.get(conn)
            if answer is not None and link is not None:
                link.send(answer)


def check_port_free(host: str, port: int) -> None:
    """A UserInputError naming `--xcp` if TCP or UDP `port` on `host` is taken (before the service starts,
    rather than a failed start-up)."""
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as probe:
            try:
                probe.bind((host, port))
            except OSError as exc:
                raise UserInputError(f"--xcp {port}: {host}:{port} is taken ({exc.strerror}); choose another "
                                     "port") from exc


def start_xcp(config, session: Session) -> XcpServer | None:
    """The XCP slave of a service config (`xcp_port`, on `xcp_bind`), started; None without a port."""
    if config.xcp_port is None:
        return None
    server = XcpServer(session, config.xcp_bind, config.xcp_port).start()
    log.info("XCP on Ethernet (TCP and UDP) at %s; the A2L by GET_ID or `hilbench a2l --port %d`",
                server.address, config.xcp_port)
    return server
