"""Fuzzing the SoPC register protocol (the bridge's lwIP-style TCP socket of Section 4.2).

Two layers: the frame handler (omniguide_core.sopc.protocol.handle_request) takes 5 000 hypothesis
inputs and 100 000 seeded ones of the same two shapes (hypothesis costs ~2.7 ms an example here, the
handler ~0.06 ms: 100 000 hypothesis examples were 4-6 minutes of the suite), and must answer every
one with a well-formed 9-byte response carrying a documented code;
the socket server (omniguide_fpga_bridge.register_server) takes malformed frames, split
frames, half-open connections and more clients than it admits, and must neither crash nor hang:
over loopback, and across a link between emulated hosts (the server in one network namespace
bound to its address, the clients in another; a third is off the allow-list). The link needs
root: without it those cases fail with the set-up they lack, they are not skipped.
"""
from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import random
import socket
import struct
import threading
import time
from typing import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omniguide_cli import hosts
from omniguide_core.sopc.client_allow_list import ClientAllowList
from omniguide_core.sopc.protocol import (
    MAGIC,
    OP_READ,
    OP_WRITE,
    RESPONSE_LENGTH,
    Request,
    decode_response,
    encode_request,
    handle_request,
)
from omniguide_core.sopc.registers import ErrorCode, RegisterMap
from omniguide_fpga_bridge.register_server import RegisterServer

DOCUMENTED_CODES = {int(c) for c in ErrorCode}
OFFSETS = [r.offset for r in RegisterMap().registers]
NEAR_VALID_OPS = (OP_READ, OP_WRITE, 0, 3, 0x81, 0xFF)
NEAR_VALID_MAGICS = (MAGIC, b"OX", b"\x00\x00", b"GO")


def near_valid_frames():
    """Frames that are right in most fields and wrong in one: where parsers break."""
    op = st.sampled_from(NEAR_VALID_OPS)
    offset = st.one_of(st.sampled_from(OFFSETS), st.integers(0, 0x100), st.integers(0, 2**32 - 1))
    value = st.integers(0, 2**32 - 1)
    magic = st.sampled_from(NEAR_VALID_MAGICS)
    tail = st.binary(max_size=3)
    return st.builds(lambda m, o, s, off, v, t, cut: (m + struct.pack("<BBII", o, s, off, v) + t)[:cut],
                     magic, op, st.integers(0, 255), offset, value, tail, st.integers(0, 16))


HYPOTHESIS_FRAMES = 5_000
SEEDED_FRAMES = 100_000
SEEDED_FRAMES_SEED = 20261224


def seeded_frames(count: int, seed: int):
    """``count`` frames drawn as the hypothesis strategy draws them, half raw bytes (0-24) and
    half near-valid, from a seeded generator: the bulk of the fuzzing without hypothesis's cost."""
    rng = random.Random(seed)
    for i in range(count):
        if i % 2 == 0:
            yield rng.randbytes(rng.randint(0, 24))
            continue
        offset = rng.choice((rng.choice(OFFSETS), rng.randint(0, 0x100), rng.randint(0, 2**32 - 1)))
        frame = (rng.choice(NEAR_VALID_MAGICS) + struct.pack("<BBII", rng.choice(NEAR_VALID_OPS), rng.randint(0, 255),
                                                             offset, rng.randint(0, 2**32 - 1))
                 + rng.randbytes(rng.randint(0, 3)))
        yield frame[:rng.randint(0, 16)]


def check_answer(frame: bytes, answered: collections.Counter) -> None:
    """The handler's answer to one frame: well-formed, a documented code, OK only for a well-formed frame."""
    registers = RegisterMap()
    response = handle_request(registers, frame)
    assert len(response) == RESPONSE_LENGTH and response[:2] == MAGIC
    status = response[4]
    assert status in DOCUMENTED_CODES
    if status == ErrorCode.OK:
        # only a well-formed frame is ever answered OK
        assert frame[:2] == MAGIC and len(frame) == (8 if frame[2] == OP_READ else 12)
    answered[ErrorCode(status).name] += 1


@settings(max_examples=HYPOTHESIS_FRAMES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(frame=st.one_of(st.binary(max_size=24), near_valid_frames()))
def answer_every_frame(frame, answered: collections.Counter):
    check_answer(frame, answered)


def test_every_frame_gets_a_documented_answer():
    by_hypothesis, seeded = collections.Counter(), collections.Counter()
    answer_every_frame(answered=by_hypothesis)
    for frame in seeded_frames(SEEDED_FRAMES, SEEDED_FRAMES_SEED):
        check_answer(frame, seeded)
    print(f"[protocol] {sum(by_hypothesis.values())} hypothesis and {sum(seeded.values())} seeded fuzzed frames, "
          f"each answered with a documented code: {dict(by_hypothesis.most_common())}, {dict(seeded.most_common())}")
    assert sum(by_hypothesis.values()) >= HYPOTHESIS_FRAMES and sum(seeded.values()) == SEEDED_FRAMES
    # the seeded near-valid half reaches past the header checks: OK (46 measured, seeded) and the
    # register-level codes (READ_ONLY 58, OUT_OF_MAP 43, UNALIGNED 180, VALUE_TOO_WIDE 36)
    assert seeded["OK"] >= 30 and all(seeded[code] >= 20 for code in ("READ_ONLY", "OUT_OF_MAP", "UNALIGNED",
                                                                      "VALUE_TOO_WIDE"))


@dataclasses.dataclass
class Endpoint:
    """A running register server and how a client reaches it (from which namespace)."""
    server: RegisterServer
    address: tuple[str, int]
    connect_from: Callable[[], socket.socket]


def _start_server(host: str, allow: list[str]) -> RegisterServer:
    srv = RegisterServer(RegisterMap(), threading.Lock(), host, 0, idle_timeout_s=1.0, max_clients=4,
                         allow=ClientAllowList(allow))
    srv.start()
    return srv


@pytest.fixture(scope="module")
def link(ros_domain):
    """Three emulated hosts on one switch: the server's, an allowed client's and a stranger's;
    with a worker thread living in each client namespace to open sockets there."""
    try:
        hosts.check_privilege()
    except hosts.HostsError as exc:
        pytest.fail(f"set-up: the register protocol across a link needs network namespaces: {exc}")
    plan = hosts.plan_network(["robot", "infra", "third"], ros_domain)
    with hosts.EmulatedHosts(plan) as network:
        workers = {h: concurrent.futures.ThreadPoolExecutor(1, initializer=hosts.enter_namespace,
                                                            initargs=(plan.namespace(h),)) for h in ("infra", "third")}
        try:
            yield network, workers
        finally:
            for worker in workers.values():
                worker.shutdown()


# How long a client waits for an answer before it calls the server hung: an event wait, generous
# so that a busy machine's scheduling never reads as a hang (an answer takes well under 1 ms here).
CLIENT_TIMEOUT_S = 20.0


def _connector(address: tuple[str, int], worker=None) -> Callable[[], socket.socket]:
    def connect() -> socket.socket:
        opened = worker.submit(socket.create_connection, address, CLIENT_TIMEOUT_S).result() if worker \
            else socket.create_connection(address, timeout=CLIENT_TIMEOUT_S)
        opened.settimeout(CLIENT_TIMEOUT_S)
        return opened
    return connect


@pytest.fixture(params=["loopback", "across_link"])
def server(request):
    if request.param == "loopback":
        srv = _start_server("127.0.0.1", ["127.0.0.1"])
        yield Endpoint(srv, srv.address, _connector(srv.address))
    else:
        network, workers = request.getfixturevalue("link")
        plan = network.plan
        with hosts.inside_namespace(plan.namespace("robot")):
            srv = _start_server(str(plan.address("robot")), [str(plan.address("infra"))])
        yield Endpoint(srv, srv.address, _connector(srv.address, workers["infra"]))
    srv.stop()


def _connect(server: Endpoint) -> socket.socket:
    return server.connect_from()


def _exchange(conn: socket.socket, frame: bytes) -> bytes:
    conn.sendall(frame)
    data = b""
    while len(data) < RESPONSE_LENGTH:
        chunk = conn.recv(RESPONSE_LENGTH - len(data))
        if not chunk:
            break
        data += chunk
    return data


def test_server_binds_to_loopback_and_serves_only_it_by_default():
    srv = RegisterServer(RegisterMap(), threading.Lock())
    try:
        assert srv.address[0] == "127.0.0.1"
        assert srv.allow.admits("127.0.0.1") and not srv.allow.admits("10.213.1.2")
    finally:
        srv.server.server_close()   # never started: nothing to shut down


def test_a_client_off_the_allow_list_is_refused_at_accept_and_counted(link):
    network, workers = link
    plan = network.plan
    with hosts.inside_namespace(plan.namespace("robot")):
        srv = _start_server(str(plan.address("robot")), [str(plan.address("infra"))])
    try:
        with _connector(srv.address, workers["third"])() as stranger:
            stranger.sendall(encode_request(Request(OP_READ, 1, 0x00)))
            assert stranger.recv(16) == b""          # closed without an answer
        with _connector(srv.address, workers["infra"])() as allowed:
            assert decode_response(_exchange(allowed, encode_request(Request(OP_READ, 2, 0x00)))).status == ErrorCode.OK
        assert srv.refused_clients == 1
    finally:
        srv.stop()


def test_reads_writes_and_refusals_over_tcp(server):
    with _connect(server) as conn:
        ident = decode_response(_exchange(conn, encode_request(Request(OP_READ, 1, 0x00))))
        assert ident.status == ErrorCode.OK and ident.value == 0x4F4D4E49 and ident.seq == 1
        read_only = decode_response(_exchange(conn, encode_request(Request(OP_WRITE, 2, 0x10, 5))))
        assert read_only.status == ErrorCode.READ_ONLY
        unaligned = decode_response(_exchange(conn, encode_request(Request(OP_READ, 3, 0x02))))
        assert unaligned.status == ErrorCode.UNALIGNED
        out_of_map = decode_response(_exchange(conn, encode_request(Request(OP_READ, 4, 0x400))))
        assert out_of_map.status == ErrorCode.OUT_OF_MAP
        too_wide = decode_response(_exchange(conn, encode_request(Request(OP_WRITE, 5, 0x20, 1 << 12))))
        assert too_wide.status == ErrorCode.VALUE_TOO_WIDE
        ok = decode_response(_exchange(conn, encode_request(Request(OP_WRITE, 6, 0x20, 1000))))
        assert ok.status == ErrorCode.OK and ok.value == 1000
    # a frame split over many TCP segments is reassembled
    with _connect(server) as conn:
        frame = encode_request(Request(OP_READ, 7, 0x04))
        for byte in frame[:-1]:
            conn.sendall(bytes([byte]))
            time.sleep(0.002)
        assert decode_response(_exchange(conn, frame[-1:])).status == ErrorCode.OK


def test_garbage_gets_an_error_and_the_server_keeps_serving(server):
    for garbage in (b"HELLO WORLD!", b"OG\x07\x00\x00\x00\x00\x00", b"\xff" * 64):
        with _connect(server) as conn:
            response = _exchange(conn, garbage)
            assert len(response) == RESPONSE_LENGTH and response[4] in (ErrorCode.BAD_MAGIC, ErrorCode.BAD_OP)
            assert conn.recv(1) == b""        # the stream cannot be re-synchronised: closed
    with _connect(server) as conn:
        assert decode_response(_exchange(conn, encode_request(Request(OP_READ, 9, 0x00)))).status == ErrorCode.OK


def _still_open(conn: socket.socket) -> bool:
    """Whether the server still holds ``conn`` open (nothing to read, not closed), without waiting."""
    timeout = conn.gettimeout()
    conn.setblocking(False)
    try:
        return conn.recv(16, socket.MSG_PEEK) != b""
    except BlockingIOError:
        return True
    finally:
        conn.settimeout(timeout)


def test_half_open_clients_do_not_block_others(server):
    """Three clients stall mid-frame; a fourth is answered while all three are still held.

    A server that served one client at a time could only answer the fourth after dropping the
    stalled ones. Their idle timeout is 60 s here, so no load on this machine lets it lapse first:
    the check is on the order of events, not on how fast the answer came."""
    server.server.idle_timeout_s = 60.0           # read by each connection as it is accepted
    stalled = [_connect(server) for _ in range(3)]
    for conn in stalled:
        conn.sendall(MAGIC + b"\x01")          # half a frame, then silence
    with _connect(server) as conn:
        assert decode_response(_exchange(conn, encode_request(Request(OP_READ, 1, 0x00)))).status == ErrorCode.OK
    assert all(_still_open(conn) for conn in stalled)
    for conn in stalled:
        conn.close()


def test_half_open_clients_are_dropped_after_the_idle_timeout(server):
    """Dropped, and not before their timeout: measured on the monotonic clock the socket timeout runs
    on, from before the half frames were sent (each connection's timeout starts once its bytes
    arrived, so none can close earlier), so only the lower bound is exact; the close itself is an
    event waited for (CLIENT_TIMEOUT_S), however late a busy machine delivers it."""
    idle_s = server.server.idle_timeout_s
    assert idle_s == 1.0
    stalled = [_connect(server) for _ in range(3)]
    sent = time.monotonic()
    for conn in stalled:
        conn.sendall(MAGIC + b"\x01")
    for conn in stalled:
        assert conn.recv(16) == b""           # closed by the server (a hang would raise socket.timeout)
        conn.close()
    assert time.monotonic() - sent >= idle_s - 0.05


def test_more_clients_than_slots_are_refused_not_queued(server):
    held = [_connect(server) for _ in range(4)]
    for i, conn in enumerate(held):
        assert decode_response(_exchange(conn, encode_request(Request(OP_READ, i, 0x00)))).status == ErrorCode.OK
    with _connect(server) as extra:
        extra.sendall(encode_request(Request(OP_READ, 9, 0x00)))
        assert extra.recv(16) == b""           # closed without an answer
    for conn in held:
        conn.close()


def test_many_clients_fuzzing_at_once_never_crash_or_hang(server):
    import random
    errors: list[str] = []
    answered = [0]
    refused = [0]
    lock = threading.Lock()

    def client(seed: int) -> None:
        rng = random.Random(seed)
        for _ in range(25):
            try:
                with _connect(server) as conn:
                    for _ in range(rng.randint(1, 20)):
                        op = rng.choice([OP_READ, OP_WRITE])
                        frame = encode_request(Request(op, rng.randrange(256), rng.choice(OFFSETS + [0x3, 0x999]),
                                                       rng.randrange(2**32) if op == OP_WRITE else None))
                        response = _exchange(conn, frame)
                        if response == b"":
                            with lock:
                                refused[0] += 1      # all slots taken: closed without an answer
                            break
                        if len(response) != RESPONSE_LENGTH or response[4] not in DOCUMENTED_CODES:
                            errors.append(f"bad response {response!r}")
                        with lock:
                            answered[0] += 1
            except ConnectionError:
                pass                       # refused beyond max_clients: allowed
            except socket.timeout:
                errors.append(f"hang: no answer within {CLIENT_TIMEOUT_S:g} s")

    threads = [threading.Thread(target=client, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a client thread hung"
    assert errors == []
    assert answered[0] > 500 and refused[0] < 8 * 25
    with _connect(server) as conn:           # and it still serves
        assert decode_response(_exchange(conn, encode_request(Request(OP_READ, 1, 0x00)))).status == ErrorCode.OK
