"""python-can's SocketCAN bus with one system call per frame on the plant's tick path.

Inside User-Mode Linux every system call traps to the host, clock reads included (no vDSO):
measured in the guest (``python benchmarks/bench_hil_tick.py``, three runs; the spread is the
host's), ``time.time()`` costs 12-50 us, ``select`` 22-130 us, python-can's ``SocketcanBus.send``
70-325 us (a clock read, a ``select`` for writability, the write), and a frame round trip between
two processes 329-442 us with python-can's bus against 84-151 us with this one.  :class:`LeanSocketcanBus` keeps python-can's bus,
socket set-up (CAN FD frames, kernel receive timestamps) and :class:`can.Message`, and replaces
the two hot paths:

* ``send``: one ``send`` on the blocking socket (python-can's select-then-write only when the
  kernel's queue is full);
* ``recv(timeout)``: no clock read; ``MSG_DONTWAIT`` for a zero timeout; for a timeout of at least
  ``LONG_TIMEOUT_S`` (the lock-step reply timeout) one blocking ``recvmsg`` bounded by
  ``SO_RCVTIMEO``, set again only when the requested timeout leaves the window the current one
  covers (at most 5 % + 10 us longer, never shorter).  The kernel rounds ``SO_RCVTIMEO`` up to
  whole jiffies (up to 10 ms at HZ=100), so a short timeout (the real-time loop's wait for the
  next send time) waits in ``select`` instead, which keeps microseconds, and then reads without
  blocking: two system calls, one fewer than python-can's.

Receives go through libc's ``recvmsg`` with no source address (:class:`RecvNoAddress`): for a CAN
socket, CPython's ``socket.recvmsg`` turns the sender's interface index into a name with an
``ioctl(SIOCGIFNAME)`` on every frame, a second system call per received frame.
"""
from __future__ import annotations

import ctypes
import errno
import os
import select
import socket
import struct
import sys

import can
from can.interfaces.socketcan import constants
from can.interfaces.socketcan.socketcan import SocketcanBus, build_can_frame, dissect_can_frame, is_frame_fd

_TIMEVAL = struct.Struct("@ll")
_TIMESPEC = struct.Struct("@ll")
_ANC = socket.CMSG_SPACE(_TIMESPEC.size)
#: a reused receive timeout may exceed the requested one by this fraction plus TIMEOUT_SLACK_S
TIMEOUT_SLACK_REL = 0.05
TIMEOUT_SLACK_S = 10e-6
#: timeouts from this long on wait in a blocking recvmsg (SO_RCVTIMEO, jiffy resolution); shorter
#: ones in select (microsecond resolution)
LONG_TIMEOUT_S = 0.05


class _IOVec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):      # glibc's struct msghdr (LP64 Linux)
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.POINTER(_IOVec)), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t), ("msg_flags", ctypes.c_int)]


_CMSG_HDR = struct.Struct("@Nii")     # struct cmsghdr: cmsg_len, cmsg_level, cmsg_type


class RecvNoAddress:
    """``recvmsg(2)`` on a socket's descriptor with ``msg_name`` NULL: the frame's bytes, its ancillary
    data and the message flags, as ``socket.recvmsg`` gives them, in one system call (CPython's own
    ``recvmsg`` converts a CAN sender's address with an extra ``ioctl``).  Returns ``None`` where the
    call would block, timed out (``SO_RCVTIMEO``) or was interrupted; raises ``OSError`` otherwise.
    Only for LP64 Linux, where glibc's ``struct msghdr`` has the layout of :class:`_MsgHdr`."""

    supported = sys.platform.startswith("linux") and ctypes.sizeof(ctypes.c_void_p) == 8

    def __init__(self, fd: int, bufsize: int, ancbufsize: int) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        self._call = libc.recvmsg
        self._call.argtypes = (ctypes.c_int, ctypes.POINTER(_MsgHdr), ctypes.c_int)
        self._call.restype = ctypes.c_ssize_t
        self.fd = fd
        self._buf = ctypes.create_string_buffer(bufsize)
        self._anc = ctypes.create_string_buffer(ancbufsize)
        self._iov = _IOVec(ctypes.cast(self._buf, ctypes.c_void_p), bufsize)
        self._hdr = _MsgHdr(None, 0, ctypes.pointer(self._iov), 1, ctypes.cast(self._anc, ctypes.c_void_p), ancbufsize, 0)
        self._hdr_ref = ctypes.byref(self._hdr)
        self._ancbufsize = ancbufsize

    def __call__(self, flags: int) -> tuple[bytes, list[tuple[int, int, bytes]], int] | None:
        hdr = self._hdr
        hdr.msg_controllen = self._ancbufsize   # the kernel writes back what it used
        hdr.msg_flags = 0
        n = self._call(self.fd, self._hdr_ref, flags)
        if n < 0:
            e = ctypes.get_errno()
            if e in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return None
            raise OSError(e, os.strerror(e))
        anc_bytes = self._anc.raw[: hdr.msg_controllen]
        anc = []
        off, size = 0, _CMSG_HDR.size
        while off + size <= len(anc_bytes):
            ln, level, kind = _CMSG_HDR.unpack_from(anc_bytes, off)
            if ln < size:
                break
            anc.append((level, kind, anc_bytes[off + size: off + ln]))
            off += (ln + 7) & ~7                # CMSG_ALIGN on LP64
        return self._buf.raw[:n], anc, hdr.msg_flags


class LeanSocketcanBus(SocketcanBus):
    """:class:`can.interfaces.socketcan.SocketcanBus` whose ``send`` and ``recv`` make one system call
    per frame (see the module docstring).  Software filters (``can_filters`` the kernel cannot take)
    fall back to python-can's own ``recv``."""

    def __init__(self, channel: str, fd: bool = True, **kwargs) -> None:
        super().__init__(channel=channel, fd=fd, **kwargs)
        self.socket.setblocking(True)
        self._rcvtimeo: float | None = None     # the SO_RCVTIMEO in force (None: not set, blocks forever)
        self._recv_raw = RecvNoAddress(self.socket.fileno(), constants.CANFD_MTU, _ANC) if RecvNoAddress.supported else None

    def _set_timeout(self, timeout: float | None) -> None:
        cur = self._rcvtimeo
        if timeout is None:
            if cur is not None:
                self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(0, 0))
                self._rcvtimeo = None
            return
        if cur is not None and timeout <= cur <= timeout * (1 + TIMEOUT_SLACK_REL) + TIMEOUT_SLACK_S:
            return
        us = max(1, int(round(timeout * 1e6)))   # 0 would mean "forever"
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(us // 1_000_000, us % 1_000_000))
        self._rcvtimeo = us * 1e-6

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._filters and not self._is_filtered:
            return super().recv(timeout)
        if timeout is not None and timeout <= 0.0:
            return self._capture(socket.MSG_DONTWAIT)
        if timeout is not None and timeout < LONG_TIMEOUT_S:
            try:
                ready = select.select([self.socket], [], [], timeout)[0]
            except InterruptedError:
                return None
            return self._capture(socket.MSG_DONTWAIT) if ready else None
        self._set_timeout(timeout)
        return self._capture(0)

    def _capture(self, flags: int) -> can.Message | None:
        try:
            if self._recv_raw is not None:
                got = self._recv_raw(flags)
                if got is None:
                    return None
                cf, anc, msg_flags = got
            else:
                cf, anc, msg_flags, _ = self.socket.recvmsg(constants.CANFD_MTU, _ANC, flags)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return None
            raise can.CanOperationError(f"Error receiving: {e.strerror}", e.errno) from e
        can_id, dlc, fd_flags, data = dissect_can_frame(cf)
        ts = 0.0
        for level, kind, cdata in anc:
            if level == socket.SOL_SOCKET and kind == constants.SO_TIMESTAMPNS:
                sec, ns = _TIMESPEC.unpack_from(cdata)
                ts = sec + ns * 1e-9
        ext = bool(can_id & constants.CAN_EFF_FLAG)
        return can.Message(timestamp=ts, channel=self.channel, arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF),
                           is_extended_id=ext, is_remote_frame=bool(can_id & constants.CAN_RTR_FLAG),
                           is_error_frame=bool(can_id & constants.CAN_ERR_FLAG), is_fd=is_frame_fd(cf),
                           is_rx=not bool(msg_flags & socket.MSG_DONTROUTE),
                           bitrate_switch=bool(fd_flags & constants.CANFD_BRS),
                           error_state_indicator=bool(fd_flags & constants.CANFD_ESI), dlc=dlc, data=data)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = build_can_frame(msg)
        try:
            sent = self.socket.send(data, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as e:
            if e.errno != errno.ENOBUFS:
                raise can.CanOperationError(f"Failed to transmit: {e.strerror}", e.errno) from e
            sent = 0
        if sent != len(data):
            super().send(msg, timeout)   # the queue is full: python-can waits for room (select)
