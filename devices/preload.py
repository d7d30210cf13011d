"""Imported once by the forkserver: everything a device process needs, loaded before fork.

Forked children share these pages copy-on-write, so 400 devices start in seconds and the
compiled J2735 codec costs its memory once (FACTS.md section 5).
"""

import numpy  # noqa: F401
import zenoh  # noqa: F401

import devices.logic  # noqa: F401
from v2p_mesh.j2735 import default_codec

default_codec()
