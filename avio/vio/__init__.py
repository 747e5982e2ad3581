"""The running system: initialisation, tracking, keyframing, the VO/VIO loops.

Entry point for live sensors: :class:`StreamingVio` (``avio.vio.stream``).
"""

from avio.vio.stream import StreamingVio, StreamResult

__all__ = ["StreamResult", "StreamingVio"]
