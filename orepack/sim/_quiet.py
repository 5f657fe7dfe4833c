"""Import pybullet without its ``pybullet build time: ...`` banner.

The banner is printed by C code at import (to file descriptor 2 in the build we use; 1 in
others), so it bypasses ``sys.stderr`` and lands among ``orepack sim``'s step lines. Imported first by the
package (``orepack/sim/cli.py``), so every later ``import pybullet`` finds it loaded.
"""

from __future__ import annotations

import ctypes
import os
import sys


def import_pybullet_quietly() -> None:
    """Import pybullet with fds 1 and 2 pointed at /dev/null (C's stdio buffers flushed
    before they are put back). An import error still raises, after the fds are restored."""
    if "pybullet" in sys.modules:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        try:
            import pybullet  # noqa: F401
        finally:
            try:
                ctypes.CDLL(None).fflush(None)  # a banner still in C's buffer (fd 1 a pipe)
            except (OSError, AttributeError):
                pass
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


import_pybullet_quietly()
