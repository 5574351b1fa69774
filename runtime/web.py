"""The Rerun web viewer served on loopback (`--web`): the `rerun` binary with its gRPC
proxy, on 127.0.0.1 unless the user asks otherwise, tied to this process's life."""

from __future__ import annotations

import shutil
from pathlib import Path


class WebViewer:
    """Rerun's web viewer and its gRPC proxy, served by the `rerun` CLI on `bind`
    (127.0.0.1 unless the user asks otherwise), each on a free port."""

    def __init__(self, bind: str = "127.0.0.1", timeout: float = 20.0):
        import subprocess
        import time
        from urllib.parse import quote

        grpc, web = _free_port(bind), _free_port(bind)
        self.proc = subprocess.Popen(
            [rerun_binary(), "--serve-web", "--bind", bind, "--port", str(grpc),
                   "--web-viewer-port", str(web)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent, start_new_session=True)  # a terminal's Ctrl-C
        # reaches takifx alone, which then flushes to the viewer and closes it itself
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        self.grpc_url = f"rerun+http://{host}:{grpc}/proxy"
        self.url = f"http://{host}:{web}/?url={quote(self.grpc_url, safe='')}"
        self.listening = f"{_hostport(bind, web)} (viewer) and {_hostport(bind, grpc)} (data)"
        if bind in ("0.0.0.0", "::"):
            self.listening += (", every interface: from another machine use this machine's "
                               "address in place of 127.0.0.1")
        end = time.time() + timeout
        while not (_listening(host, grpc) and _listening(host, web)):
            if self.proc.poll() is not None or time.time() > end:
                self.close()
                raise RuntimeError(f"the Rerun web viewer did not start on {bind}")
            time.sleep(0.1)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except Exception:
                self.proc.kill()


def rerun_binary() -> str:
    """The viewer binary itself: the `rerun` script runs it as a child process, which
    would outlive us (PR_SET_PDEATHSIG reaches only the direct child)."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun")
    return str(binary) if binary.is_file() else (shutil.which("rerun") or "rerun")


def _die_with_parent() -> None:
    """Linux: the viewer server ends when takifx does, however takifx ends."""
    import ctypes
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _hostport(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _free_port(bind: str) -> int:
    import socket

    with socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET) as s:
        s.bind((bind, 0))
        return s.getsockname()[1]


def _listening(host: str, port: int) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False
