"""v2p-mesh: a distributed emulation of the cooperative V2P safety framework of
Tahmasbi-Sarvestani et al., with real SAE J2735 messages on an Eclipse Zenoh mesh.

The maths (codec, frames, zones, channel, policies) lives here as pure functions;
processes, clocks and Zenoh stay in ``devices``, ``bridge`` and ``deploy``.
"""

__version__ = "0.1.0"
