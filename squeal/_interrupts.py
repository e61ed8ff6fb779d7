"""Ctrl-C around compiled code."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def held_interrupts():
    """Hold Ctrl-C (SIGINT) while a compiled function runs and raise KeyboardInterrupt once it
    has returned: a KeyboardInterrupt raised as numba's machine code returns to Python ends the
    process with SIGSEGV (measured: 5 of 5 interrupts of `simulate` in a main thread).  Only
    where Python's own handler is installed, in the main thread (a Dask worker ignores SIGINT,
    a program with its own handler keeps it)."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return
    held = []
    signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if held:
        raise KeyboardInterrupt
