"""A read-only MAVLink FTP server over in-memory files (what a client needs to download one).

PX4 serves its component metadata (the general file, the events definitions) over MAVLink
FTP, and MAVSDK downloads them before its Events plugin reports anything. This server
answers the read side of the protocol (https://mavlink.io/en/services/ftp.html):
OpenFileRO, ReadFile, BurstReadFile, TerminateSession, ResetSessions, CalcFileCRC32 and
None; anything that writes, and ListDirectory, is refused with UnknownCommand. A payload is
the 12-byte header (seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete
u8, padding u8, offset u32) and up to 239 data bytes. Each reply carries the request's
sequence number + 1 (burst replies count on from there), as MAVSDK's client checks.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

HEADER = struct.Struct("<HBBBBBBI")
MAX_DATA = 239
PAYLOAD_LEN = 251

CMD_NONE, CMD_TERMINATE_SESSION, CMD_RESET_SESSIONS, CMD_LIST_DIRECTORY, CMD_OPEN_FILE_RO, CMD_READ_FILE = 0, 1, 2, 3, 4, 5
CMD_CALC_FILE_CRC32, CMD_BURST_READ_FILE = 14, 15
RSP_ACK, RSP_NAK = 128, 129

ERR_FAIL, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS_AVAILABLE, ERR_EOF = 1, 3, 4, 5, 6
ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 7, 10

#: burst replies per BurstReadFile request (PX4 sends a burst until the file or its budget ends)
BURST_PACKETS = 64


@dataclass
class FtpPayload:
    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def decode(cls, payload) -> FtpPayload:
        raw = bytes(payload)
        if len(raw) < HEADER.size:
            raw = raw + bytes(HEADER.size - len(raw))
        seq, session, opcode, size, req, burst, _pad, offset = HEADER.unpack_from(raw)
        n = min(size, MAX_DATA, max(0, len(raw) - HEADER.size))
        return cls(seq, session, opcode, size, req, burst, offset, raw[HEADER.size:HEADER.size + n])

    def encode(self) -> list[int]:
        data = self.data[:MAX_DATA]
        size = len(data) if data else min(self.size, MAX_DATA)  # a read request: the size asked, no data
        raw = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, size, self.req_opcode,
                          self.burst_complete, 0, self.offset & 0xFFFFFFFF) + data
        return list(raw + bytes(PAYLOAD_LEN - len(raw)))


class FtpServer:
    """``handle(payload) -> [reply payloads]`` over ``files`` (path -> bytes). One session
    (id 0) at a time; an open while one is open is refused (NoSessionsAvailable)."""

    def __init__(self, files: dict[str, bytes]):
        self.files = {self._norm(k): bytes(v) for k, v in files.items()}
        self._session: tuple[int, str] | None = None  # (id, path)
        self.requests = 0

    @staticmethod
    def _norm(path: str) -> str:
        return path.strip("\x00").lstrip("/")

    def _reply(self, req: FtpPayload, seq: int, opcode: int, data: bytes = b"", offset: int = 0,
               burst_complete: int = 0, session: int | None = None) -> FtpPayload:
        return FtpPayload(seq, req.session if session is None else session, opcode, len(data), req.opcode,
                          burst_complete, offset, data)

    def _nak(self, req: FtpPayload, err: int) -> FtpPayload:
        return self._reply(req, req.seq + 1, RSP_NAK, bytes([err]))

    def handle(self, payload) -> list[FtpPayload]:
        req = FtpPayload.decode(payload)
        self.requests += 1
        op = req.opcode
        if op == CMD_NONE:
            return [self._reply(req, req.seq + 1, RSP_ACK)]
        if op in (CMD_TERMINATE_SESSION, CMD_RESET_SESSIONS):
            if op == CMD_TERMINATE_SESSION and (self._session is None or self._session[0] != req.session):
                return [self._nak(req, ERR_INVALID_SESSION)]
            self._session = None
            return [self._reply(req, req.seq + 1, RSP_ACK)]
        if op in (CMD_OPEN_FILE_RO, CMD_CALC_FILE_CRC32):
            path = self._norm(req.data.split(b"\x00")[0].decode("utf-8", "replace"))
            if path not in self.files:
                return [self._nak(req, ERR_FILE_NOT_FOUND)]
            content = self.files[path]
            if op == CMD_CALC_FILE_CRC32:
                return [self._reply(req, req.seq + 1, RSP_ACK, struct.pack("<I", zlib.crc32(content)))]
            if self._session is not None:
                return [self._nak(req, ERR_NO_SESSIONS_AVAILABLE)]
            sid = 0  # one session, numbered 0 as PX4's; MAVSDK's client sends 0 whatever the ACK said
            self._session = (sid, path)
            return [self._reply(req, req.seq + 1, RSP_ACK, struct.pack("<I", len(content)), session=sid)]
        if op in (CMD_READ_FILE, CMD_BURST_READ_FILE):
            if self._session is None or self._session[0] != req.session:
                return [self._nak(req, ERR_INVALID_SESSION)]
            content = self.files[self._session[1]]
            if req.offset >= len(content):
                return [self._nak(req, ERR_EOF)]
            if op == CMD_READ_FILE:
                n = min(max(1, req.size), MAX_DATA)
                return [self._reply(req, req.seq + 1, RSP_ACK, content[req.offset:req.offset + n], req.offset)]
            out = []
            off = req.offset
            seq = req.seq + 1
            while off < len(content) and len(out) < BURST_PACKETS:
                chunk = content[off:off + MAX_DATA]
                last = off + len(chunk) >= len(content) or len(out) == BURST_PACKETS - 1
                out.append(self._reply(req, seq, RSP_ACK, chunk, off, burst_complete=int(last)))
                off += len(chunk)
                seq += 1
            return out
        return [self._nak(req, ERR_UNKNOWN_COMMAND)]
