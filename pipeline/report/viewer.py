"""The real Rerun viewer, headless: open recordings, wait until they are loaded, inspect the
views and take screenshots.  Used by the tests and by `make screenshots`.

Needs Vulkan (in software: Debian's mesa-vulkan-drivers and libvulkan1).  The viewer binary
is started directly (not the Python wrapper) on 127.0.0.1 and stopped by its process id.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

VULKAN_PACKAGES = "mesa-vulkan-drivers libvulkan1"


def vulkan_available() -> bool:
    if ctypes.util.find_library("vulkan") is None:
        return False
    icd = [Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d")]
    return any(d.exists() and any(d.glob("*.json")) for d in icd)


def rerun_binary() -> str:
    """The Rerun viewer/CLI binary itself (not the Python wrapper, which would outlive a kill):
    the one shipped with rerun-sdk's `rerun_cli` package, else `rerun` on PATH."""
    try:
        import rerun_cli

        b = Path(rerun_cli.__file__).parent / "rerun"
        if b.exists():
            return str(b)
    except ImportError:
        pass
    return shutil.which("rerun") or "rerun"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HeadlessViewer:
    def __init__(self, width: int = 1600, height: int = 1000):
        self.port = free_port()
        env = {**os.environ, "CI": "1", "RUST_LOG": "error"}
        env.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg-"))
        self.proc = subprocess.Popen(
            [
                rerun_binary(),
                "--headless",
                "--bind",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--window-size",
                f"{width}x{height}",
                "--hide-welcome-screen",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        from rerun.experimental import ViewerClient

        url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        deadline = time.monotonic() + 60
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"viewer exited with {self.proc.returncode}: {self.proc.stderr.read().decode()[-2000:]}"
                )
            try:
                self.client = ViewerClient.connect(url)
                self.client.get_state()
                return
            except Exception as e:  # not listening yet
                last = e
                time.sleep(0.3)
        self.close()
        raise RuntimeError(f"viewer did not answer on {url}: {last}")

    def open(self, path: str | Path, timeout: float = 60.0):
        self.client.open(str(Path(path).resolve()))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.client.get_state()
            if not getattr(st, "loading", None) and getattr(st, "views", None):
                time.sleep(2.5)  # let plots settle and the connection toast fade
                return self.client.get_state()
            time.sleep(0.3)
        raise TimeoutError(f"{path} did not finish loading in {timeout} s")

    def screenshot(self, png: str | Path) -> None:
        self.client.save_screenshot(str(png))

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
