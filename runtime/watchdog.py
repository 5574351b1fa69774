"""A watchdog beside a run, preview or wedge: a small helper process that ends this one
when a signal's Python handler cannot run, and says when a frame is slow.

Python runs a signal handler between bytecodes only, and a Taichi kernel launch holds
the GIL until the kernel returns: a SIGINT or SIGTERM during a long kernel would wait for
it (no thread of this process can run either). The C-level handler still writes the
signal's number to `signal.set_wakeup_fd`'s pipe at once, so the helper, which reads that
pipe, sees every signal. If this process has not started leaving within GRACE seconds
(`leaving()`: the handler ran and the run reached its clean-up), the helper tells why on
stderr and sends SIGKILL: the frames already written stay in the files (an .rrd is
streamed as it goes; a USD bake is saved only at the end and is then not written).

The run also tells the helper when each frame starts and ends (`frame(n)`, one short
write each); a frame still running after SLOW seconds gets a progress line, again every
REPEAT seconds, so a long compile or a 10^6-substep frame is not silent.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys

GRACE = 1.5  # s from a signal to SIGKILL when this process does not answer it
SLOW = 5.0  # s of one frame before a progress line
REPEAT = 30.0  # s between further lines for the same frame

_HELPER = r"""
import os, select, signal, sys, time
pid, fd, grace, slow, repeat = int(sys.argv[1]), int(sys.argv[2]), *map(float, sys.argv[3:6])
names = {int(s): s.name for s in (signal.SIGINT, signal.SIGTERM)}
frame = started = deadline = got = None
said = 0
buf = b""
def say(text):
    try:
        os.write(2, ("takifx: " + text + "\n").encode())
    except OSError:
        pass
while True:
    now = time.monotonic()
    wait = [1.0]
    if deadline is not None:
        wait.append(deadline - now)
    if started is not None:
        wait.append(started + slow + said * repeat - now)
    try:
        ready, _, _ = select.select([fd], [], [], max(0.0, min(wait)))
    except InterruptedError:
        continue
    if ready:
        data = os.read(fd, 4096)
        if not data:
            break  # the process closed its end: it ended
        for b in data:  # a signal's number (the wakeup byte), else lines of text
            if b in names and deadline is None:
                got, deadline = names[b], time.monotonic() + grace
        buf += bytes(b for b in data if b >= 32 or b == 10)  # other signals' bytes out
        *lines, buf = buf.split(b"\n")
        for line in lines:
            if line == b"x":  # leaving: its handler ran and the run is cleaning up
                sys.exit(0)
            if line.startswith(b"f ") and line[2:].isdigit():
                frame, started, said = int(line[2:]), time.monotonic(), 0
            elif line == b"e":
                frame = started = None
    if os.getppid() != pid:
        break
    now = time.monotonic()
    if deadline is not None and now >= deadline:
        where = f" in frame {frame}" if frame is not None else ""
        say(f"{got}: the process did not answer within {grace:g} s (a kernel was running"
            f"{where}); ended it. Files keep the frames written before.")
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
        break
    if started is not None and now >= started + slow + said * repeat:
        say(f"frame {frame} has run {now - started:.0f} s (Ctrl-C or SIGTERM ends the run)")
        said += 1
"""

_state: dict = {"w": None}


@contextlib.contextmanager
def watching():
    """Run the helper while the block runs; the caller has installed Python handlers for
    SIGINT and SIGTERM (a wakeup fd writes only for signals Python handles). Nested or
    off the main thread: does nothing."""
    import threading

    if _state["w"] is not None or threading.current_thread() is not threading.main_thread():
        yield
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        helper = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", _HELPER, str(os.getpid()), str(r), str(GRACE),
             str(SLOW), str(REPEAT)], pass_fds=(r,), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, start_new_session=True)
    except OSError:  # no helper: signals are then answered between kernels only
        os.close(r)
        os.close(w)
        yield
        return
    os.close(r)
    old = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    _state["w"] = w
    try:
        yield
    finally:
        leaving()
        signal.set_wakeup_fd(old)
        _state["w"] = None
        os.close(w)
        try:
            helper.wait(timeout=2)
        except subprocess.TimeoutExpired:
            helper.kill()


def _send(line: bytes) -> None:
    w = _state["w"]
    if w is not None:
        try:
            os.write(w, line)
        except OSError:  # a full pipe or a gone helper: progress lines are a courtesy
            pass


def frame(n: int | None) -> None:
    """Frame n starts (None: the frame ended)."""
    _send(b"e\n" if n is None else b"f %d\n" % n)


def leaving() -> None:
    """This process answered its signal and is cleaning up: the helper stands down."""
    _send(b"x\n")
